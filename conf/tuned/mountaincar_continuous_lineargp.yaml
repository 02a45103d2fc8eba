# @package _global_
# MountainCarContinuous-v0, Linear GP: the issue's budget (5M env frames a seed); the gain on the
# velocity tuned by the paired constant search, as for Tree GP (docs/continuous.md). Chosen on
# seeds 5 and 6 (98.50 @ 1, 98.51 @ 8).
evolution:
  max_frames: 4200000    # (with the final steps' ~0.7M frames: under the issue's 5M a seed)
algo:
  constant_search:       # each generation, the 5 fittest with constants: a paired (1+1) step
    top: 5               #   on 20 common starts
    episodes: 20
final_search:            # then the 3 fittest final candidates' constants, 10 paired steps on
  top: 3                 #   20 starts
  steps: 10
  episodes: 20
final_validation:        # the pick and 5 more of the first front on 100 paired episodes
  candidates: 6
  pool: front
