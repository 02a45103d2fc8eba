# @package _global_
# Tree GP on CartPole-v1, sized for a 2-core machine (Videau: mu = lambda = 100, 200 generations).
# The final pick (least complex among the individuals with >= 80 % of the most episodes) needs
# generations after the first 500s appear, so that those become the most re-assessed.
evolution:
  mu: 50
  lambda_: 50
  generations: 40
algo:
  reevaluation:
    simulation_budget: 5
    budget_schedule: [[10, 10], [20, 20]]
  # best.json: the highest mean return among those with >= 10 episodes (Videau's pick, the least
  # complex among the most re-assessed, chose an early x3 > x0 at 128 on CartPole seed 0)
  final_pick: best
