# @package _global_
# GP-DQN on MountainCar-v0, buffer shared (history: docs/tuning-history.md)
evolution:
  generations: 30
  distinct_objectives: true  # else copies of the trivial -200 policy filled 16-18 of 20 places
algo:
  eval_episodes: 20          # returns vary a lot with the start position
  constant_search:           # the 4 fittest get 4 paired (1+4) steps on 50 common start states
    top: 4
    steps: 4
    mutants: 4
    mutation_rate: 0.5       # half of the mutants by the mutation
    insert_rate: 0.3         # of the others 30 % insert a constant term
    shrink_rate: 0.3         # 30 % of the rest shrink (complexity can fall on ties)
final_prune:
  episodes: 50               # best.json's pick pruned while 50 paired episodes lose nothing
