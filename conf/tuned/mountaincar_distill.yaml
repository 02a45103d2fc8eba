# @package _global_
# MountainCar, distilled from a DQN teacher (teacher=auto: PPO rarely finds the goal of this
# sparse task): 80 + 80 from random trees of every primitive, term mutations, 5 offspring fitted
# per one assessed, states weighted by the teacher's Q gap, every individual within complexity
# 20; then the final search (the fittest of the 20 candidates, paired (1+8) return steps), the
# pick the best of the 20 on 300 paired episodes, then pruned. Within 10M frames a seed, the teacher's and the final steps' counted: evolution stops
# at 7M, and the final search takes the 2 fittest for 15 steps (about 1.7M frames; seed 5 with 8M
# and 5 x 30, 17.6M in all: -104.29 @ 15). The 45M-frame setting's rows: docs/results.md
evolution:
  mu: 80
  lambda_: 80
  generations: 240
  max_frames: 7000000
  height_limit: 5
  complexity_limit: 20
algo:
  prescreen: 5
  fit:
    weight: gap
  term_mutation_rate: 0.3
final_validation:
  candidates: 20
  episodes: 300
final_search:
  top: 2
  steps: 15
  mutants: 8
  mutation_rate: 0.3
  insert_rate: 0.1
  shrink_rate: 0.1
  max_complexity: 20
final_prune:
  episodes: 30
  max_steps: 10
