# MountainCarContinuous: SAC with sac_mountaincar_continuous.yaml's OU exploration
defaults:
  - /teacher/sac@_here_
  - sac_mountaincar_continuous@_here_
