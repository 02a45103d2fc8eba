# @package _global_
# Policy-gradient GP on CartPole-v1 (REINFORCE with a value baseline, the default loss): a first
# setting, chosen on seeds 5 and 6 only (0-4 are the scored rows): 500.0 and 500.0 on 100 fresh
# episodes at 1.17M and 0.96M frames (GP-DQN's tuned config on the same seeds: 489.6 and 473.1
# at 2.15M and 1.87M frames)
evolution:
  generations: 20        # 500s from generation 3 (seed 5) and 13 (seed 6)
algo:
  train_episodes: 20     # with 10: 500.0 and 473.1
  eval_episodes: 10      # GP-DQN's CartPole value: 5 lets a policy that fails now and then score 500
  lanes_per_individual: 10
  lane_pool: 160         # GP-DQN's CartPole pool: 160 lanes shared by the 20 individuals
  pg:
    steps_per_batch: 16  # one batch of updates per 16 steps of all lanes (the default: 64)
