# Parallel local jobs (joblib, one process per job):
#   python scripts/train.py -m hydra/launcher=local env=cartpole seed=0,1,2,3,4
#   python scripts/train.py -m hydra/launcher=local hydra.launcher.n_jobs=4 seed=0,1,2,3
# Each job runs with `threads` torch threads (default 1): n_jobs * threads should not exceed the
# machine's cores. Fields: hydra_plugins/hydra_joblib_launcher/config.py.
defaults:
  - joblib

n_jobs: 2              # jobs running at once (-1: one per CPU core)
prefer: processes      # loky worker processes (torch and gymnasium are not thread-parallel)
verbose: 0             # > 0: joblib prints progress messages
