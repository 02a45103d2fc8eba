# @package _global_
# LunarLanderContinuous distilled from its PPO teacher (teacher=auto: rl-baselines3-zoo's PPO,
# 1M frames, conf/teacher/tuned/ppo_lunar_continuous.yaml): lunar_distill.yaml's sparse linear
# trees (one per action dimension, regressing the teacher's clipped action), every individual
# within complexity 60, and more generations within the 5M frames (the teacher's counted):
# cheaper assessments of more prescreened offspring (chosen on seed 6 against eval 10 and
# reassess 5: 40 generations instead of 21, validated candidates 202-235 against 86-238), then
# a return-driven final search that may also scale an output (seed 6: 255.3 at 38 against its
# 245.8 teacher; its searched candidates validated 257-260, the unsearched 207-221)
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_frames: 3900000  # (+ a generation's overshoot, the final search and the validation)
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
final_search:      # the 3 fittest: 10 paired steps of 20 episodes on their constants, or (30 %)
  top: 3           # a constant term put in, or (half the others) one output times each of
  steps: 10        # 0.5, 2, 4 and 8 at once; never past complexity 60, at most 1,200 episodes
  episodes: 20
  insert_rate: 0.3
  scale_rate: 0.5
  max_complexity: 60
  max_episodes: 1200
