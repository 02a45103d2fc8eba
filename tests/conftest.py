"""Shared test helpers: the repository paths, the tiny runs, and ``scripts/train.py`` as a
subprocess (what a user or a cluster job runs).

Test files import these by name (``from conftest import ROOT, train``): pytest puts ``tests/`` on
``sys.path`` because it has no ``__init__.py``.

Markers: ``slow`` is an end-to-end run (``scripts/train.py`` or another script as a subprocess,
or ``gp_torchrl.run.experiment.run`` in-process) or a sweep over hundreds of random trees or
programs (tens of CPU seconds each). ``pytest -m "not slow"`` is the development loop; the plain
``pytest -q`` (CI) runs everything.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "scripts" / "train.py"
EVALUATE = ROOT / "scripts" / "evaluate.py"

# tiny runs with enough generations (about 0.1 s each) that a poller can kill a run mid-way
GPDQN_RUN = [
    "evolution.mu=4", "evolution.lambda_=4", "evolution.generations=12",
    "algo.train_episodes=1", "algo.eval_episodes=1", "algo.lanes_per_individual=2",
    "env.max_episode_steps=40", "final_eval_episodes=3", "progress=false",
]
TREEGP_RUN = [
    "algo=treegp", "evolution.mu=6", "evolution.lambda_=6", "evolution.generations=12",
    "algo.reevaluation.simulation_budget=2", "algo.reevaluation.parallel_update=4",
    "algo.reevaluation.budget_schedule=[[1,3]]", "final_eval_episodes=3", "progress=false",
    "env.max_episode_steps=60",
]
LINEARGP_RUN = ["algo=lineargp", *TREEGP_RUN[1:]]
RUNS = {"gpdqn": GPDQN_RUN, "treegp": TREEGP_RUN, "lineargp": LINEARGP_RUN}
GENERATIONS = 12


def train_cmd(run_dir: Path, overrides) -> list[str]:
    return [sys.executable, str(TRAIN), *overrides, f"hydra.run.dir={run_dir}"]


def train(run_dir: Path, overrides, *, ok: bool = True, timeout: float = 300):
    """``scripts/train.py overrides`` into ``run_dir``, run from its parent folder; with ``ok``
    the run must succeed. Returns the completed process."""
    done = subprocess.run(train_cmd(run_dir, overrides), capture_output=True, text=True,
                          timeout=timeout, cwd=run_dir.parent)
    if ok:
        assert done.returncode == 0, done.stderr[-3000:]
    return done


def stats_rows(run_dir: Path) -> list[dict]:
    with (run_dir / "stats.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def assert_one_line_error(done, *needles: str) -> str:
    """Exit status 2, exactly one ``error:`` line on stderr naming ``needles``, no traceback."""
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    assert done.returncode == 2, (done.returncode, done.stderr[-3000:])
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, done.stderr[-3000:]
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]


def compose_cfg(overrides):
    """The Hydra config of ``conf/`` under ``overrides``, composed in-process."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))
