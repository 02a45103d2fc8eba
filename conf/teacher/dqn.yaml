# DQN teacher (TorchRL: QValueActor MLP, EGreedyModule, Collector, replay buffer, DQNLoss, HardUpdate)
kind: dqn
hidden: [256, 256]
activation: relu
envs: 4                   # collector lanes
steps: 1                  # steps per lane per collector batch
updates: 1                # gradient updates per collector batch
batch_size: 128
buffer_size: 50000
learning_starts: 1000     # frames before the first update
lr: 0.00063
gamma: 0.99
loss: smooth_l1           # DQNLoss loss_function: l2 | smooth_l1
target_interval: 250      # HardUpdate: updates between target copies
eps_start: 1.0
eps_end: 0.1
eps_frames: 12000         # linear decay over this many frames
grad_clip: 10.0
max_frames: 200000
eval_every: 2500          # collector batches between greedy measures (best weights kept)
eval_episodes: 20
stop_return: null
final_episodes: 100
target_return: null
