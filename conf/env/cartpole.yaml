name: cartpole
id: CartPole-v1
max_episode_steps: 500
workers: 1             # env worker processes: the lanes of every call in W shards (1: in-process)
