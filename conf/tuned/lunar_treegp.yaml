# @package _global_
# Tree GP on LunarLander-v3 (4 actions: one float tree per action, argmax), sized for 2 cores.
evolution:
  mu: 50
  lambda_: 50
  generations: 60
algo:
  constant_range: [-2.0, 2.0]  # observations are O(1)
  reevaluation:
    simulation_budget: 5
    budget_schedule: [[20, 10], [40, 20]]
  final_pick: best             # see conf/tuned/cartpole_treegp.yaml
