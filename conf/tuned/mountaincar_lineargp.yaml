# @package _global_
# Linear GP on MountainCar-v0 (3 output registers, argmax), sized for 2 cores (history:
# docs/tuning-history.md)
evolution:
  mu: 50
  lambda_: 50
  generations: 25
algo:
  init_min_length: 5     # Videau's 2..5 programs shrank to one instruction under deletion
  init_max_length: 15
  reevaluation:
    budget_schedule: [[10, 10], [25, 20], [40, 40]]
  final_pick: best       # Videau's least-complex pick chose an early x3 > x0 at 128 (CartPole)
  constant_search:       # without it every seed stopped at "push with the velocity" (-117..-136)
    top: 8
    steps: 4
    episodes: 20         # 20 paired episodes a step pay for the larger grid
    mutation_rate: 0.5
    insert_rate: 0.3
    insert_grid: 96      # the position threshold needs c within ~0.05: 96 values over 1..10
final_validation:        # the pick and the 9 next fittest on 100 paired fresh episodes
  candidates: 10
