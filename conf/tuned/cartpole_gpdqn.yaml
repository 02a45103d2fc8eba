# @package _global_
# GP-DQN on CartPole-v1: 5 seeds 492.4 +- 9.2 in ~25 s each (history: docs/tuning-history.md)
evolution:
  generations: 40
algo:
  eval_episodes: 10      # with 5, a policy that fails now and then scored 500 by luck
  lanes_per_individual: 10
  lane_pool: 160         # 160 lanes shared by the 20 individuals, at most 10 each
  dqn:
    train_freq: 16       # one update per 16 env steps: meets the throughput target
target:
  interval: 12           # 12 updates = 192 env steps (the default: 200 updates of one step)
