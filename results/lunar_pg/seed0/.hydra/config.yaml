seed: 0
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
env:
  name: lunar
  id: LunarLander-v3
  max_episode_steps: 1000
  workers: 1
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_episodes: null
  max_frames: 25000000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 6
  complexity_limit: null
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 3
final_prune:
  episodes: 0
  max_steps: 20
final_validation:
  candidates: 0
  episodes: 100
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
  name: pg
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
  train_episodes: 2
  eval_episodes: 20
  lanes_per_individual: 4
  lane_pool: null
  train_survivors: false
  reassess_episodes: 10
  lamarckian: true
  constant_relative: true
  pg:
    loss: reinforce
    gamma: 0.99
    gae_lambda: null
    steps_per_batch: 64
    epochs: 1
    minibatches: 1
    clip_epsilon: 0.2
    entropy_coeff: 0.0
    lr: 0.01
    critic_lr: 0.01
    critic_hidden: 32
    grad_clip: 10.0
    normalize_advantage: true
    init_std: 0.5
  injection:
    every: 0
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
