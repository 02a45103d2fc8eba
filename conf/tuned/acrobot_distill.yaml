# @package _global_
# Acrobot-v1 distilled from its DQN teacher (teacher=auto: conf/teacher/tuned/auto_acrobot.yaml):
# 40 + 40 for 30 generations from sparse linear trees (0 to 3 inputs each), varied by adding,
# dropping and changing terms, every individual within the issue's complexity of 15; the pick and
# 5 more of the first front on 100 paired episodes. Chosen on seed 5: -74.96 @ 9 (distill's
# defaults, 10 generations of 20 halfandhalf trees: -85.46 @ 20; its teacher -80.37)
evolution:
  mu: 40
  lambda_: 40
  generations: 30
  height_limit: 5
  complexity_limit: 15
algo:
  init: linear
  linear_terms: [0, 3]
  term_mutation_rate: 0.5
final_validation:
  candidates: 6
  pool: front
