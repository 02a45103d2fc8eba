name: cartpole
id: CartPole-v1
max_episode_steps: 500
workers: 1             # W shards of the lanes: W - 1 worker processes + this one (1: in-process)
