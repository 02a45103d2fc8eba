# @package _global_
# GP-DQN on CartPole-v1 (buffer: none, the thesis' best; conf/buffer/gpdqn_cartpole.yaml).
# 10 assessment episodes: with 5, a policy that fails now and then can score 500 by luck and be
# recommended (seen: fitness 500, re-measured 280.7 on 100 fresh episodes).
# Training: 160 env lanes shared by the 20 individuals, at most 10 each (algo.lane_pool), and
# one DQN update per 16 env steps of all lanes on those 16 steps (train_freq 16), the target
# copied every 12 updates (192 env steps; the default is 200 updates at one update per step).
# The 5 seeds gave 492.4 +- 9.2 in about 25 s each, against 496.2 +- 5.4 in 2.0 min with 20 x 4
# bound lanes and an update every step (train_freq 8 with the pool: 491.3 +- 5.9). It is what
# meets the training throughput target (scripts/bench.py gpdqn: 0.34x raw stepping; 0.29-0.32x
# with train_freq 8, 0.10x with an update every step).
evolution:
  generations: 40
algo:
  eval_episodes: 10
  lanes_per_individual: 10
  lane_pool: 160
  dqn:
    train_freq: 16
target:
  interval: 12
