# gp_torchrl: `python scripts/train.py env=lunar algo=gpdqn buffer=none target=hard seed=0`
defaults:
  - env: cartpole
  - algo: gpdqn
  - buffer: ${env}      # the environment's best buffer (conf/buffer/<env>.yaml); or none, individual, shared
  - target: hard
  - _self_
  # per-environment best settings (conf/tuned/<env>_<algo>.yaml), applied over the defaults above
  - optional tuned: ${env}_${algo}

seed: 0
device: cpu
final_eval_episodes: 100   # best.json is re-measured on this many fresh episodes
threads: 1                 # torch.set_num_threads
progress: true             # a progress bar per run
logger: csv                # csv | tensorboard | wandb

evolution:
  mu: 20                   # population size
  lambda_: 20              # offspring per generation
  generations: 10
  cxpb: 0.3                # varOr: crossover probability
  mutpb: 0.6               # varOr: mutation probability (reproduction: 1 - cxpb - mutpb)
  height_limit: 8          # staticLimit on every tree's height
  init_min_depth: 1        # genHalfAndHalf depths of the initial population
  init_max_depth: 3

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d_%H-%M-%S}_${env.name}_${algo.name}_seed${seed}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${env.name}_${algo.name}_seed${seed}
  job:
    chdir: false
