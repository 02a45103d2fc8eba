# one replay buffer that all individuals write to and sample from
defaults:
  - /schema/buffer/default@_here_
  - _self_
mode: shared
capacity: 200000    # transitions in all (the population shares it)
warmup: 1024        # a wider first sample for many writers
