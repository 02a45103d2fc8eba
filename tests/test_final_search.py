"""The final search (``final_search``): the constant search once more, after evolution, on the
final candidates only; the candidates it hands to the validation, and runs that search."""

import json
import random
import re
from pathlib import Path

import pytest
from conftest import RUNS, stats_rows, train
from test_final_validation import with_fitness
from test_prune import algorithm_for, individual, scripted_returns

from gp_torchrl.run.final import FinalSearchConfig
from gp_torchrl.trees.export import to_string


def constant_of(trees) -> float:
    """The one constant of ``add(x0, c)`` in tree 2."""
    return float(re.fullmatch(r"add\(x0, (.+)\)", trees[2]).group(1))


def test_the_fittest_candidates_climb_and_the_rest_and_the_originals_stay_untouched():
    """The return is -|c - 2| for tree 2 = add(x0, c): the two fittest of three candidates climb
    towards c = 2 in `steps` paired steps, each step one batch of both parents and their
    mutants; the third is the very candidate it was; the candidates themselves keep their trees,
    returns and fitness (the population is not changed)."""
    random.seed(0)
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    texts = [["x0", "x1", "add(x0, 0.5)"], ["x1", "x1", "add(x0, 0.25)"],
             ["x1", "x0", "add(x0, 0.125)"]]
    candidates = [with_fitness(individual(algorithm, t), ret, 5) for t, ret in
                  zip(texts, (-101.0, -102.0, -103.0), strict=True)]
    log = []
    scripted_returns(algorithm, lambda trees: -abs(constant_of(trees) - 2.0), log)
    settings = FinalSearchConfig(top=2, steps=25, mutants=3, episodes=4)
    searched, changed = algorithm.search_final(candidates, settings)
    assert len(searched) == 3 and changed == 2
    assert searched[2] is candidates[2]
    for before, after in zip(candidates[:2], searched[:2], strict=True):
        assert after is not before
        assert abs(constant_of(to_string(after)) - 2.0) < abs(
            constant_of(to_string(before)) - 2.0) / 4
        assert to_string(after)[:2] == to_string(before)[:2]  # only the constant changed
        # its returns: those of the steps since it was kept
        score = -abs(constant_of(to_string(after)) - 2.0)
        assert after.returns == [score] * len(after.returns) and len(after.returns) % 4 == 0
    assert [to_string(ind) for ind in candidates] == texts
    assert [ind.returns for ind in candidates] == [[-101.0] * 10, [-102.0] * 10, [-103.0] * 10]
    assert [ind.fitness.values for ind in candidates] == [(-101.0, 5), (-102.0, 5), (-103.0, 5)]
    assert log == [(2 + 2 * 3, 4)] * 25


def test_a_search_that_finds_nothing_better_hands_back_the_candidates_themselves():
    random.seed(1)
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    candidates = [with_fitness(individual(algorithm, ["x0", "x1", "add(x0, 2.0)"]), -100.0, 5),
                  with_fitness(individual(algorithm, ["x1", "x1", "x0"]), -101.0, 3)]
    scripted_returns(algorithm, lambda trees: (-abs(constant_of(trees) - 2.0)
                                               if trees[2] != "x0" else -50.0), [])
    searched, changed = algorithm.search_final(candidates, FinalSearchConfig(top=2, steps=5))
    # c = 2 is the peak: every mutant loses; x0 has no constant to search
    assert changed == 0 and all(a is b for a, b in zip(searched, candidates, strict=True))


def test_the_search_on_real_episodes_counts_them():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar", "env.max_episode_steps=30"],
                              2, 3)
    candidates = [with_fitness(individual(algorithm, t), -30.0, 5) for t in
                  (["x0", "x1", "add(x0, 0.5)"], ["x1", "x0", "add(x1, 0.5)"])]
    algorithm.search_final(candidates, FinalSearchConfig(top=1, steps=3, mutants=2, episodes=4))
    assert algorithm.ctx.totals["episodes"] == 3 * (1 + 2) * 4
    assert algorithm.ctx.totals["frames"] == 3 * (1 + 2) * 4 * 30  # none reaches the goal


