"""Issue 20: the GPU path (``device=cuda``), skipped on a machine without a CUDA GPU.

The Forest on CUDA against the CPU Forest (outputs and gradients, float64 and float32), and a
short GP-DQN run end to end with ``device=cuda`` (the Forest, the DQN updates on the GPU; the
env lanes on CPU, in-process and in 2 worker processes). Without a GPU, ``device=cuda`` is
refused before any work (tests/test_workers.py checks that)."""

from __future__ import annotations

import csv
import json
import random
from pathlib import Path

import pytest
import torch

from gp_torchrl.trees.evolution import init_population
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.primitives import make_pset

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")

ROOT = Path(__file__).resolve().parents[1]


def population(pset, k: int, n_out: int, seed: int):
    random.seed(seed)
    return init_population(pset, k, n_out, min_depth=1, max_depth=5)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("per_individual", [False, True])
def test_forest_on_cuda_matches_the_cpu_forest(dtype, per_individual):
    pset = make_pset(4, "gpdqn")
    k, n_out, batch = 24, 3, 33
    individuals = population(pset, k, n_out, seed=1)
    gen = torch.Generator().manual_seed(0)
    shape = (k, batch, 4) if per_individual else (batch, 4)
    x = (torch.rand(shape, generator=gen, dtype=dtype) * 4 - 2)
    weights = torch.randn((k, batch, n_out), generator=gen, dtype=dtype)
    results = []
    for device in ("cpu", "cuda"):
        forest = Forest(individuals, pset, dtype=dtype, device=device)
        xd = x.to(device).requires_grad_(True)
        out = forest(xd)
        assert out.device.type == device and out.dtype == dtype
        grads = torch.autograd.grad((out * weights.to(device)).sum(), [forest.constants, xd])
        results.append([out.detach().cpu(), *(g.cpu() for g in grads)])
    tolerance = {"rtol": 1e-10, "atol": 1e-10} if dtype == torch.float64 else {
        "rtol": 1e-4, "atol": 1e-4}
    for cpu, cuda in zip(*results, strict=True):
        torch.testing.assert_close(cuda, cpu, **tolerance)
    assert (results[0][1] != 0).any()  # the gradient comparison is not vacuous


@pytest.mark.parametrize("workers", [1, 2])
def test_a_short_gpdqn_run_on_cuda_end_to_end(workers, tmp_path):
    from hydra import compose, initialize_config_dir

    from gp_torchrl.run.experiment import run

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[
            "device=cuda", f"env.workers={workers}", "evolution.mu=4", "evolution.lambda_=4",
            "evolution.generations=2", "algo.train_episodes=1", "algo.eval_episodes=2",
            "algo.lanes_per_individual=2", "env.max_episode_steps=40", "final_eval_episodes=3",
            "progress=false", "logger=''"])
    run(cfg, tmp_path)
    with (tmp_path / "stats.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["generation"]) for r in rows] == [0, 1, 2]
    assert all(int(r["frames"]) > 0 for r in rows)
    best = json.loads((tmp_path / "best.json").read_text())
    assert best["episodes"] == 3
