# @package _global_
# Pendulum-v1 distilled from its own SAC teacher (teacher=auto: SAC for Box actions), within the
# issue's budget (5M frames a seed, the teacher's included). Plain action regression fits a weak
# PD (docs/continuous.md); weighting each state by how much the action matters there (the
# critic's Q spread, algo.fit.weight=gap) keeps the swing-up's catch. 40 + 40 within complexity
# 30, 5 fitted per one assessed (the prescreen: the best imitators run), the pick and 5 more of
# the first front on 100 paired episodes, then the return-driven final search on the 3 fittest,
# which may also scale a formula's output: imitation leaves the gain low where the teacher
# saturates, and the clipped formula pushes harder at 4-128 times it.
# Chosen on seeds 5-8: -164.7, -162.6, -183.3, -167.7 (-169.6; 10 steps without the scaling and
# max_frames 4.5M -193.1, the scaling with 10 steps -173.6, 40 steps without it -185.8; without
# the prescreen -330.3, prescreen 10 -319.8; distill's defaults on seeds 5 and 6 -1174.2 and
# -977.8, with the weighting alone -847.0 and -720.8)
evolution:
  mu: 40
  lambda_: 40
  generations: 200          # max_frames ends it first (about 29 generations)
  max_frames: 3500000       # + the generation that crosses it (120k) + the final steps' <= 1.32M
  complexity_limit: 30      # the issue's readable size
algo:
  prescreen: 5              # 200 fitted a generation, the 40 agreeing most with the teacher run
  fit:
    weight: gap             # states weighted by the teacher critic's Q spread over the actions
final_validation:           # the pick and 5 more of the first front on 100 paired episodes
  candidates: 6
  pool: front
final_search:               # the 3 fittest: 20 paired steps (the default) of 20 episodes on
  top: 3                    # their constants, or (30 %) a constant term put in, or (half the
  episodes: 20              # others) one output times each of 0.5, 2, 4 and 8 at once; never
  insert_rate: 0.3
  scale_rate: 0.5           # past complexity 30
  max_complexity: 30
