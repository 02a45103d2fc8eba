# @package _global_
# CartPole distilled from a PPO teacher within 200k frames in all (teacher ~25-50k of them): few
# individuals, few episodes each, many more fitted than run (the prescreen costs no env frames);
# every individual within complexity 6 (a linear threshold on 2 or 3 inputs; its trees are then
# at most 2 high, so no height limit is needed)
evolution:
  mu: 10                  # 10 assessed a generation: a good individual costs 500 frames an episode
  lambda_: 10
  generations: 5          # the winners are mostly in the initial population; 5 generations reassess
  max_frames: 170000      # guard: no generation starts past it (a generation is at most 15k)
  complexity_limit: 6     # the goal's complexity, held by every individual
  init_max_depth: 2
  distinct_objectives: true  # keeps distinct formulas beside the copies of the best
algo:
  primitives: [add, sub, mul]  # a linear threshold needs no more; fewer draws wasted on div/sin/dif
  eval_episodes: 2        # a new individual: 2 episodes (bad ones end in ~10-50 frames)
  reassess_episodes: 1    # a survivor: 1 more a generation
  prescreen: 30           # 300 fitted per 10 run: those agreeing most with the teacher
  dagger:
    teacher_episodes: 4   # 2,000 teacher states start the dataset (the students' states join it)
final_validation:
  candidates: 3           # the 3 fittest on 10 paired episodes (at most 15k frames)
  episodes: 10
final_search:             # the 3 fittest final candidates: 5 paired steps of 5 episodes on their
  top: 3                  # constants, or (half the time) a constant term put in, never past 6
  steps: 5                # (at most 75k frames). Seeds 5-9: 494.6 (491.5 without it)
  episodes: 5
  insert_rate: 0.5
  max_complexity: 6
