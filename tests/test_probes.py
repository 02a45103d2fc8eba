"""The probes' own logic that docs/distill.md's MountainCar bounds rest on (``scripts/probes/``)."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
from conftest import ROOT


def _probe(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / "probes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_simulated_mountaincar_matches_gymnasium_on_a_saved_pick(tmp_path):
    bounds = _probe("mountaincar_bounds")
    best = tmp_path / "best.json"  # seed 0's pick (docs/distill.md), as best.json holds it
    best.write_text(json.dumps({
        "algo": "distill", "primitives": ["add", "sub", "mul", "div", "sin", "dif"],
        "trees": ["x0", "-3.186", "add(mul(x1, 90.04), -0.4741)"]}))
    pick = bounds.entry_policy(str(best))
    x, v = np.array([-0.5, 0.2, 0.3], np.float32), np.array([0.001, -0.01, 0.0], np.float32)
    # Q = (x, -3.186, 90.04 v - 0.4741): right, left, left
    assert pick(x, v).tolist() == [2, 0, 0]
    bounds.check_against_gymnasium(pick, episodes=5)  # raises on a length that differs
    bounds.check_against_gymnasium(lambda x, v: np.where(v >= 0, 2, 0), episodes=5)
    # a policy that never pushes never reaches the goal: the time limit
    assert (bounds.episode_lengths(lambda x, v: np.ones(len(x), int),
                                   np.linspace(-0.6, -0.4, 7)) == 200).all()
    best.write_text(json.dumps({"algo": "distill", "primitives": "gpdqn",
                                "trees": ["x0", "__import__('os')", "x1"]}))
    with pytest.raises(ValueError):
        bounds.entry_policy(str(best))
