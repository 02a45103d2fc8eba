seed: 1
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
evolution:
  mu: 50
  lambda_: 50
  generations: 60
  max_episodes: null
  cxpb: 0.1
  mutpb: 0.9
  height_limit: 17
  init_min_depth: 1
  init_max_depth: 4
env:
  name: lunar
  id: LunarLander-v3
  max_episode_steps: 1000
algo:
  name: treegp
  primitives: small
  constant_range:
  - -2.0
  - 2.0
  constant_mutation_rate: 0.2
  constant_sigma: 0.1
  node_replacement_rate: 0.4
  final_pick: best
  final_pick_share: 0.8
  final_pick_min_episodes: 10
  reevaluation:
    simulation_budget: 5
    parallel_update: 16
    exploration_c: 0.0
    budget_schedule:
    - - 20
      - 10
    - - 40
      - 20
buffer:
  mode: none
target:
  mode: hard
  interval: 200
