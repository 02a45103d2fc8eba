"""The end of a run: ``pareto.json`` and ``best.json``, and the final steps on best.json's pick.

After the last generation, :func:`final_outputs` writes the non-dominated set, then takes the
algorithm's recommended individual through the optional final steps, each with its settings
node here (off by default):

* ``final_search`` (:class:`FinalSearchConfig`: ``algo.constant_search``'s schema with other
  defaults): the constant search once more, on the final candidates only;
* ``final_validation`` (:class:`FinalValidationConfig`): the pick checked against the next
  fittest on paired fresh episodes;
* ``final_prune`` (:class:`FinalPruneConfig`): the pick made smaller;

and re-measures it on ``final_eval_episodes`` fresh episodes. The episodes, frames and time of
each step are in its own record of ``best.json`` (``searched``, ``validated``, ``pruned``), not in
``stats.csv``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
from deap import tools
from omegaconf import DictConfig

from gp_torchrl.algorithms.algorithm import DIVERGED_RETURN, Algorithm, RunContext
from gp_torchrl.algorithms.constant_search import ConstantSearchSettings
from gp_torchrl.rl.assessment import assess
from gp_torchrl.rl.envs import make_lanes, reseed
from gp_torchrl.run.config import Schema, from_node, key
from gp_torchrl.run.files import save_individuals

__all__ = ["FinalPruneConfig", "FinalSearchConfig", "FinalValidationConfig", "final_outputs"]


# --- settings -------------------------------------------------------------------------------------
@dataclass
class FinalPruneConfig(Schema):
    """``final_prune``: best.json's pick made smaller (off at episodes 0)."""

    section: ClassVar[str] = "final_prune"
    episodes: int = key(0, "paired episodes per pruning step (0: off)", "int", low=0)
    max_steps: int = key(20, "pruning steps at most", "int", low=1)


@dataclass
class FinalValidationConfig(Schema):
    """``final_validation``: best.json's pick checked against the next fittest."""

    section: ClassVar[str] = "final_validation"
    candidates: int = key(0, "the pick and the next fittest, this many in all (< 2: off)", "int",
                          low=0)
    episodes: int = key(100, "paired fresh episodes per candidate", "int", low=1)
    pool: str = key("fittest", "where the others come from: the fittest of the population, or "
                    "its first Pareto front (return and complexity), the fittest first", "str",
                    choices=("fittest", "front"))
    tolerance: float = key(0.0, "the pick: the least complex candidate whose mean is within this "
                           "of the highest mean (0: the highest mean)", "float", low=0)
    min_return: float | None = key(None, "or whose mean reaches this, if lower (e.g. the score "
                                   "that solves the task; null: off)", "float", null=True)


@dataclass
class FinalSearchConfig(ConstantSearchSettings):
    """``final_search``: the constant search once more, after evolution, on the final
    candidates only (off at ``top: 0``)."""

    section: ClassVar[str] = "final_search"
    top: int = key(0, "final candidates searched, the fittest first (0: off)", "int", low=0)
    steps: int = key(20, "paired steps for each of them", "int", low=1)


# --- the outputs ----------------------------------------------------------------------------------
class _Measured:
    """The episodes, frames and wall time a final step spends, from its start to :meth:`record`."""

    def __init__(self, ctx: RunContext):
        self.ctx, self.before, self.start = ctx, dict(ctx.totals), time.perf_counter()

    def record(self) -> dict:
        return {"episodes": self.ctx.totals["episodes"] - self.before["episodes"],
                "frames": self.ctx.totals["frames"] - self.before["frames"],
                "wall_s": round(time.perf_counter() - self.start, 3)}


def final_outputs(cfg: DictConfig, algorithm: Algorithm, population: list, out_dir: Path):
    """``pareto.json`` (the non-dominated set, each individual once) and ``best.json`` (the
    recommended individual, checked against the next fittest with ``final_validation`` if on,
    their constants searched first with ``final_search`` if on, pruned with ``final_prune`` if
    on, re-measured on ``final_eval_episodes`` fresh episodes; the episodes, frames and time of
    a search, a validation and a pruning are in their ``searched``, ``validated`` and ``pruned``
    records, not in ``stats.csv``)."""
    front = tools.sortNondominated(population, len(population), first_front_only=True)[0]
    front = sorted(front, key=lambda ind: (-ind.fitness.values[0], ind.fitness.values[1]))
    unique = {}
    for ind in front:  # copies of one individual (reproduction) are listed once
        if ind.fitness.values[0] > DIVERGED_RETURN:
            unique.setdefault(algorithm.key(ind), ind)
    save_individuals(out_dir / "pareto.json", [algorithm.entry(ind) for ind in unique.values()])
    best = algorithm.recommend(population)
    validated = searched = None
    validation = cfg.get("final_validation")
    validating = validation is not None and validation.candidates > 1
    candidates = [best]
    if validating:
        candidates = algorithm.final_candidates(population, best, validation.candidates,
                                                validation.pool)
    search = cfg.get("final_search")
    if search is not None and search.top > 0:
        measured = _Measured(algorithm.ctx)
        complexities = [int(algorithm.genome.complexity(ind)) for ind in candidates]
        candidates, changed = algorithm.search_final(
            candidates, from_node(FinalSearchConfig, search, "final_search"))
        best = candidates[0]
        searched = {
            "searched": min(search.top, len(candidates)), "changed": changed,
            "complexities_before": complexities,
            "complexities": [int(algorithm.genome.complexity(ind)) for ind in candidates],
            **measured.record(),
        }
    if validating:
        measured = _Measured(algorithm.ctx)
        rank, mean, means = 0, None, []  # a pick alone is not run
        if len(candidates) > 1:
            best, rank, mean, means = algorithm.validate(candidates, validation.episodes,
                                                         validation.tolerance,
                                                         validation.min_return)
        validated = {
            "candidates": len(candidates), "rank": rank, "return_mean": mean,
            "means": means, "complexities": [int(ind.fitness.values[1]) for ind in candidates],
            **measured.record(),
        }
    extra = {"fitness_return_mean": best.fitness.values[0]}
    if searched is not None:
        extra["searched"] = searched
    if validated is not None:
        extra["validated"] = validated
    prune = cfg.get("final_prune")
    if prune is not None and prune.episodes > 0:
        measured = _Measured(algorithm.ctx)
        complexity = best.complexity
        best, steps = algorithm.prune(best, prune.episodes, prune.max_steps)
        extra["pruned"] = {
            "from_complexity": int(complexity), "steps": steps, **measured.record(),
        }
    entry = algorithm.entry(best, **extra)
    if cfg.final_eval_episodes > 0:
        lanes = min(cfg.final_eval_episodes, 50)
        env = make_lanes(cfg.env.id, 1, lanes, seed=0, max_episode_steps=cfg.env.max_episode_steps)
        reseed(env, algorithm.ctx.final_seed())  # seeds disjoint from every training call
        recorder = algorithm.final_recorder()
        result = assess(env, algorithm.policy([best]), cfg.final_eval_episodes, observe=recorder)
        env.close()
        returns = result.returns[0].tolist()
        entry.update(return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
                     episodes=len(returns))
        entry.update(algorithm.final_report(best, recorder))
    else:
        entry.update(algorithm.final_report(best, None))
    save_individuals(out_dir / "best.json", entry)
    return entry
