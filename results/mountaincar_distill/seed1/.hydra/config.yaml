seed: 1
device: cpu
final_eval_episodes: 100
final_validation:
  candidates: 20
  episodes: 300
  pool: fittest
  tolerance: 0.0
  min_return: null
final_search:
  top: 5
  steps: 30
  episodes: 50
  mutants: 8
  rate: 0.7
  log_sigma: 0.5
  sigma: 0.1
  mutation_rate: 0.3
  insert_rate: 0.1
  shrink_rate: 0.1
  ties: accept
  max_complexity: 20
  insert_grid: 0
final_prune:
  episodes: 30
  max_steps: 10
threads: 1
progress: false
logger: csv
resume: true
evolution:
  mu: 80
  lambda_: 80
  generations: 240
  max_episodes: null
  max_frames: null
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 5
  complexity_limit: 20
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 3
env:
  name: mountaincar
  id: MountainCar-v0
  max_episode_steps: 200
  workers: 1
teacher:
  kind: file
  path: results/mountaincar_distill/teacher
  target_return: null
algo:
  constant_search:
    top: 0
    steps: 1
    episodes: 50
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
  name: distill
  primitives: gpdqn
  constant_range:
  - -1.0
  - 1.0
  eval_episodes: 10
  reassess_episodes: 5
  lanes_per_individual: 4
  train_survivors: false
  lamarckian: true
  constant_mutation_rate: 0.2
  constant_sigma: 0.1
  constant_relative: true
  init: halfandhalf
  linear_terms:
  - 1
  - 4
  term_mutation_rate: 0.3
  prescreen: 5
  prescreen_states: 4096
  fit:
    loss: ce
    weight: gap
    temperature: 1.0
    steps: 100
    batch_size: 512
    lr: 0.05
    grad_clip: 10.0
  dagger:
    teacher_episodes: 20
    capacity: 200000
    states_per_generation: 20000
