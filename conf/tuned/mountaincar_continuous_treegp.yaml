# @package _global_
# MountainCarContinuous-v0, Tree GP: the issue's budget (5M env frames a seed). The energy cost
# rewards the least push that still climbs, so the gain on the velocity matters (clip(13 v)
# 97.3, clip(6 v) 92, clip(100 v) 92; docs/continuous.md): the paired constant search tunes it,
# which evolution's few noisy episodes do not, and the final search on 60 paired starts sees
# the rare start where too low a gain fails. Chosen on seeds 5-9 (98.02 +- 0.6; the previous
# file, 20 final starts and max_frames 3.9M, 97.84 there).
evolution:
  max_frames: 2600000    # (the generation that crosses it and the final steps' up to ~1.7M frames: under 5M a seed)
  complexity_limit: 10   # the issue's readable size
algo:
  primitives: [add, sub, mul, div, dif]  # dif(k v, c, -c) is a readable soft sign(v) push
  constant_search:       # each generation, the 5 fittest with constants: a paired (1+1) step
    top: 5               #   on 20 common starts
    episodes: 20
final_search:            # then the 3 fittest final candidates' constants, 10 paired steps on
  top: 3                 #   60 starts
  steps: 10
  episodes: 60
final_validation:        # the pick and 5 more of the first front on 100 paired episodes
  candidates: 6
  pool: front
