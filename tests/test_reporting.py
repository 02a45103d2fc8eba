"""Reports: step-aligned aggregation of learning curves, formulas, and a real sweep reported."""

import csv
import importlib.util
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from conftest import run_script as run_any_script

from gp_torchrl.run.reporting import (
    Run,
    aggregate_curves,
    episode_grid,
    find_runs,
    formula_latex,
    load_run,
    step_values,
    varying_overrides,
    write_report,
)

NAN = math.nan


def same(actual, expected):
    np.testing.assert_allclose(
        np.asarray(actual, float), np.asarray(expected, float), equal_nan=True
    )


# --- step alignment ------------------------------------------------------------------------------
def test_step_values_last_value_at_or_before_and_nothing_outside():
    # logged at 10, 20, 30: before 10 nothing is known, after 30 nothing is extrapolated
    same(step_values([10, 20, 30], [1, 2, 3], [5, 10, 15, 20, 29.9, 30, 31]),
         [NAN, 1, 1, 2, 2, 3, NAN])


def test_step_values_repeated_x_takes_the_last_row():
    # a generation that ran no episode logs the same episode count twice
    same(step_values([10, 10, 20], [1, 5, 6], [10, 15, 20]), [5, 5, 6])


def test_step_values_refuses_decreasing_episodes():
    with pytest.raises(ValueError, match="non-decreasing"):
        step_values([10, 5], [1, 2], [7])


def test_episode_grid_is_the_union_of_the_seeds_points():
    same(episode_grid([([10, 20, 30], [0, 0, 0]), ([15, 20], [0, 0])]), [10, 15, 20, 30])
    assert episode_grid([]).size == 0


def test_aggregate_seeds_of_unequal_length():
    a = ([10, 20, 30], [1, 2, 3])  # 3 generations
    b = ([15, 25], [10, 20])  # other episode counts per generation, ends earlier
    curve = aggregate_curves([a, b], band="std")
    same(curve.grid, [10, 15, 20, 25, 30])
    same(curve.count, [1, 2, 2, 2, 1])
    # at 10 only a has started; at 30 b has ended: the mean is a's value alone, not b's last
    same(curve.mean, [1, 5.5, 6, 11, 3])
    s = np.std([1, 10], ddof=1), np.std([2, 10], ddof=1), np.std([2, 20], ddof=1)
    # the band exists only where >= 2 seeds have reached x
    same(curve.low, [NAN, 5.5 - s[0], 6 - s[1], 11 - s[2], NAN])
    same(curve.high, [NAN, 5.5 + s[0], 6 + s[1], 11 + s[2], NAN])


def test_aggregate_minmax_band():
    curve = aggregate_curves([([1, 2], [0, 4]), ([1, 2], [2, 6]), ([1], [9])], band="minmax")
    same(curve.mean, [11 / 3, 5])
    same(curve.low, [0, 4])
    same(curve.high, [9, 6])


def test_aggregate_has_no_data_past_the_last_seed():
    curve = aggregate_curves([([10, 20], [1, 2]), ([10, 40], [3, 4])], grid=[5, 20, 40, 50])
    same(curve.count, [0, 2, 1, 0])
    same(curve.mean, [NAN, 2.5, 4, NAN])
    assert np.isnan(curve.low[[0, 2, 3]]).all() and not np.isnan(curve.low[1])


def test_aggregate_one_seed_has_no_band_and_unknown_band_is_refused():
    for band in ("std", "minmax"):
        curve = aggregate_curves([([1, 2, 3], [1, 1, 2])], band=band)
        same(curve.mean, [1, 1, 2])
        assert np.isnan(curve.low).all() and np.isnan(curve.high).all(), band
    # minmax too: where one of two seeds has ended, no band
    curve = aggregate_curves([([1, 2], [1, 2]), ([1], [5])], band="minmax")
    same(curve.low, [1, NAN])
    same(curve.high, [5, NAN])
    with pytest.raises(ValueError, match="band"):
        aggregate_curves([([1], [1])], band="sem")


def test_varying_overrides_name_what_a_group_pools():
    def run(*overrides):
        return Run(Path("."), "CartPole-v1", "cartpole", "gpdqn", 0, {}, overrides=list(overrides))

    group = [run("env=cartpole", "seed=0", "buffer=none"), run("env=cartpole", "seed=1",
                                                               "buffer=shared")]
    assert varying_overrides(group) == {"buffer": {"none", "shared"}}
    assert varying_overrides(group[:1]) == {}


# --- formulas ------------------------------------------------------------------------------------
def test_formula_latex_rebuilds_from_parsed_trees():
    entry = {"algo": "gpdqn", "trees": ["add(mul(x2, 3.0125), x3)", "div(x0, x1)"]}
    assert formula_latex(entry, "CartPole-v1") == [r"3.013 x_{2} + x_{3}", r"\frac{x_{0}}{x_{1}}"]


