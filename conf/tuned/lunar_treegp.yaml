# @package _global_
# Tree GP on LunarLander-v3 (4 actions: one float tree per action, argmax), on GP-DQN's budget of
# 25M frames (issue 19's fair comparison; results/lunar_treegp before it ran 60 generations, 1.7M)
evolution:
  mu: 50
  lambda_: 50
  generations: 100000    # the frame budget bounds the run, not the generations
  max_frames: 25000000
algo:
  constant_range: [-2.0, 2.0]  # observations are O(1)
  reevaluation:
    budget_schedule: [[20, 10], [40, 20]]
  final_pick: best             # see conf/tuned/cartpole_treegp.yaml
final_validation:              # the pick and the next 4 fittest on 100 paired episodes, as distill
  candidates: 5
