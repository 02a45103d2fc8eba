# @package _global_
# Tree GP on MountainCar-v0 (3 actions: one float tree per action, argmax; history:
# docs/tuning-history.md)
evolution:
  mu: 50
  lambda_: 50
  generations: 50
algo:
  constant_range: [-1.0, 1.0]  # Videau's U(-20, 20) is far off the velocity's scale (< 0.07)
  reevaluation:
    budget_schedule: [[10, 10], [25, 20], [40, 40]]
  final_pick: best             # Videau's least-complex pick chose an early x3 > x0 (CartPole)
  constant_search:             # without it every seed stopped at "push with the velocity"
    top: 8
    steps: 4
    mutation_rate: 0.5
