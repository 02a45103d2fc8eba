# @package _global_
# Linear GP (Videau et al. 2022, Brameier & Banzhaf register machines): mutation only, one
# episode per new program plus re-evaluation rounds, tournament survivors (gp_torchrl/linear/).
defaults:
  - /constant_search@algo.constant_search: default  # the one block (conf/constant_search/default.yaml)
  - _self_

algo:
  name: lineargp
  operators: small             # small: + - * / and the branches if_gt, if_lt; extended, all, a list
  calculation_registers: 4     # registers r0.. (the first n_actions are the outputs, argmax)
  constants: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0]  # read-only constant registers
  init_min_length: 2           # instructions of an initial program
  init_max_length: 5
  max_length: 128
  tournament_size: 5           # survivors: tournaments on (mean return, then complexity)
  mutation:                    # each tried independently per offspring (Videau's linGP.mutate)
    p_delete: 0.6              # deletion twice as likely as insertion
    p_insert: 0.3
    p_swap: 0.1
    p_modify: 0.5              # register, op or constant (+ N(0, constant_sigma)) change
    constant_sigma: 1.0
  final_pick: videau           # best.json: videau = the least complex among those with at least
  final_pick_share: 0.8        #   this share of the most episodes; best = the highest mean return
  final_pick_min_episodes: 10  #   among those with at least this many episodes
  reevaluation:
    simulation_budget: 5
    parallel_update: 16
    exploration_c: 0.0
    budget_schedule: [[50, 10], [100, 20], [190, 50]]
evolution:
  mu: 100
  lambda_: 100
  generations: 200
  cxpb: 0.0                    # mutation only
  mutpb: 1.0
