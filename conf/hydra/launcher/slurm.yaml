# One SLURM job per sweep point (submitit; `sbatch` must be on the PATH):
#   python scripts/train.py -m hydra/launcher=slurm hydra.launcher.partition=cpu seed=0,1,2,3,4
#   python scripts/train.py -m hydra/launcher=slurm device=cuda hydra.launcher.gpus_per_node=1 ...
# submitit's logs and pickles land in hydra.sweep.dir/.submitit/<job id>/.
# Every field: hydra_plugins/hydra_submitit_launcher/config.py (SlurmQueueConf).
defaults:
  - submitit_slurm

timeout_min: 120         # wall-clock limit per job, minutes (a full LunarLander run may need more)
cpus_per_task: 2         # CPU cores per job (set `threads` to match for torch's intra-op threads)
mem_gb: 8                # memory per node, GB
gpus_per_node: null      # e.g. 1 with device=cuda
tasks_per_node: 1        # one training process per job
nodes: 1
partition: null          # your cluster's partition (null: the cluster's default)
account: null            # billing account, where the cluster requires one
qos: null                # quality of service, where the cluster uses it
array_parallelism: 256   # most jobs of the sweep's job array running at once
max_num_timeout: 0       # resubmissions after a timeout (runs resume from checkpoint.json only
                         # where the code supports it: keep 0 unless checked)
additional_parameters: {} # any other sbatch option, e.g. {mail-type: END, mail-user: me@x.org}
