# @package _global_
# LunarLanderContinuous distilled from its PPO teacher (teacher=auto: rl-baselines3-zoo's PPO,
# 1M frames, conf/teacher/tuned/ppo_lunar_continuous.yaml): lunar_distill.yaml's sparse linear
# trees (one per action dimension, regressing the teacher's clipped action), every individual
# within complexity 60, and more generations within the 5M frames (the teacher's counted):
# cheaper assessments of more prescreened offspring (chosen on seed 6 against eval 10 and
# reassess 5: 40 generations instead of 21, validated candidates 202-235 against 86-238)
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_frames: 4500000  # (+ a generation's overshoot and the validation: under 5M)
  height_limit: 5
  complexity_limit: 60
algo:
  init: linear
  linear_terms: [0, 4]
  term_mutation_rate: 0.5
  prescreen: 10         # 400 offspring fitted a generation, the 40 agreeing most assessed
  eval_episodes: 5
  reassess_episodes: 2
final_validation:  # the pick and 5 more of the Pareto front on 100 paired episodes: the least
  candidates: 6    # complex within 10 of the best mean
  pool: front
  tolerance: 10.0