def test_formula_latex_never_evaluates_text():
    entry = {"algo": "gpdqn", "trees": ["__import__('os').system('false')", "x0"]}
    with pytest.raises(ValueError, match="tree 0"):
        formula_latex(entry, "CartPole-v1")


def test_write_report_without_runs_is_a_value_error(tmp_path):
    with pytest.raises(ValueError, match="no run folders"):
        write_report(tmp_path)


# --- a real sweep, reported ----------------------------------------------------------------------
TINY = ["evolution.generations=1", "evolution.mu=4", "evolution.lambda_=4",
        "algo.train_episodes=1", "algo.eval_episodes=1", "final_eval_episodes=2", "progress=false"]


def report_main(argv):
    spec = importlib.util.spec_from_file_location("report_script", ROOT / "scripts" / "report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(argv)


def test_report_script_on_a_folder_without_runs(tmp_path, capsys):
    assert report_main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("error: no run folders")


def run_script(*args, timeout=120):
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    return run_any_script(args[0], args[1:], timeout=timeout, env=env)


@pytest.mark.slow
def test_slurm_launcher_composes():
    done = run_script("scripts/train.py", "hydra/launcher=slurm", "--cfg", "hydra")
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert "hydra_submitit_launcher.submitit_launcher.SlurmLauncher" in text
    for line in ("timeout_min: 120", "cpus_per_task: 2", "mem_gb: 8", "partition: null"):
        assert line in text


@pytest.mark.slow
def test_real_sweep_with_the_local_launcher_then_report(tmp_path):
    sweep = tmp_path / "sweep"
    done = run_script("scripts/train.py", "-m", "hydra/launcher=local", "env=cartpole",
                      "algo=gpdqn", "seed=0,1", *TINY, f"hydra.sweep.dir={sweep}")
    assert done.returncode == 0, done.stderr[-3000:]
    # the joblib launcher ran them, 2 at a time
    assert "Joblib.Parallel(n_jobs=2," in done.stdout
    assert "JoblibLauncher" in (sweep / "multirun.yaml").read_text()
    runs = find_runs(sweep)
    assert len(runs) == 2
    assert sorted(load_run(r).seed for r in runs) == [0, 1]

    out = tmp_path / "report"
    assert report_main([str(sweep), "--out", str(out)]) == 0  # scripts/report.py, in-process
    for name in ("cartpole_learning_curves.png", "cartpole_pareto.png", "report.md"):
        assert (out / name).stat().st_size > 0, name
    for name in ("cartpole_learning_curves.png", "cartpole_pareto.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (out / "report.md").read_text()
    assert "](cartpole_learning_curves.png)" in report and "](cartpole_pareto.png)" in report
    assert "| env | algo | seeds | return (best.json) |" in report
    row = next(line for line in report.splitlines() if line.startswith("| CartPole-v1 | gpdqn |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    best = [json.loads((r / "best.json").read_text()) for r in runs]
    returns = [b["return_mean"] for b in best]
    assert cells[2] == "2"
    assert cells[3] == f"{np.mean(returns):.1f} ± {np.std(returns, ddof=1):.1f}"
    last_episodes = []
    for r in runs:
        with (r / "stats.csv").open() as f:
            last_episodes.append(float(list(csv.DictReader(f))[-1]["episodes"]))
    assert cells[5] == f"{np.mean(last_episodes):.0f}"
    for b in best:  # every run's formula, plain and LaTeX
        for formula in b["formula"]:
            assert f"`{formula}`" in report
    assert report.count("$$y_{0} = ") == 2 and report.count("$$y_{1} = ") == 2


def test_totals_add_the_final_validation_pruning_and_a_teachers_time():
    """A run's totals (the report's episodes, frames and wall time) are stats.csv's last row plus
    what ran after it (validation, pruning) and, for distill, the teacher's time: its frames
    are counted in stats.csv already, its time is not."""
    stats = {"episodes": [10.0, 20.0], "frames": [100.0, 200.0], "wall_s": [1.0, 2.0]}
    best = {"validated": {"episodes": 5, "frames": 50, "wall_s": 0.5},
            "pruned": {"episodes": 3, "frames": 30, "wall_s": 0.25},
            "teacher": {"frames": 1000, "wall_s": 60.0}}
    run = Run(Path("."), "LunarLander-v3", "lunar", "distill", 0, stats, best=best)
    assert run.totals == {"episodes": 28.0, "frames": 280.0, "wall_s": 62.75}
    plain = Run(Path("."), "LunarLander-v3", "lunar", "gpdqn", 0, stats, best={})
    assert plain.totals == {"episodes": 20.0, "frames": 200.0, "wall_s": 2.0}
