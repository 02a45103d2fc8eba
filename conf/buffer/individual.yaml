# one replay buffer per individual (transitions never mix individuals)
mode: individual
capacity: 20000     # transitions per individual
warmup: 256         # transitions an individual collects before its first update
