# one replay buffer per individual (transitions never mix individuals)
defaults:
  - /schema/buffer/default@_here_
  - _self_
mode: individual
