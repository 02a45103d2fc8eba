name: lunar
id: LunarLander-v3
max_episode_steps: 1000
workers: 1             # W shards of the lanes: W - 1 worker processes + this one (1: in-process)
