name: lunar
id: LunarLander-v3
max_episode_steps: 1000
workers: 1             # the lanes of every call in W shards: W - 1 worker processes + this one (1: in-process)
