name: lunar
id: LunarLander-v3
max_episode_steps: 1000
workers: 1             # env worker processes: the lanes of every call in W shards (1: in-process)
