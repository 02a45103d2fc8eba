"""The final pruning of best.json's pick (``final_prune``): the one-edit-smaller variants of trees
and programs, the greedy step on paired returns, and a run that prunes."""

import csv
import json
from pathlib import Path

import pytest
from conftest import EVALUATE, ROOT, RUNS, compose_cfg, run_script, stats_rows, train

from gp_torchrl.algorithms.algorithm import RunContext
from gp_torchrl.linear import Instruction, Program
from gp_torchrl.trees.evolution import Individual
from gp_torchrl.trees.export import parse_tree, to_string


def algorithm_for(overrides, n_inputs, n_actions):
    from gp_torchrl.run.experiment import ALGORITHMS

    cfg = compose_cfg(overrides)
    return ALGORITHMS[cfg.algo.name](cfg, RunContext(cfg, n_inputs=n_inputs, n_actions=n_actions))


def individual(algorithm, texts):
    return Individual([parse_tree(text, algorithm.pset) for text in texts])


def strings(individuals):
    return sorted(tuple(to_string(ind)) for ind in individuals)


# --- the variants ---------------------------------------------------------------------------------
def test_tree_variants_replace_one_node_by_one_of_its_arguments_root_included():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    ind = individual(algorithm, ["x0", "add(mul(x0, x1), x1)", "sub(x1, x0)"])
    assert strings(algorithm.smaller_variants(ind)) == sorted([
        ("x0", "mul(x0, x1)", "sub(x1, x0)"), ("x0", "x1", "sub(x1, x0)"),
        ("x0", "add(x0, x1)", "sub(x1, x0)"), ("x0", "add(x1, x1)", "sub(x1, x0)"),
        ("x0", "add(mul(x0, x1), x1)", "x1"), ("x0", "add(mul(x0, x1), x1)", "x0"),
    ])
    # each distinct variant once, and never the individual itself
    twin = individual(algorithm, ["add(x0, x0)", "x1", "x1"])
    assert strings(algorithm.smaller_variants(twin)) == [("x0", "x1", "x1")]
    assert algorithm.smaller_variants(individual(algorithm, ["x0", "x1", "x0"])) == []
    assert to_string(ind) == ["x0", "add(mul(x0, x1), x1)", "sub(x1, x0)"]  # untouched


def test_typed_tree_variants_keep_the_node_type():
    """Tree GP's bool policy tree: a comparison (bool of floats) has no variant of its own type;
    and_ of two comparisons becomes either comparison."""
    algorithm = algorithm_for(["algo=treegp", "env=cartpole"], 4, 2)
    ind = individual(algorithm, ["and_(gt(x0, x1), gt(add(x2, x3), x1))"])
    assert strings(algorithm.smaller_variants(ind)) == sorted([
        ("gt(x0, x1)",), ("gt(add(x2, x3), x1)",),
        ("and_(gt(x0, x1), gt(x2, x1))",), ("and_(gt(x0, x1), gt(x3, x1))",),
    ])


def test_program_variants_drop_one_effective_instruction():
    algorithm = algorithm_for(["algo=lineargp", "env=mountaincar"], 2, 3)
    spec = algorithm.spec
    first, x0 = spec.constant_offset, spec.input_offset
    program = Program([
        Instruction("mul", 3, x0, first + 4),   # intron: never dropped (it is no edit)
        Instruction("sub", 2, x0 + 1, first),   # r2 = x1 - c0
        Instruction("add", 0, 2, first + 1),    # r0 = r2 + c1
    ], spec)
    variants = algorithm.smaller_variants(program)
    assert sorted(list(v) for v in variants) == sorted([
        [program[0], program[2]], [program[0], program[1]]])
    assert all(v.spec == spec for v in variants)
    assert spec.min_length == 1
    at_min = Program([program[2]], spec)
    assert algorithm.smaller_variants(at_min) == []


