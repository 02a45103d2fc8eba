# algo.constant_search, the memetic search on the constants (not in the thesis nor in Videau's
# code), off at top 0; one block for every algorithm, tuned files override it. Each generation
# the `top` fittest with constants get `steps` paired (1+1) steps: a mutant and its parent run
# `episodes` common start states each, greedy; the mutant replaces the parent if at least as
# good (mutants > 1: the best of that many, (1+lambda) steps). Each constant changes with
# probability `rate` (one at least), by c * exp(N(0, log_sigma)) or c + N(0, sigma (|c| + 0.1));
# or, `mutation_rate` of the mutants, by the algorithm's mutation; or, `insert_rate` of the
# others, by a new constant term (trees: add(s, c) / mul(s, c) for a random subtree s; Linear
# GP: r = x + c / r = x * c); or, `shrink_rate` of the others, made smaller (mutShrink, or an
# effective line deleted). Every key's doc and bounds: gp_torchrl/run/config.py.
top: 0
steps: 1
episodes: 50
mutants: 1
rate: 0.7
log_sigma: 0.5
sigma: 0.1
mutation_rate: 0.0
insert_rate: 0.0
shrink_rate: 0.0
ties: accept            # accept a tie, or (simpler) only from a mutant not more complex
max_complexity: null    # else: no mutant grows past this complexity (or its parent's)
insert_grid: 0          # Linear GP: >= 2 values of an inserted constant at once (trees: 0)
