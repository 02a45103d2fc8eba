seed: 2
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
env:
  name: lunar_continuous
  id: LunarLanderContinuous-v3
  max_episode_steps: 1000
  workers: 1
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_episodes: null
  max_frames: 3900000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 5
  complexity_limit: 60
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
  tolerance: 10.0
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
  insert_rate: 0.3
  shrink_rate: 0.0
  ties: accept
  max_complexity: 60
  insert_grid: 0
  scale_rate: 0.5
  scale_grid:
  - 0.5
  - 2.0
  - 4.0
  - 8.0
  max_episodes: 1200
teacher:
  kind: ppo
  target_return: 150
  hidden:
  - 64
  - 64
  activation: tanh
  envs: 16
  steps: 1024
  lr: 0.0003
  gamma: 0.999
  grad_clip: 0.5
  max_frames: 1000000
  eval_every: 4
  eval_episodes: 20
  stop_return: 260
  final_episodes: 100
  attempts: 1
  minibatch: 64
  epochs: 4
  gae_lambda: 0.98
  clip: 0.2
  entropy: 0.01
  critic_coeff: 0.5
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
    scale_rate: 0.0
    scale_grid:
    - 0.5
    - 2.0
    - 4.0
    - 8.0
    max_episodes: null
  eval_episodes: 5
  reassess_episodes: 2
  lanes_per_individual: 4
  train_survivors: false
  lamarckian: true
  constant_relative: true
  init: linear
  linear_terms:
  - 0
  - 4
  term_mutation_rate: 0.5
  prescreen: 10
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
