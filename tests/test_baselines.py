"""Videau's re-evaluation loop (fitness, budget schedule, rounds, final pick) and Tree GP runs."""

import csv
import json
import math
import random

import pytest
from conftest import EVALUATE, run_script, train

from gp_torchrl.algorithms.reevaluation import (
    Reevaluation,
    ReevaluationSettings,
    pick_best_assessed,
    pick_most_assessed,
    simulation_budget,
    ucb_fitness,
)
from gp_torchrl.trees.evolution import Individual


# --- fitness and budget ---------------------------------------------------------------------------
def test_ucb_fitness_against_hand_computed_values():
    assert ucb_fitness([1.0, 2.0, 3.0], budget=5, offset=2, c=0.0) == 2.0
    # 2 + 1.5 * sqrt(log(5 + 2 + 1) / 3) = 2 + 1.5 * 0.8325546 = 3.2488319
    assert ucb_fitness([1.0, 2.0, 3.0], budget=5, offset=2, c=1.5) == pytest.approx(
        3.2488319, abs=1e-6
    )
    # one return, no offset: 10 + sqrt(2) * sqrt(log(11) / 1) = 10 + 1.41421 * 1.54851
    assert ucb_fitness([10.0], budget=10, offset=0, c=math.sqrt(2)) == pytest.approx(
        12.18991, abs=1e-4
    )
    with pytest.raises(ValueError):
        ucb_fitness([], budget=5, offset=0, c=0.0)


@pytest.mark.parametrize(
    ("generation", "budget"),
    [(0, 5), (1, 5), (50, 5), (51, 10), (100, 10), (101, 20), (190, 20), (191, 50), (999, 50)],
)
def test_budget_schedule_matches_videau_cartpole(generation, budget):
    schedule = [[50, 10], [100, 20], [190, 50]]
    assert simulation_budget(generation, 5, schedule) == budget
    # the order of the schedule's entries does not matter
    assert simulation_budget(generation, 5, schedule[::-1]) == budget


# --- rounds on hand-made individuals --------------------------------------------------------------
class Arm(Individual):
    """An individual whose every episode returns ``value`` (a deterministic bandit arm)."""

    def __init__(self, value: float, complexity: int = 1):
        super().__init__([])
        self.value, self.size = value, complexity


def fake_assess(log):
    def assess(individuals, episodes):
        log.append([ind.value for ind in individuals])
        return [[ind.value] * episodes for ind in individuals]

    return assess


def test_new_individuals_get_one_episode_and_rounds_go_to_the_fittest():
    log = []
    settings = ReevaluationSettings(simulation_budget=3, parallel_update=2)
    loop = Reevaluation(settings, fake_assess(log), complexity_of=lambda ind: ind.size)
    arms = [Arm(v) for v in (1.0, 5.0, 3.0, 4.0)]
    loop.assess_new(arms, budget=3)
    assert log == [[1.0, 5.0, 3.0, 4.0]]  # one batched call, one episode each
    assert [len(a.returns) for a in arms] == [1, 1, 1, 1]
    episodes = loop.rounds(arms, [0, 0, 0, 0], budget=3)
    assert episodes == 3 * 2
    # constant arms keep their fitness: every round picks the two best, 5 and 4
    assert log[1:] == [[5.0, 4.0]] * 3
    assert [len(a.returns) for a in arms] == [1, 4, 1, 4]
    assert [a.fitness.values for a in arms] == [(1.0, 1.0), (5.0, 1.0), (3.0, 1.0), (4.0, 1.0)]


def test_rounds_recompute_the_fitness_after_each_episode():
    """An arm that disappoints on re-evaluation loses its place to the next one."""
    log = []

    def assess(individuals, episodes):
        log.append([ind.value for ind in individuals])
        # the first episode of arm 9 was lucky: later ones return 0
        return [[0.0 if ind.value == 9.0 else ind.value] for ind in individuals]

    loop = Reevaluation(ReevaluationSettings(parallel_update=1), assess, lambda ind: 1)
    arms = [Arm(9.0), Arm(6.0), Arm(2.0)]
    for arm in arms:
        arm.returns = [arm.value]
    loop.rounds(arms, [1, 1, 1], budget=3)
    # round 1: arm 9 (fitness 9) -> returns 0 -> mean 4.5; round 2: arm 6; round 3: arm 6 (6 > 4.5)
    assert log == [[9.0], [6.0], [6.0]]
    assert arms[0].fitness.values[0] == pytest.approx(4.5)


