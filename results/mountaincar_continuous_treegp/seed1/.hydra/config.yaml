seed: 1
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
env:
  name: mountaincar_continuous
  id: MountainCarContinuous-v0
  max_episode_steps: 999
  workers: 1
evolution:
  mu: 100
  lambda_: 100
  generations: 200
  max_episodes: null
  max_frames: 2600000
  cxpb: 0.1
  mutpb: 0.9
  height_limit: 17
  complexity_limit: 10
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 4
final_prune:
  episodes: 0
  max_steps: 20
final_validation:
  candidates: 6
  episodes: 100
  pool: front
  tolerance: 0.0
  min_return: null
final_search:
  top: 3
  steps: 10
  episodes: 60
  mutants: 1
  rate: 0.7
  log_sigma: 0.5
  sigma: 0.1
  mutation_rate: 0.0
  insert_rate: 0.0
  shrink_rate: 0.0
  ties: accept
  max_complexity: null
  insert_grid: 0
algo:
  name: treegp
  primitives:
  - add
  - sub
  - mul
  - div
  - dif
  constant_range:
  - -20.0
  - 20.0
  constant_mutation_rate: 0.2
  constant_sigma: 0.1
  constant_search:
    top: 5
    steps: 1
    episodes: 20
    mutants: 1
    rate: 0.7
    log_sigma: 0.5
    sigma: 0.1
    mutation_rate: 0.0
    insert_rate: 0.0
    shrink_rate: 0.0
    ties: accept
    max_complexity: null
    insert_grid: 0
  final_pick: videau
  final_pick_share: 0.8
  final_pick_min_episodes: 10
  reevaluation:
    simulation_budget: 5
    parallel_update: 16
    exploration_c: 0.0
    budget_schedule:
    - - 50
      - 10
    - - 100
      - 20
    - - 190
      - 50
  node_replacement_rate: 0.4
