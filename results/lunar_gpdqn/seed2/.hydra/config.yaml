seed: 2
device: cpu
final_eval_episodes: 100
threads: 1
progress: false
logger: csv
resume: true
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_episodes: null
  max_frames: 25000000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 6
  init_min_depth: 1
  init_max_depth: 3
env:
  name: lunar
  id: LunarLander-v3
  max_episode_steps: 1000
algo:
  name: gpdqn
  primitives: gpdqn
  constant_range:
  - -1.0
  - 1.0
  train_episodes: 2
  eval_episodes: 20
  lanes_per_individual: 4
  lane_pool: null
  train_survivors: false
  reassess_episodes: 10
  lamarckian: true
  constant_search:
    top: 0
    steps: 1
    episodes: 50
    rate: 0.7
    log_sigma: 0.5
    sigma: 0.1
    mutation_rate: 0.0
    insert_rate: 0.0
    ties: accept
  constant_mutation_rate: 0.2
  constant_sigma: 0.1
  constant_relative: true
  dqn:
    gamma: 0.99
    lr: 0.01
    batch_size: 64
    train_freq: 2
    updates_per_step: 1
    loss: l2
    grad_clip: 10.0
    eps_start: 1.0
    eps_end: 0.05
    eps_decay: 0.5
buffer:
  mode: none
target:
  mode: hard
  interval: 100
