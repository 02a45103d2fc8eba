# CartPole: rl-baselines3-zoo's PPO (500 within about 100k frames; here greedy 500 after
# 10-31k training frames on seeds 5-9), with cheap measures so the teacher stays under ~50k frames
envs: 8                   # zoo: n_envs 8
steps: 32                 # zoo: n_steps 32 (256 frames a batch)
minibatch: 256            # zoo: batch_size 256 (one minibatch a batch)
epochs: 20                # zoo: n_epochs 20
gae_lambda: 0.8           # zoo
gamma: 0.98               # zoo
entropy: 0.0              # zoo: ent_coef 0
lr: 0.001                 # zoo: 1e-3 (constant here, zoo's is linearly annealed)
max_frames: 150000        # a cap; the measures stop it far earlier
eval_every: 20            # a greedy measure every 5,120 frames
eval_episodes: 5          # at most 2,500 frames a measure
stop_return: 500          # stop at the first measure of 5 perfect episodes
final_episodes: 20        # the kept weights checked on 20 episodes (10k frames, not 100: 50k)
target_return: 475
