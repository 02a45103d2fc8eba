# gp_torchrl: `python scripts/train.py env=lunar algo=gpdqn buffer=none target=hard seed=0`
defaults:
  - _self_              # first: the groups below (an algo's evolution sizes, tuned files) override it
  - env: cartpole
  - teacher: null       # algo=distill's neural teacher (conf/teacher: ppo, dqn, file)
  - algo: gpdqn
  # GP-DQN only (the baselines have no replay or target): the environment's best buffer
  # (conf/buffer/gpdqn_<env>.yaml; or buffer=none, individual, shared) and target=hard (or soft)
  - optional buffer: ${algo}_${env}
  - optional target: ${algo}
  # per-environment best settings (conf/tuned/<env>_<algo>.yaml), applied over the defaults above
  - optional tuned: ${env}_${algo}
  - optional teacher/tuned@teacher: ${teacher}_${env}   # per-environment teacher settings

seed: 0
device: cpu
final_eval_episodes: 100   # best.json is re-measured on this many fresh episodes
final_validation:          # before that, best.json's pick checked on fresh episodes (off below
  candidates: 0            #   2 candidates): it and the next fittest (this many in all) run
  episodes: 100            #   this many paired episodes each, and the highest mean is the pick
  pool: fittest            #   (or: the others from the first Pareto front, pool: front)
  tolerance: 0.0           #   (or: the least complex within this of the highest mean,
  min_return: null         #   or reaching this where it is lower)
final_search:              # first, the candidates' constants searched (off at top 0):
  top: 0                   #   this many of the fittest get `steps` paired steps of the constant
  steps: 20                #   search (algo.constant_search's keys; docs/algorithms.md)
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
final_prune:               # then best.json's pick made smaller (off at episodes 0): each
  episodes: 0              #   step it and every variant one edit smaller run this many paired
  max_steps: 20            #   episodes; the least complex variant at least as good replaces it
threads: 1                 # torch.set_num_threads
progress: true             # a progress bar per run
logger: csv                # csv | tensorboard | wandb
resume: true               # go on from checkpoint.json when the run folder holds one of this config

evolution:
  mu: 20                   # population size
  lambda_: 20              # offspring per generation
  generations: 10
  max_episodes: null       # optional episode budget: stop before a generation would exceed it
  max_frames: null         # optional frame budget: no generation starts once frames reach it
                           # (a run resumes under larger budgets: more generations or frames)
  cxpb: 0.3                # varOr: crossover probability
  mutpb: 0.6               # varOr: mutation probability (reproduction: 1 - cxpb - mutpb)
  height_limit: 8          # staticLimit on every tree's height
  complexity_limit: null   # staticLimit on an individual's complexity (trees; null: none)
  distinct_objectives: false  # NSGA-II (GP-DQN, Tree GP): true takes an individual whose (return,
                           # complexity) equals an earlier one's only after every distinct one
  init_min_depth: 1        # genHalfAndHalf depths of the initial population
  init_max_depth: 3

hydra:
  run:
    # one folder per command line, so that running the same command again resumes the run
    dir: outputs/${env.name}_${algo.name}_seed${seed}/${hydra.job.override_dirname}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${env.name}_${algo.name}_seed${seed}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [env, algo, seed, progress, resume, env.workers]  # (env.workers: the same run on every W)
