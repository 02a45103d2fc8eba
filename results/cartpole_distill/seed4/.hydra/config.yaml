seed: 4
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
env:
  name: cartpole
  id: CartPole-v1
  max_episode_steps: 500
  workers: 1
evolution:
  mu: 10
  lambda_: 10
  generations: 5
  max_episodes: null
  max_frames: 170000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 8
  complexity_limit: 6
  distinct_objectives: true
  init_min_depth: 1
  init_max_depth: 2
final_prune:
  episodes: 0
  max_steps: 20
final_validation:
  candidates: 3
  episodes: 10
  pool: fittest
  tolerance: 0.0
  min_return: null
final_search:
  top: 3
  steps: 5
  episodes: 5
  mutants: 1
  rate: 0.7
  log_sigma: 0.5
  sigma: 0.1
  mutation_rate: 0.0
  insert_rate: 0.5
  shrink_rate: 0.0
  ties: accept
  max_complexity: 6
  insert_grid: 0
teacher:
  kind: ppo
  target_return: 475
  hidden:
  - 64
  - 64
  activation: tanh
  envs: 8
  steps: 32
  lr: 0.001
  gamma: 0.98
  grad_clip: 0.5
  max_frames: 150000
  eval_every: 20
  eval_episodes: 5
  stop_return: 500
  final_episodes: 20
  attempts: 1
  minibatch: 256
  epochs: 20
  gae_lambda: 0.8
  clip: 0.2
  entropy: 0.0
  critic_coeff: 0.5
algo:
  name: distill
  primitives:
  - add
  - sub
  - mul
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
  eval_episodes: 2
  reassess_episodes: 1
  lanes_per_individual: 4
  train_survivors: false
  lamarckian: true
  constant_relative: true
  init: halfandhalf
  linear_terms:
  - 1
  - 4
  term_mutation_rate: 0.0
  prescreen: 30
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
    teacher_episodes: 4
    capacity: 200000
    states_per_generation: 20000
