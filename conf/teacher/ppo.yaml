# PPO teacher (TorchRL: ProbabilisticActor, categorical head, ClipPPOLoss, GAE, Collector)
kind: ppo
hidden: [64, 64]          # MLP of the actor (and of the critic)
activation: tanh
envs: 16                  # collector lanes
steps: 1024               # steps per lane per collector batch
minibatch: 64
epochs: 4
lr: 0.0003                # Adam (eps 1e-5)
gamma: 0.999
gae_lambda: 0.98
clip: 0.2
entropy: 0.01
critic_coeff: 0.5
grad_clip: 0.5
max_frames: 2000000       # training budget
eval_every: 2             # collector batches between greedy measures (best weights kept)
eval_episodes: 20
stop_return: null         # stop once a greedy measure reaches this
final_episodes: 100       # the kept teacher's return, recorded in teacher.json
target_return: null       # a teacher below this on final_episodes stops the run
