# Distillation: GP-DQN's (mu + lambda) loop where each new individual's constants are fitted to
# a neural teacher's outputs on a DAgger dataset instead of DQN episodes (gp_torchrl/algorithms/distill.py);
# fitness stays the real return on real episodes
defaults:
  - /constant_search@constant_search: default  # the one block (conf/constant_search/default.yaml)
  - _self_
  - override /teacher@_global_.teacher: ppo   # conf/teacher: ppo, dqn, file (teacher.path=...)
name: distill
primitives: gpdqn            # add sub mul div sin dif (as GP-DQN)
constant_range: [-1.0, 1.0]  # initial constants ~ U(low, high)
eval_episodes: 10            # greedy episodes that measure a new individual's fitness
reassess_episodes: 5         # more greedy episodes per survivor each generation (0: none)
lanes_per_individual: 4      # env lanes each individual runs in parallel
train_survivors: false       # (true: survivors are fitted and assessed afresh every generation)
lamarckian: true             # fitted constants written back into the trees
constant_mutation_rate: 0.2  # share of mutations that perturb constants (else subtree mutation)
constant_sigma: 0.1          # Gaussian constant mutation: c + N(0, sigma * |c|) ...
constant_relative: true      # ... or, when false, c + N(0, sigma)
init: halfandhalf            # initial trees: halfandhalf (evolution.init_*_depth) | linear
linear_terms: [1, 4]         # init linear: each tree c1*x_i + ... + ck*x_j + c, k in [least, most]
term_mutation_rate: 0.0      # share of the non-constant mutations that add, drop or change a term
prescreen: 1                 # individuals fitted per one assessed: the P x lambda fitted
                             #   offspring agreeing most with the teacher are assessed (1: off)
prescreen_states: 4096       # dataset states that agreement is measured on
fit:                         # constants fitted to the teacher (one Adam over all offspring)
  loss: ce                   # ce: teacher's greedy action | kl: its softmax | advantage: regression
  weight: none               # none | gap: states weighted by the teacher's max - min output
  temperature: 1.0           # kl only: teacher outputs / temperature before the softmax
  steps: 100                 # Adam steps per generation
  batch_size: 512            # states per step, the same for all individuals
  lr: 0.05
  grad_clip: 10.0            # per-individual gradient-norm clipping
dagger:
  teacher_episodes: 20       # greedy teacher episodes that start the dataset
  capacity: 200000           # states kept (the oldest overwritten first)
  states_per_generation: 20000  # at most this many of the students' visited states per generation