def test_program_variants_that_revive_an_overwritten_instruction_are_left_out():
    """Dropping ``r3 = x1 - c0`` makes the ``r3 = x0 / x1`` it overwrote effective again: that
    program is shorter but more complex (div counts 2), so it is no smaller variant."""
    algorithm = algorithm_for(["algo=lineargp", "env=mountaincar"], 2, 3)
    spec = algorithm.spec
    first, x0 = spec.constant_offset, spec.input_offset
    program = Program([
        Instruction("div", 3, x0, x0 + 1),      # r3 = x0 / x1, overwritten: an intron
        Instruction("sub", 3, x0 + 1, first),   # r3 = x1 - c0
        Instruction("add", 0, 3, first + 1),    # r0 = r3 + c1
    ], spec)
    revived = Program([program[0], program[2]], spec)
    assert algorithm.genome.complexity(revived) == 3 > algorithm.genome.complexity(program) == 2
    variants = algorithm.smaller_variants(program)
    assert [list(v) for v in variants] == [[program[0], program[1]]]  # r0 no longer written
    assert all(algorithm.genome.complexity(v) < 2 for v in variants)


# --- the greedy step ------------------------------------------------------------------------------
def scripted_returns(algorithm, score, log):
    """``_assess_paired`` on ``score(trees as strings)``: that return on every episode."""
    def assess(individuals, episodes):
        log.append((len(individuals), episodes))
        return [[score(to_string(ind))] * episodes for ind in individuals]

    algorithm._assess_paired = assess


def test_prune_removes_what_costs_no_return_and_stops_where_everything_would():
    """The return is -100 while tree 1 reads x0, else -120: each step takes the least complex
    variant that keeps -100, down to tree 1 = x0 and single terminals elsewhere."""
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    ind = individual(algorithm, ["x0", "add(mul(x0, x1), x1)", "sub(x1, x0)"])
    log = []
    scripted_returns(algorithm, lambda trees: -100.0 if "x0" in trees[1] else -120.0, log)
    pruned, steps = algorithm.prune(ind, episodes=3, max_steps=10)
    final = to_string(pruned)
    assert final[:2] == ["x0", "x0"] and final[2] in ("x0", "x1")
    assert pruned.complexity < ind.complexity and pruned.returns == [-100.0] * 3
    # each step removed something, until nothing was left to remove
    assert steps == len(log) == 3 and algorithm.smaller_variants(pruned) == []
    assert all(episodes == 3 for _, episodes in log)
    # every step: the current individual and all its variants in one batch
    assert log[0][0] == 1 + len(algorithm.smaller_variants(ind))
    assert to_string(ind) == ["x0", "add(mul(x0, x1), x1)", "sub(x1, x0)"]


def test_prune_keeps_the_individual_when_every_variant_loses_and_stops_at_max_steps():
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    ind = individual(algorithm, ["add(x0, x1)", "sub(x1, x0)", "x0"])
    original = to_string(ind)
    log = []
    scripted_returns(algorithm, lambda trees: 0.0 if trees == original else -1.0, log)
    pruned, steps = algorithm.prune(ind, episodes=2, max_steps=5)
    assert pruned is ind and steps == 0 and len(log) == 1
    scripted_returns(algorithm, lambda trees: 0.0, log)  # everything as good: one step only
    pruned, steps = algorithm.prune(ind, episodes=2, max_steps=1)
    assert steps == 1 and pruned.complexity < ind.complexity


def test_prune_takes_a_better_variant_even_if_it_is_not_the_simplest():
    """Only variants at least as good qualify; among them the least complex."""
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar"], 2, 3)
    ind = individual(algorithm, ["add(x0, x1)", "x1", "x0"])
    returns = {("x0", "x1", "x0"): -5.0, ("x1", "x1", "x0"): 3.0, ("add(x0, x1)", "x1", "x0"): 1.0}
    scripted_returns(algorithm, lambda trees: returns[tuple(trees)], [])
    pruned, steps = algorithm.prune(ind, episodes=1, max_steps=3)
    assert to_string(pruned) == ["x1", "x1", "x0"] and steps == 1


def test_prune_on_real_episodes_closes_each_steps_envs():
    """Each step's batch has its own shape ([1 + variants, episodes]): its env is not kept."""
    algorithm = algorithm_for(["algo=gpdqn", "env=mountaincar", "env.max_episode_steps=30"],
                              2, 3)
    ind = individual(algorithm, ["x0", "add(mul(x0, x1), x1)", "sub(x1, x0)"])
    pruned, steps = algorithm.prune(ind, episodes=2, max_steps=3)
    assert algorithm.ctx._lanes == {}
    assert algorithm.ctx.totals["episodes"] >= 2 * (1 + 6) and pruned.returns
    algorithm.ctx.close()


