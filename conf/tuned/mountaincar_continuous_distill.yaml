# @package _global_
# MountainCarContinuous-v0 distilled from its SAC teacher (teacher=auto: SAC with OU exploration,
# conf/teacher/tuned/sac_mountaincar_continuous.yaml), every individual within the issue's
# readable size; then, as for Tree GP, the paired final search tunes the velocity gain that the
# energy cost makes critical (docs/continuous.md). Chosen on seeds 5 and 6: 98.36 @ 4 and, with
# the final search, 98.27 @ 7 (96.85 @ 8 without it).
evolution:
  complexity_limit: 10
final_search:            # the 3 fittest final candidates' constants, 10 paired steps on 20 starts
  top: 3
  steps: 10
  episodes: 20
final_validation:        # the pick and 5 more of the first front on 100 paired episodes
  candidates: 6
  pool: front
