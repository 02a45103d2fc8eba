# GP-DQN (Algorithm 3 of the thesis): Q-trees trained by DQN, selected by NSGA-II
defaults:
  - /constant_search@constant_search: default  # the one block (conf/constant_search/default.yaml)
  - _self_

name: gpdqn
primitives: gpdqn            # add sub mul div sin dif (Table 5.2)
constant_range: [-1.0, 1.0]  # initial constants ~ U(low, high)
train_episodes: 10           # M: DQN episodes per new individual
eval_episodes: 5             # E: greedy episodes that measure fitness
lanes_per_individual: 4      # N: env lanes each individual runs in parallel
lane_pool: null              # L: null binds N lanes to each individual (K x N lanes); a number
                             # makes L lanes shared by all, at most N per individual: a lane
                             # whose individual has started all its training episodes goes on
                             # with another's (training only; CPU)
train_survivors: false       # also keep training the survivors each generation
reassess_episodes: null      # else: this many more greedy episodes per survivor each generation,
                             # added to its returns (null or 0: none, as the thesis); best.json
                             # then recommends among the individuals re-assessed at least once
lamarckian: true             # write trained constants back into the trees
constant_mutation_rate: 0.2  # share of mutations that perturb constants (else subtree mutation)
constant_sigma: 0.1          # Gaussian constant mutation: c + N(0, sigma * |c|) ...
constant_relative: true      # ... or, when false, c + N(0, sigma)
dqn:
  gamma: 0.99
  lr: 0.01                   # Adam
  batch_size: 64             # transitions per individual per update (replay buffers)
  train_freq: 1              # env steps (of all lanes) per collector batch; >1 amortizes the
                             # updates over several steps (buffer none: trains on those steps)
  updates_per_step: 1        # gradient updates per collector batch (of train_freq env steps)
  loss: l2                   # l2 | smooth_l1 (Huber)
  grad_clip: 10.0            # per-individual gradient-norm clipping
  eps_start: 1.0             # epsilon-greedy (torchrl EGreedyModule), per individual: linear
  eps_end: 0.05              # from eps_start to eps_end over the first eps_decay (a fraction)
  eps_decay: 0.5             # of its train_episodes, counted in completed episodes
