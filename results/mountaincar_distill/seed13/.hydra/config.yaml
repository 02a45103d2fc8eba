seed: 13
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
env:
  name: mountaincar
  id: MountainCar-v0
  max_episode_steps: 200
  workers: 1
evolution:
  mu: 80
  lambda_: 80
  generations: 240
  max_episodes: null
  max_frames: 7000000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 5
  complexity_limit: 20
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 3
final_prune:
  episodes: 30
  max_steps: 10
final_validation:
  candidates: 20
  episodes: 300
  pool: fittest
  tolerance: 0.0
  min_return: null
final_search:
  top: 2
  steps: 15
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
teacher:
  kind: dqn
  target_return: -110
  hidden:
  - 256
  - 256
  activation: relu
  envs: 1
  steps: 16
  lr: 0.004
  gamma: 0.98
  grad_clip: 10.0
  max_frames: 120000
  eval_every: 625
  eval_episodes: 10
  stop_return: -100
  final_episodes: 100
  attempts: 2
  updates: 8
  batch_size: 128
  buffer_size: 10000
  learning_starts: 1000
  loss: smooth_l1
  target_interval: 300
  eps_start: 1.0
  eps_end: 0.07
  eps_frames: 24000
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
