# @package _global_
# Policy-gradient GP on MountainCar-v0: GP-DQN's MountainCar settings (its tuned file) with pg's
# defaults (REINFORCE with a value baseline); chosen on seed 5 alone (-105.31 @ 8 on 100 episodes,
# 21.6M frames; pg's defaults without the constant search -125.88 @ 18 on 3.5M). 0-4 are scored
evolution:
  generations: 30
  distinct_objectives: true  # else copies of the trivial -200 policy fill the population
algo:
  eval_episodes: 20          # returns vary a lot with the start position
  constant_search:           # the 4 fittest get 4 paired (1+4) steps on 50 common start states
    top: 4
    steps: 4
    mutants: 4
    mutation_rate: 0.5
    insert_rate: 0.3
    shrink_rate: 0.3
final_prune:
  episodes: 50               # best.json's pick pruned while 50 paired episodes lose nothing
