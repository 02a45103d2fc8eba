"""Issue 20: a sweep through a real job engine, submitit's local executor
(``hydra/launcher=submitit_local``: the code path of ``hydra/launcher=slurm``, with the jobs as
local processes instead of SLURM jobs)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY_TREEGP = [
    "algo=treegp", "evolution.mu=4", "evolution.lambda_=4", "evolution.generations=1",
    "algo.reevaluation.simulation_budget=2", "algo.reevaluation.budget_schedule=[[1,3]]",
    "env.max_episode_steps=30", "final_eval_episodes=2", "progress=false", "logger=''",
]


@pytest.mark.slow  # (an end-to-end subprocess run)
def test_a_two_job_sweep_on_submitit_local_writes_both_run_folders(tmp_path):
    sweep = tmp_path / "sweep"
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "train.py"), "-m",
         "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10",
         "hydra.launcher.cpus_per_task=1", "seed=0,1", *TINY_TREEGP, f"hydra.sweep.dir={sweep}"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    assert "Submitit 'local' sweep output dir" in done.stdout + done.stderr
    for seed in (0, 1):
        run_dir = sweep / f"{seed}_cartpole_treegp_seed{seed}"
        with (run_dir / "stats.csv").open(newline="") as f:
            assert [int(r["generation"]) for r in csv.DictReader(f)] == [0, 1]
        checkpoint = json.loads((run_dir / "checkpoint.json").read_text())
        assert checkpoint["config"]["seed"] == seed and checkpoint["generation"] == 1
        best = json.loads((run_dir / "best.json").read_text())
        assert best["episodes"] == 2
        assert (run_dir / "pareto.json").exists()
    # each job ran as its own submitit job (its own folder of logs under .submitit/)
    jobs = [p for p in (sweep / ".submitit").iterdir() if p.name.isdigit()]
    assert len(jobs) == 2
    for job in jobs:
        assert list(job.glob("*_log.out")) and list(job.glob("*_result.pkl"))


def test_results_script_refuses_to_reenter_a_finished_run_folder():
    """scripts/results.sh never reruns into a committed seed folder (it would rewrite its files):
    one error line naming the folder, before any work."""
    best = ROOT / "results" / "cartpole_treegp" / "seed0" / "best.json"
    before = best.read_bytes()
    done = subprocess.run(["bash", str(ROOT / "scripts" / "results.sh"), "cartpole", "treegp",
                           "7,0"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip() == ("error: results/cartpole_treegp/seed0 already holds a "
                                   "finished run (best.json); move it away first")
    assert not (ROOT / "results" / "cartpole_treegp" / "seed7").exists()
    assert best.read_bytes() == before
