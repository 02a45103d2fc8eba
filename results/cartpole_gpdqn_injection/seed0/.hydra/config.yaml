seed: 0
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
  mu: 20
  lambda_: 20
  generations: 40
  max_episodes: null
  max_frames: 1900000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 8
  complexity_limit: null
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 3
final_prune:
  episodes: 0
  max_steps: 20
final_validation:
  candidates: 5
  episodes: 50
  pool: fittest
  tolerance: 0.0
  min_return: null
final_search:
  top: 0
  steps: 20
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
algo:
  name: gpdqn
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
  train_episodes: 10
  eval_episodes: 10
  lanes_per_individual: 10
  lane_pool: 160
  train_survivors: false
  reassess_episodes: null
  lamarckian: true
  constant_relative: true
  dqn:
    gamma: 0.99
    lr: 0.01
    batch_size: 64
    train_freq: 16
    updates_per_step: 1
    loss: l2
    grad_clip: 10.0
    eps_start: 1.0
    eps_end: 0.05
    eps_decay: 0.5
  injection:
    every: 2
    updates: 200
    capacity: 50000
    warmup: 256
    batch_size: 64
    lr: 0.01
    critic_hidden: 256
    critic_lr: 0.0003
    tau: 0.005
    policy_delay: 2
    policy_noise: 0.2
    noise_clip: 0.5
    grad_clip: 10.0
buffer:
  mode: none
  capacity: 20000
  warmup: 256
target:
  mode: hard
  interval: 12
  tau: 0.01