# --- runs and config ------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "lineargp"])
def test_a_finished_run_pruned_again_only_redoes_best_json_and_counts_the_pruning(algo,
                                                                                 tmp_path):
    run = list(RUNS[algo])
    train(tmp_path / "run", run)
    before = stats_rows(tmp_path / "run")
    plain = json.loads((tmp_path / "run" / "best.json").read_text())
    assert "pruned" not in plain
    prune = ["final_prune.episodes=4", "final_prune.max_steps=3"]
    train(tmp_path / "run", [*run, *prune])
    assert stats_rows(tmp_path / "run") == before  # no generation ran again
    best = json.loads((tmp_path / "run" / "best.json").read_text())
    record = best["pruned"]
    assert record["from_complexity"] == plain["complexity"] >= best["complexity"]
    assert 0 <= record["steps"] <= 3
    assert record["episodes"] > 0 and record["episodes"] % 4 == 0 and record["frames"] > 0
    assert best["episodes"] == plain["episodes"]  # re-measured on the same fresh episodes
    if record["steps"] == 0:
        assert best["complexity"] == plain["complexity"]
    # the same pruned run from scratch: the same best.json
    train(tmp_path / "fresh", [*run, *prune])
    fresh = json.loads((tmp_path / "fresh" / "best.json").read_text())
    record.pop("wall_s"), fresh["pruned"].pop("wall_s")
    assert fresh == best
    # best.json replays
    done = run_script(EVALUATE, [tmp_path / "run" / "best.json", "episodes=2"])
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.slow
def test_results_table_adds_the_pruning_to_the_runs_totals(tmp_path):
    folder = tmp_path / "results" / "mountaincar_gpdqn" / "seed0"
    folder.mkdir(parents=True)
    with (folder / "stats.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["generation", "episodes", "frames", "wall_s"])
        writer.writerow([0, 100, 20000, 60.0])
    best = {"env": "MountainCar-v0", "algo": "gpdqn", "return_mean": -110.0, "complexity": 9,
            "episodes": 100, "pruned": {"from_complexity": 20, "steps": 2, "episodes": 50,
                                        "frames": 6000, "wall_s": 30.0}}
    (folder / "best.json").write_text(json.dumps(best))
    done = run_script(ROOT / "scripts" / "results_table.py", [tmp_path / "results"], timeout=60)
    assert done.returncode == 0, done.stderr
    row = next(line for line in done.stdout.splitlines() if "gpdqn" in line)
    assert "| 150 |" in row and "| 26000 |" in row and "1.5 min" in row


@pytest.mark.slow
@pytest.mark.parametrize("bad", ["final_prune.episodes=-1", "final_prune.max_steps=0",
                                 "+final_prune.steps=3", "final_prune.episodes=2.5"])
def test_bad_prune_settings_fail_fast(bad, tmp_path):
    done = train(tmp_path / "run", [*RUNS["gpdqn"], bad], ok=False, timeout=120)
    assert done.returncode != 0 and "final_prune" in done.stderr
    assert not (tmp_path / "run" / "stats.csv").exists()


def test_the_report_table_adds_the_pruning_to_the_runs_totals():
    from gp_torchrl.run.reporting import Run, results_table

    stats = {"episodes": [50.0, 100.0], "frames": [9000.0, 20000.0], "wall_s": [30.0, 60.0]}
    best = {"return_mean": -110.0, "complexity": 9,
            "pruned": {"episodes": 50, "frames": 6000, "wall_s": 30.0}}
    run = Run(Path("r"), "MountainCar-v0", "mountaincar", "gpdqn", 0, stats, best=best)
    assert run.totals == {"episodes": 150.0, "frames": 26000.0, "wall_s": 90.0}
    assert run.last == {"episodes": 100.0, "frames": 20000.0, "wall_s": 60.0}
    row = results_table({("MountainCar-v0", "gpdqn"): [run]}).splitlines()[-1]
    assert "| 150 |" in row and "1.5 min" in row

