# @package _global_
# Linear GP on CartPole-v1, sized for a 2-core machine (history: docs/tuning-history.md)
evolution:
  mu: 50
  lambda_: 50
  generations: 40
algo:
  init_min_length: 5     # Videau's 2..5 programs shrank to one instruction (~210) under deletion
  init_max_length: 15
  reevaluation:
    budget_schedule: [[10, 10], [20, 20]]
  final_pick: best       # Videau's least-complex pick chose an early x3 > x0 at 128 (seed 0)
