# Polyak averaging after every update: target = tau * online + (1 - tau) * target
defaults:
  - /schema/target/default@_here_
  - _self_
mode: soft
