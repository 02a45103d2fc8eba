name: mountaincar
id: MountainCar-v0
max_episode_steps: 200