# --- runs and config ------------------------------------------------------------------------------
SEARCH = ["final_search.top=2", "final_search.steps=3", "final_search.mutants=2",
          "final_search.episodes=4"]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "lineargp"])
def test_a_finished_run_searched_again_only_redoes_best_json_and_counts_it(algo, tmp_path):
    run = [*RUNS[algo], "final_validation.candidates=3", "final_validation.episodes=4"]
    if algo == "lineargp":  # (its tiny run has few individuals with 10 episodes)
        run.append("algo.final_pick_min_episodes=1")
    train(tmp_path / "run", run)
    before = stats_rows(tmp_path / "run")
    pareto = (tmp_path / "run" / "pareto.json").read_text()
    plain = json.loads((tmp_path / "run" / "best.json").read_text())
    assert "searched" not in plain
    train(tmp_path / "run", [*run, *SEARCH])
    assert stats_rows(tmp_path / "run") == before  # no generation ran again
    assert (tmp_path / "run" / "pareto.json").read_text() == pareto  # the population's front
    best = json.loads((tmp_path / "run" / "best.json").read_text())
    record = best["searched"]
    n = best["validated"]["candidates"]
    assert record["searched"] == min(2, n) and 0 <= record["changed"] <= record["searched"]
    assert record["complexities"] == best["validated"]["complexities"]
    assert len(record["complexities_before"]) == n
    # each of the searched places: 3 steps of its parent and 2 mutants on 4 episodes
    assert record["episodes"] <= record["searched"] * 3 * (1 + 2) * 4 and record["frames"] > 0
    assert best["episodes"] == plain["episodes"]  # re-measured on fresh episodes as always
    # the same searched run from scratch: the same best.json
    train(tmp_path / "fresh", [*run, *SEARCH])
    fresh = json.loads((tmp_path / "fresh" / "best.json").read_text())
    for entry in (best, fresh):
        entry["searched"].pop("wall_s"), entry["validated"].pop("wall_s")
    assert fresh == best


@pytest.mark.slow
def test_a_search_without_validation_searches_the_pick_alone(tmp_path):
    train(tmp_path / "run", [*RUNS["gpdqn"], *SEARCH])
    best = json.loads((tmp_path / "run" / "best.json").read_text())
    assert "validated" not in best
    assert best["searched"]["searched"] == 1
    assert best["searched"]["complexities"] == [best["complexity"]]


@pytest.mark.slow
@pytest.mark.parametrize("bad", ["final_search.top=-1", "final_search.steps=0",
                                 "+final_search.generations=3", "final_search.rate=1.5",
                                 "final_search.insert_grid=1"])
def test_bad_search_settings_fail_fast(bad, tmp_path):
    done = train(tmp_path / "run", [*RUNS["gpdqn"], bad], ok=False, timeout=120)
    assert done.returncode != 0 and "final_search" in done.stderr
    assert not (tmp_path / "run" / "stats.csv").exists()


def test_the_tables_add_the_search_to_the_runs_totals():
    from gp_torchrl.run.reporting import Run

    best = {"env": "MountainCar-v0", "algo": "distill", "return_mean": -104.0, "complexity": 9,
            "episodes": 100,
            "searched": {"searched": 5, "changed": 3, "episodes": 1000, "frames": 110000,
                         "wall_s": 40.0},
            "validated": {"candidates": 5, "rank": 1, "return_mean": -108.0, "episodes": 500,
                          "frames": 60000, "wall_s": 15.0}}
    stats = {"episodes": [100.0], "frames": [20000.0], "wall_s": [60.0]}
    run = Run(Path("r"), "MountainCar-v0", "mountaincar", "distill", 0, stats, best=best)
    assert run.totals == {"episodes": 1600.0, "frames": 190000.0, "wall_s": 115.0}
