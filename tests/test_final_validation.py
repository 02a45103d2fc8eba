"""The final validation of best.json's pick (``final_validation``): the candidates beside the
recommended pick, the choice on paired fresh episodes, and runs that validate."""

import json
from pathlib import Path

import pytest
from conftest import ROOT, RUNS, run_script, stats_rows, train
from test_prune import algorithm_for, individual, scripted_returns

from gp_torchrl.algorithms.algorithm import DIVERGED_RETURN
from gp_torchrl.linear import Instruction, Program
from gp_torchrl.trees.export import to_string


def with_fitness(ind, ret, complexity, returns=None):
    ind.fitness.values = (ret, complexity)
    ind.returns = list(returns if returns is not None else [ret] * 10)
    return ind


# --- the candidates -------------------------------------------------------------------------------
def test_candidates_are_the_pick_then_the_fittest_distinct_others():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    trees = {name: individual(algorithm, texts) for name, texts in {
        "a": ["x0", "x1", "x0"], "b": ["x1", "x1", "x0"], "c": ["x0", "x0", "x0"],
        "d": ["x1", "x0", "x1"], "e": ["x0", "x1", "x1"]}.items()}
    pick = with_fitness(trees["c"], -120.0, 3)
    population = [
        with_fitness(trees["a"], -110.0, 5),
        with_fitness(trees["b"], -110.0, 3),  # as good as a and simpler: before it
        pick,
        with_fitness(individual(algorithm, ["x0", "x1", "x0"]), -100.0, 5),  # a copy of a
        with_fitness(trees["d"], DIVERGED_RETURN, 3),  # diverged: never a candidate
        with_fitness(trees["e"], -130.0, 3),
    ]
    chosen = algorithm.final_candidates(population, pick, 4)
    assert [to_string(ind) for ind in chosen] == [
        to_string(pick), ["x0", "x1", "x0"], ["x1", "x1", "x0"], ["x0", "x1", "x1"]]
    assert chosen[0] is pick and chosen[1] is population[3]  # the first of a's copies by rank
    assert len(algorithm.final_candidates(population, pick, 2)) == 2
    assert len(algorithm.final_candidates(population, pick, 50)) == 4  # a, b, c, e


def test_baseline_candidates_need_the_final_picks_episodes():
    """Linear GP (and Tree GP): beside the pick, only those with at least
    ``algo.final_pick_min_episodes`` episodes, as the ``best`` pick asks."""
    algorithm = algorithm_for(["algo=lineargp", "env=mountaincar",
                               "algo.final_pick_min_episodes=5"], 2, 3)
    spec = algorithm.spec
    x0, first = spec.input_offset, spec.constant_offset
    programs = [Program([Instruction("add", 0, x0, first + c)], spec) for c in range(4)]
    pick = with_fitness(programs[0], -115.0, 2, [-115.0] * 20)
    few = with_fitness(programs[1], -100.0, 2, [-100.0] * 4)  # the fittest, on 4 episodes
    enough = with_fitness(programs[2], -110.0, 2, [-110.0] * 5)
    more = with_fitness(programs[3], -112.0, 2, [-112.0] * 30)
    chosen = algorithm.final_candidates([few, enough, pick, more], pick, 10)
    assert chosen == [pick, enough, more]


def test_front_candidates_are_the_pick_then_the_non_dominated_fittest_first():
    """``pool="front"``: beside the pick, only individuals no other beats on both return and
    complexity, the fittest first, so the candidates span the return a complexity costs."""
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    texts = [["x0", "x1", "x0"], ["x1", "x1", "x0"], ["x0", "x0", "x0"], ["x1", "x0", "x1"],
             ["x0", "x1", "x1"]]
    a, b, c, d, e = (individual(algorithm, t) for t in texts)
    population = [with_fitness(a, -100.0, 9), with_fitness(b, -105.0, 9),  # b: a beats it
                  with_fitness(c, -110.0, 5), with_fitness(d, -120.0, 3),
                  with_fitness(e, -115.0, 6)]  # e: c beats it
    chosen = algorithm.final_candidates(population, a, 10, pool="front")
    assert chosen == [a, c, d]
    assert algorithm.final_candidates(population, a, 10) == [a, b, c, e, d]  # the fittest
    assert algorithm.final_candidates(population, a, 2, pool="front") == [a, c]


