seed: 3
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
  mu: 20
  lambda_: 20
  generations: 10
  max_episodes: null
  max_frames: null
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 8
  complexity_limit: 10
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 3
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
teacher:
  kind: sac
  target_return: null
  hidden:
  - 64
  - 64
  activation: relu
  envs: 4
  steps: 8
  lr: 0.001
  gamma: 0.999
  grad_clip: 10.0
  max_frames: 40000
  eval_every: 100
  eval_episodes: 5
  stop_return: null
  final_episodes: 100
  updates: 8
  batch_size: 256
  buffer_size: 100000
  learning_starts: 1000
  loss: l2
  tau: 0.005
  alpha_init: 1.0
  ou_sigma: 2.24
  ou_theta: 5
  ou_frames: 30000
algo:
  name: distill
  primitives: gpdqn
  constant_range:
  - -1.0
  - 1.0
  constant_mutation_rate: 0.2
  constant_sigma: 0.1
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
  eval_episodes: 10
  reassess_episodes: 5
  lanes_per_individual: 4
  train_survivors: false
  lamarckian: true
  constant_relative: true
  init: halfandhalf
  linear_terms:
  - 1
  - 4
  term_mutation_rate: 0.0
  prescreen: 1
  prescreen_states: 4096
  fit:
    loss: ce
    weight: none
    temperature: 1.0
    steps: 100
    batch_size: 512
    lr: 0.05
    grad_clip: 10.0
  dagger:
    teacher_episodes: 20
    capacity: 200000
    states_per_generation: 20000
