# @package _global_
# GP-DQN on MountainCar-v0 (buffer: shared, the thesis' best; conf/buffer/mountaincar.yaml).
# Returns vary a lot with the start position: more assessment episodes make selection reliable.
evolution:
  generations: 30
algo:
  eval_episodes: 20
  # the memetic constant search (gp_torchrl/constant_search.py; not in the thesis): each
  # generation the 8 fittest greedy policies get 4 paired (1+1) steps on 50 common start states,
  # half of the mutants by constant steps, half by the mutation (README, MountainCar)
  constant_search:
    top: 8
    steps: 4
    episodes: 50
    mutation_rate: 0.5