# --- the choice -----------------------------------------------------------------------------------
def test_validation_takes_the_highest_mean_on_its_episodes_in_one_batch():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    candidates = [with_fitness(individual(algorithm, texts), ret, cx) for texts, ret, cx in [
        (["x0", "x1", "x0"], -100.0, 3), (["x1", "x1", "x0"], -105.0, 3),
        (["x0", "x0", "add(x0, x1)"], -106.0, 5), (["x1", "x0", "x1"], -107.0, 3)]]
    fresh = {("x0", "x1", "x0"): -115.0, ("x1", "x1", "x0"): -108.0,
             ("x0", "x0", "add(x0, x1)"): -104.0, ("x1", "x0", "x1"): -104.0}
    log = []
    scripted_returns(algorithm, lambda trees: fresh[tuple(trees)], log)
    best, rank, mean, means = algorithm.validate(candidates, 7)
    assert means == [-115.0, -108.0, -104.0, -104.0]
    # -104 twice: the least complex of the two
    assert best is candidates[3] and rank == 3 and mean == -104.0
    assert log == [(4, 7)]
    assert best.fitness.values == (-107.0, 3) and best.returns == [-107.0] * 10  # the run's
    # on a tie of mean and complexity: the first (the recommended pick comes first)
    scripted_returns(algorithm, lambda trees: -110.0, log)
    assert algorithm.validate(candidates, 2)[:2] == (candidates[0], 0)


def test_validation_with_a_tolerance_takes_the_least_complex_close_to_the_highest_mean():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    candidates = [with_fitness(individual(algorithm, texts), ret, cx) for texts, ret, cx in [
        (["add(x0, x1)", "x1", "add(x0, x1)"], -100.0, 7), (["x1", "x1", "add(x0, x1)"], -101.0, 5),
        (["x0", "x1", "x1"], -102.0, 3), (["x1", "x0", "x0"], -103.0, 3)]]
    fresh = {("add(x0, x1)", "x1", "add(x0, x1)"): -100.0, ("x1", "x1", "add(x0, x1)"): -104.0,
             ("x0", "x1", "x1"): -111.0, ("x1", "x0", "x0"): -106.0}
    scripted_returns(algorithm, lambda trees: fresh[tuple(trees)], [])
    assert algorithm.validate(candidates, 3)[:3] == (candidates[0], 0, -100.0)
    assert algorithm.validate(candidates, 3, tolerance=5.0)[:3] == (candidates[1], 1, -104.0)
    # within 6: -106 at complexity 3; -111 is as simple but out of reach
    assert algorithm.validate(candidates, 3, tolerance=6.0)[:3] == (candidates[3], 3, -106.0)
    # within 11: both of complexity 3, then the higher mean (-106 against -111)
    assert algorithm.validate(candidates, 3, tolerance=11.0)[:2] == (candidates[3], 3)
    # min_return: the least complex reaching it (where it is below the highest mean less the
    # tolerance); above the highest mean it changes nothing
    assert algorithm.validate(candidates, 3, min_return=-104.5)[:2] == (candidates[1], 1)
    assert algorithm.validate(candidates, 3, min_return=-107.0)[:2] == (candidates[3], 3)
    assert algorithm.validate(candidates, 3, tolerance=5.0, min_return=-90.0)[:2] == (
        candidates[1], 1)
    assert algorithm.validate(candidates, 3, min_return=-90.0)[:2] == (candidates[0], 0)


def test_validation_on_real_episodes_counts_them_and_closes_its_env():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar", "env.max_episode_steps=30"],
                              2, 3)
    candidates = [with_fitness(individual(algorithm, texts), -30.0, 3) for texts in
                  (["x0", "x1", "x0"], ["x1", "x1", "x0"], ["x1", "x0", "x1"])]
    best, rank, mean, _ = algorithm.validate(candidates, 4)
    assert algorithm.ctx.totals["episodes"] == 3 * 4
    assert algorithm.ctx.totals["frames"] == 3 * 4 * 30  # none reaches the goal in 30 steps
    assert mean == -30.0 and rank == 0 and best is candidates[0]
    assert algorithm.ctx._lanes == {}


