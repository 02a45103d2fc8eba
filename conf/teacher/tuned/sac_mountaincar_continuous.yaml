# MountainCarContinuous: SAC finds the goal only with temporally correlated exploration (OU noise
# of theta 5, sigma 2.24: about 20-step pushes, stationary scale 0.7; white noise learns to stand
# still), a long horizon (gamma 0.999) and sac.yaml's 8 updates per 32 frames (docs/distill.md)
gamma: 0.999
ou_sigma: 2.24
ou_theta: 5
ou_frames: 30000
max_frames: 40000
eval_episodes: 5