def test_ties_go_in_heap_order_and_a_reassessed_individual_goes_behind():
    log = []

    def assess(individuals, episodes):  # every episode returns 1: all fitnesses stay equal
        log.append([[id(a) for a in arms].index(id(ind)) for ind in individuals])
        return [[1.0] for _ in individuals]

    loop = Reevaluation(ReevaluationSettings(parallel_update=1), assess, lambda ind: 1)
    arms = [Arm(1.0), Arm(1.0), Arm(1.0)]
    for arm in arms:
        arm.returns = [1.0]
    loop.rounds(arms, [1, 1, 1], budget=4)
    assert log == [[0], [1], [2], [0]]


def test_ucb_offset_and_budget_enter_the_fitness():
    loop = Reevaluation(
        ReevaluationSettings(parallel_update=1, exploration_c=2.0), fake_assess([]), lambda i: 3
    )
    arm = Arm(1.0)
    arm.returns = [1.0, 3.0]
    loop.rounds([arm], [2], budget=1)  # one more episode: returns [1, 3, 1]
    expected = (1.0 + 3.0 + 1.0) / 3 + 2.0 * math.sqrt(math.log(1 + 2 + 1) / 3)
    assert arm.fitness.values == (pytest.approx(expected), 3.0)


def test_final_pick_is_the_least_complex_among_the_most_assessed():
    arms = []
    for episodes, complexity, value in [(10, 9, 500.0), (9, 4, 480.0), (8, 2, 470.0),
                                        (7, 1, 500.0), (2, 1, 500.0)]:
        arm = Arm(value, complexity)
        arm.returns = [value] * episodes
        arm.fitness.values = (value, float(complexity))
        arms.append(arm)
    # 80 % of 10 = 8 episodes: candidates are the first three; the least complex is (8, 2)
    assert pick_most_assessed(arms, 0.8) is arms[2]
    assert pick_most_assessed(arms, 0.95) is arms[0]
    assert pick_most_assessed(arms, 0.7) is arms[3]


def test_best_pick_is_the_highest_mean_among_the_well_assessed():
    arms = []
    for episodes, complexity, value in [(300, 6, 128.0), (12, 9, 500.0), (15, 8, 500.0),
                                        (3, 1, 500.0), (40, 4, 480.0)]:
        arm = Arm(value, complexity)
        arm.returns = [value] * episodes
        arm.fitness.values = (value, float(complexity))
        arms.append(arm)
    # Videau's rule picks the old, much re-assessed individual; "best" the simplest 500 with
    # at least 10 episodes (the lucky 3-episode one is left out)
    assert pick_most_assessed(arms, 0.8) is arms[0]
    assert pick_best_assessed(arms, 10) is arms[2]
    assert pick_best_assessed(arms, 100) is arms[0]
    assert pick_best_assessed(arms, 1000) is arms[3]  # nobody has 1000: all are candidates


def test_settings_reject_impossible_values():
    with pytest.raises(ValueError):
        ReevaluationSettings(parallel_update=0)
    with pytest.raises(ValueError):
        ReevaluationSettings(simulation_budget=-1)
    with pytest.raises(ValueError):
        ReevaluationSettings(budget_schedule=[[10]])


# --- Tree GP through the Forest -------------------------------------------------------------------
def test_tree_gp_bool_policy_tree_drives_cartpole():
    """The classic `3*theta + theta_dot > 0` CartPole policy, as a Tree GP individual."""

    from conftest import compose_cfg

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.algorithms.treegp import TreeGP
    from gp_torchrl.trees.export import parse_tree

    cfg = compose_cfg(["algo=treegp", "env=cartpole"])
    ctx = RunContext(cfg, n_inputs=4, n_actions=2)
    algo = TreeGP(cfg, ctx)
    good = Individual([parse_tree("gt(add(mul(x2, 3.0), x3), 0.0)", algo.pset)])
    bad = Individual([parse_tree("gt(x0, 100.0)", algo.pset)])  # always pushes left
    returns = algo._assess([good, bad], 3)
    ctx.close()
    assert returns[0] == [500.0, 500.0, 500.0]
    assert all(r < 20 for r in returns[1])
    assert ctx.totals["episodes"] == 6


TINY = ["evolution.mu=6", "evolution.lambda_=6", "evolution.generations=3",
        "algo.reevaluation.simulation_budget=2", "algo.reevaluation.parallel_update=4",
        "algo.reevaluation.budget_schedule=[[1,3]]", "final_eval_episodes=3", "progress=false",
        "env.max_episode_steps=60"]


def run_train(run_dir, *overrides, timeout=300):
    return train(run_dir, overrides, timeout=timeout)


