name: mountaincar_continuous
id: MountainCarContinuous-v0
max_episode_steps: 999
