# one replay buffer that all individuals write to and sample from
mode: shared
capacity: 200000    # transitions in all
warmup: 1024
