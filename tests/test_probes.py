"""The probes' own logic that docs/distill.md's MountainCar bounds rest on (``scripts/probes/``)."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from conftest import ROOT


def _probe(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / "probes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_simulated_mountaincar_matches_gymnasium_and_a_formula_is_parsed_not_evaluated():
    bounds = _probe("mountaincar_bounds")
    formula = bounds.q_policy("x0; -3.186; 90.04*x1 - 0.4741")
    bounds.check_against_gymnasium(formula, episodes=5)  # raises on a length that differs
    push = lambda x, v: np.where(v >= 0, 2, 0)  # noqa: E731
    bounds.check_against_gymnasium(push, episodes=5)
    # a policy that never pushes never reaches the goal: the time limit
    assert (bounds.episode_lengths(lambda x, v: np.ones(len(x), int),
                                   np.linspace(-0.6, -0.4, 7)) == 200).all()
    with pytest.raises(SystemExit, match="unsupported"):
        bounds.q_policy("x0; __import__('os').system('true'); x1")
    with pytest.raises(SystemExit, match="3 Q-values"):
        bounds.q_policy("x0; x1")
