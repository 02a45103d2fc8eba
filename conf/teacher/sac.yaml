# SAC teacher, Box action spaces (TorchRL: TanhNormal ProbabilisticActor, twin Q critics, SACLoss,
# SoftUpdate, Collector, replay buffer; as TorchRL's sota-implementations/sac)
kind: sac
hidden: [64, 64]          # MLP of the actor (and of each critic)
activation: relu
envs: 4                   # collector lanes
steps: 8                  # steps per lane per collector batch
updates: 8                # gradient updates per collector batch
batch_size: 256
buffer_size: 100000
learning_starts: 1000     # frames of uniform random actions before the first update
lr: 0.001                 # Adam
gamma: 0.99
loss: l2                  # SACLoss loss_function: l2 | smooth_l1
tau: 0.005                # SoftUpdate
alpha_init: 1.0           # entropy coefficient at the start (learned; target entropy -A)
ou_sigma: 0.0             # Ornstein-Uhlenbeck noise on the actor's samples (0: none)
ou_theta: 0.15
ou_frames: 10000          # its scale annealed to 0 over this many frames
grad_clip: 10.0
max_frames: 24000
eval_every: 100           # collector batches between greedy measures (best weights kept)
eval_episodes: 10
stop_return: null
final_episodes: 100
target_return: null
