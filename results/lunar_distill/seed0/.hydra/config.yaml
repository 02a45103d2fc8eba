seed: 0
device: cpu
final_eval_episodes: 100
final_validation:
  candidates: 0
  episodes: 100
final_prune:
  episodes: 0
  max_steps: 20
threads: 1
progress: false
logger: csv
resume: true
evolution:
  mu: 40
  lambda_: 40
  generations: 300
  max_episodes: null
  max_frames: 4600000
  cxpb: 0.3
  mutpb: 0.6
  height_limit: 5
  distinct_objectives: false
  init_min_depth: 1
  init_max_depth: 3
env:
  name: lunar
  id: LunarLander-v3
  max_episode_steps: 1000
teacher:
  kind: file
  path: results/lunar_distill/teacher
  target_return: null
algo:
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
buffer:
  mode: none
target:
  mode: hard
  interval: 200
