seed: 4
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
evolution:
  mu: 50
  lambda_: 50
  generations: 40
  max_episodes: null
  cxpb: 0.1
  mutpb: 0.9
  height_limit: 17
  init_min_depth: 1
  init_max_depth: 4
env:
  name: cartpole
  id: CartPole-v1
  max_episode_steps: 500
algo:
  name: treegp
  primitives: small
  constant_range:
  - -20.0
  - 20.0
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
    - - 10
      - 10
    - - 20
      - 20
buffer:
  mode: none
target:
  mode: hard
  interval: 200