# --- runs and config ------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "treegp"])
def test_a_finished_run_validated_again_only_redoes_best_json_and_counts_it(algo, tmp_path):
    run = list(RUNS[algo])
    if algo == "treegp":  # (its tiny run has few individuals with 10 episodes)
        run.append("algo.final_pick_min_episodes=1")
    train(tmp_path / "run", run)
    before = stats_rows(tmp_path / "run")
    plain = json.loads((tmp_path / "run" / "best.json").read_text())
    assert "validated" not in plain
    validation = ["final_validation.candidates=3", "final_validation.episodes=4"]
    train(tmp_path / "run", [*run, *validation])
    assert stats_rows(tmp_path / "run") == before  # no generation ran again
    best = json.loads((tmp_path / "run" / "best.json").read_text())
    record = best["validated"]
    n = record["candidates"]
    assert 2 <= n <= 3 and 0 <= record["rank"] < n
    assert len(record["means"]) == len(record["complexities"]) == n
    assert record["means"][record["rank"]] == record["return_mean"]
    assert record["episodes"] == n * 4 and record["frames"] > 0
    assert best["episodes"] == plain["episodes"]  # re-measured on fresh episodes as always
    if record["rank"] == 0:
        assert best["trees"] == plain["trees"]
    # the same validated run from scratch: the same best.json
    train(tmp_path / "fresh", [*run, *validation])
    fresh = json.loads((tmp_path / "fresh" / "best.json").read_text())
    record.pop("wall_s"), fresh["validated"].pop("wall_s")
    assert fresh == best


@pytest.mark.slow
def test_a_pick_without_candidates_beside_it_is_not_run(tmp_path):
    run = [*RUNS["lineargp"], "algo.final_pick_min_episodes=100000",
           "final_validation.candidates=5"]
    train(tmp_path / "run", run)
    record = json.loads((tmp_path / "run" / "best.json").read_text())["validated"]
    assert record["candidates"] == 1 and record["rank"] == 0 and record["return_mean"] is None
    assert record["episodes"] == 0 and record["frames"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("bad", ["final_validation.candidates=-1", "final_validation.episodes=0",
                                 "+final_validation.top=3", "final_validation.episodes=2.5"])
def test_bad_validation_settings_fail_fast(bad, tmp_path):
    done = train(tmp_path / "run", [*RUNS["gpdqn"], bad], ok=False, timeout=120)
    assert done.returncode != 0 and "final_validation" in done.stderr
    assert not (tmp_path / "run" / "stats.csv").exists()


@pytest.mark.slow
def test_the_tables_add_the_validation_and_the_pruning_to_the_runs_totals(tmp_path):
    import csv

    from gp_torchrl.run.reporting import Run

    after = {"validated": {"candidates": 5, "rank": 1, "return_mean": -108.0, "episodes": 500,
                           "frames": 60000, "wall_s": 15.0},
             "pruned": {"from_complexity": 20, "steps": 2, "episodes": 50, "frames": 6000,
                        "wall_s": 30.0}}
    best = {"env": "MountainCar-v0", "algo": "lineargp", "return_mean": -110.0,
            "complexity": 9, "episodes": 100, **after}
    stats = {"episodes": [100.0], "frames": [20000.0], "wall_s": [60.0]}
    run = Run(Path("r"), "MountainCar-v0", "mountaincar", "lineargp", 0, stats, best=best)
    assert run.totals == {"episodes": 650.0, "frames": 86000.0, "wall_s": 105.0}
    folder = tmp_path / "results" / "mountaincar_lineargp" / "seed0"
    folder.mkdir(parents=True)
    with (folder / "stats.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["generation", "episodes", "frames", "wall_s"])
        writer.writerow([0, 100, 20000, 60.0])
    (folder / "best.json").write_text(json.dumps(best))
    done = run_script(ROOT / "scripts" / "results_table.py", [tmp_path / "results"], timeout=60)
    assert done.returncode == 0, done.stderr
    row = next(line for line in done.stdout.splitlines() if "lineargp" in line)
    assert "| 650 |" in row and "| 86000 |" in row and "1.8 min" in row
