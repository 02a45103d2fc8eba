# @package _global_
# Policy-gradient GP on CartPole-v1 (REINFORCE with a value baseline, the default loss), chosen
# on seeds 5-9 only (0-4 are the scored rows): 500.0, 500.0, 500.0, 491.5, 500.0 on 100 fresh
# episodes at 2.11M frames a seed (the earlier file, 20 generations of 10 assessment episodes
# and no validation: 500.0, 500.0, 500.0, 317.6, 455.7 at 0.8-1.2M; its row is in
# docs/results.md's history)
evolution:
  generations: 40
  max_frames: 1900000    # no generation starts past 1.9M frames: with the validation, ~2.1M a seed
algo:
  train_episodes: 20     # with 10: 500.0 and 473.1 on seeds 5 and 6
  eval_episodes: 20      # with 10, policies that fail now and then (seed 8: 317.6) scored 500
  lanes_per_individual: 10
  lane_pool: 160         # GP-DQN's CartPole pool: 160 lanes shared by the 20 individuals
  pg:
    steps_per_batch: 16  # one batch of updates per 16 steps of all lanes (the default: 64)
final_validation:        # the pick and the next 4 fittest on 50 paired fresh episodes
  candidates: 5
  episodes: 50
