name: mountaincar
id: MountainCar-v0
max_episode_steps: 200
workers: 1             # env worker processes: the lanes of every call in W shards (1: in-process)
