# gp_torchrl: `python scripts/train.py env=lunar algo=gpdqn buffer=none target=hard seed=0`
# Every key's default, bounds and doc live once, in the schema (gp_torchrl_run: RunConfig and the
# nodes it holds; docs/configuration.md lists them); the files below hold only what differs.
defaults:
  - gp_torchrl_run      # the schema's defaults (gp_torchrl/run/hydra_conf.py)
  - _self_              # then the groups below (an algo's evolution sizes, tuned files) override it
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

hydra:
  # no .hydra/ written by Hydra before scripts/train.py runs: train.py writes that record itself
  # once the run folder is accepted (a refused command leaves a folder's record as it was)
  output_subdir: null
  job_logging:
    handlers:
      file:
        delay: true  # train.log opened at its first record, not before main(): a read-only run
        # folder gets train.py's own one-line error (scripts/train.py), not logging's traceback
  run:
    # one folder per command line, so that running the same command again resumes the run
    dir: outputs/${env_folder:${env.name},${env.id}}_${algo.name}_seed${seed}/${inside:${hydra.job.override_dirname}}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${env_folder:${env.name},${env.id}}_${algo.name}_seed${seed}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [env, algo, seed, progress, resume, env.workers]  # (env.workers: the same run on every W)