def read_stats(run_dir):
    with (run_dir / "stats.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_tree_gp_end_to_end_counts_episodes_exactly_and_writes_every_output(tmp_path):
    run_dir = tmp_path / "treegp"
    run_train(run_dir, "algo=treegp", *TINY)
    for name in ("stats.csv", "pareto.json", "best.json", "checkpoint.json", ".hydra"):
        assert (run_dir / name).exists(), name
    rows = read_stats(run_dir)
    assert [int(r["generation"]) for r in rows] == [0, 1, 2, 3]
    episodes = [int(r["episodes"]) for r in rows]
    # generation 0: 6 new + budget 2 x 4; later: 6 offspring + budget x 4 (budget 3 after gen 1)
    assert episodes == [6 + 2 * 4, 14 + 6 + 2 * 4, 28 + 6 + 3 * 4, 46 + 6 + 3 * 4]
    best = json.loads((run_dir / "best.json").read_text())
    assert best["algo"] == "treegp" and best["env"] == "CartPole-v1"
    assert best["episodes"] == 3 and len(best["trees"]) == 1  # one bool tree for two actions
    assert best["primitives"] == ["add", "sub", "mul", "div", "if_then_else", "gt", "and_", "or_"]
    pareto = json.loads((run_dir / "pareto.json").read_text())
    assert pareto and all(len(e["trees"]) == 1 for e in pareto)


@pytest.mark.slow
def test_a_finished_run_repicks_without_redoing_its_generations(tmp_path):
    run_dir = tmp_path / "treegp"
    run_train(run_dir, "algo=treegp", *TINY)
    stats = (run_dir / "stats.csv").read_text()
    checkpoint = (run_dir / "checkpoint.json").read_text()
    run_train(run_dir, "algo=treegp", *TINY, "algo.final_pick=best",
              "algo.final_pick_min_episodes=1", "final_eval_episodes=4")
    assert (run_dir / "stats.csv").read_text() == stats  # no generation ran again
    assert (run_dir / "checkpoint.json").read_text() == checkpoint
    best = json.loads((run_dir / "best.json").read_text())
    population = json.loads(checkpoint)["population"]
    top = max(p["fitness"][0] for p in population)
    assert best["fitness_return_mean"] == top and best["episodes"] == 4


@pytest.mark.slow
def test_tree_gp_uses_one_float_tree_per_action_for_more_than_two_actions(tmp_path):
    run_dir = tmp_path / "mc"
    run_train(run_dir, "algo=treegp", "env=mountaincar", *TINY[:-1], "env.max_episode_steps=30",
              "evolution.generations=1")
    best = json.loads((run_dir / "best.json").read_text())
    assert len(best["trees"]) == 3


# --- Linear GP through the run driver -------------------------------------------------------------
@pytest.mark.slow
def test_linear_gp_end_to_end_counts_episodes_and_its_best_json_replays(tmp_path):
    run_dir = tmp_path / "lineargp"
    run_train(run_dir, "algo=lineargp", *TINY)
    rows = read_stats(run_dir)
    episodes = [int(r["episodes"]) for r in rows]
    assert episodes == [6 + 2 * 4, 14 + 6 + 2 * 4, 28 + 6 + 3 * 4, 46 + 6 + 3 * 4]
    best = json.loads((run_dir / "best.json").read_text())
    assert best["algo"] == "lineargp" and "program" in best and "listing" in best
    assert len(best["formula"]) == 2  # two output registers (argmax) for CartPole's 2 actions
    assert best["episodes"] == 3
    # the saved program replays through scripts/evaluate.py (parsed, never evaluated)
    done = run_script(EVALUATE, [run_dir / "best.json", "episodes=3", "seed=7"])
    assert done.returncode == 0, done.stderr[-2000:]
    assert "mean" in done.stdout


def test_linear_gp_tournament_keeps_the_best_and_never_aliases_survivors():

    from conftest import compose_cfg

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.algorithms.lineargp import LinearGP
    from gp_torchrl.linear import Program

    cfg = compose_cfg(["algo=lineargp", "env=cartpole", "env.max_episode_steps=50"])
    cfg.algo.tournament_size = 4  # a tournament over the whole pool: always its best
    algo = LinearGP(cfg, RunContext(cfg, n_inputs=4, n_actions=2))
    pool = []
    for ret, comp in [(10.0, 1), (50.0, 3), (50.0, 2), (20.0, 1)]:
        program = Program([("add", 0, 4, 5)], algo.spec)
        program.fitness.values = (ret, float(comp))
        pool.append(program)
    random.seed(0)
    survivors = algo.select(pool, 3)
    # return ties go to the lower complexity: (50, 2) wins every tournament
    assert all(s.fitness.values == (50.0, 2.0) for s in survivors)
    assert len({id(s) for s in survivors}) == 3
    assert survivors[0] is pool[2]
