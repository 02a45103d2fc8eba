name: mountaincar
id: MountainCar-v0
max_episode_steps: 200
workers: 1             # W shards of the lanes: W - 1 worker processes + this one (1: in-process)
