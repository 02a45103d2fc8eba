# @package _global_
# Linear GP on LunarLander-v3 (4 output registers, argmax), on GP-DQN's budget of 25M frames
# (issue 19's fair comparison; the thesis ran it there, Fig. 5.6), sized like Tree GP's Lunar run
evolution:
  mu: 50
  lambda_: 50
  generations: 100000    # the frame budget bounds the run, not the generations
  max_frames: 25000000
algo:
  init_min_length: 5     # Videau's 2..5 programs shrank to one instruction under deletion
  init_max_length: 15
  reevaluation:
    budget_schedule: [[20, 10], [40, 20]]
  final_pick: best       # Videau's least-complex pick chose an early x3 > x0 at 128 (CartPole)
final_validation:        # the pick and the next 4 fittest on 100 paired episodes, as distill
  candidates: 5
