seed: 0
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
evolution:
  mu: 50
  lambda_: 50
  generations: 50
  max_episodes: null
  max_frames: null
  cxpb: 0.1
  mutpb: 0.9
  height_limit: 17
  init_min_depth: 1
  init_max_depth: 4
env:
  name: mountaincar
  id: MountainCar-v0
  max_episode_steps: 200
algo:
  name: treegp
  primitives: small
  constant_range:
  - -1.0
  - 1.0
  constant_mutation_rate: 0.2
  constant_sigma: 0.1
  node_replacement_rate: 0.4
  constant_search:
    top: 8
    steps: 4
    episodes: 50
    rate: 0.7
    log_sigma: 0.5
    sigma: 0.1
    mutation_rate: 0.5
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
    - - 25
      - 20
    - - 40
      - 40
buffer:
  mode: shared
  capacity: 200000
  warmup: 1024
target:
  mode: hard
  interval: 200
