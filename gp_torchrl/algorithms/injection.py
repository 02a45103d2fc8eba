"""Actor injection (ERL, Khadka & Tumer 2018) with a differentiable tree as the learner.

One learner, a Q-individual of its own (a Forest of one individual), is trained by DQN (TorchRL's
``DQNLoss``, its own Adam and target updater) on a shared replay of every counted training
transition of the whole population. Every ``algo.injection.every`` generations a copy of it, its
trained constants in its trees, is assessed greedily as any new individual and takes the place of
the population's worst (lowest mean return, then the most complex, then the first); the learner
then takes the structure and constants of the population's fittest (highest mean return, then
the least complex, then the first: the injected copy itself when it is the fittest) and trains
on, on the same replay (a fresh Adam and target: the constants are new ones).

The learner's state (its trees, loss with target, Adam, target counter, updates and the replay)
is one file of the run folder that the checkpoint names and hashes, so a killed run resumes to
the uninterrupted run's outputs. ``every=0`` (the default) builds nothing: runs are unchanged.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch

from gp_torchrl.algorithms.dqn_training import (
    DQNLearner,
    DQNSettings,
    Replay,
    ReplaySettings,
    TargetSettings,
)
from gp_torchrl.rl.teacher_train import buffer_state
from gp_torchrl.run.config import ConfigError, Schema, from_node, key
from gp_torchrl.run.files import atomic_write_bytes, folder_file
from gp_torchrl.trees.evolution import Individual
from gp_torchrl.trees.export import parse_tree, to_string

__all__ = ["InjectionLoop", "InjectionSettings", "Injector", "fittest", "worst"]


@dataclass
class InjectionSettings(Schema):
    """``algo.injection``: ERL's actor injection, a gradient-trained tree learner."""

    section: ClassVar[str] = "algo.injection"
    every: int = key(0, "generations between injections of the learner (0: off)", "int", low=0)
    updates: int = key(200, "the learner's DQN updates per generation on the shared replay",
                       "int", low=1)
    capacity: int = key(50000, "transitions of the shared replay (all individuals')", "int",
                        low=1)
    warmup: int = key(256, "transitions stored before the learner's first update", "int", low=1)
    batch_size: int = key(64, "transitions per learner update", "int", low=1)
    lr: float = key(0.01, "the learner's Adam learning rate", "float", low=0, low_open=True)

    def check(self) -> None:
        if self.warmup > self.capacity:
            raise ConfigError(f"algo.injection.warmup ({self.warmup}) must be at most "
                              f"algo.injection.capacity ({self.capacity})")


def fittest(population: list):
    """The highest mean return, then the least complex, then the first."""
    return max(population, key=lambda ind: (ind.fitness.values[0], -ind.fitness.values[1]))


def worst(population: list) -> int:
    """The index of the lowest mean return, then the most complex, then the first."""
    return min(range(len(population)), key=lambda i: (population[i].fitness.values[0],
                                                      -population[i].fitness.values[1]))


class Injector:
    """The learner, its shared replay and the injections (:class:`InjectionSettings`)."""

    FILE = "learner-{}.pt"

    def __init__(self, settings: InjectionSettings, pset, dqn: DQNSettings,
                 target: TargetSettings, device: str):
        self.settings, self.pset, self.device = settings, pset, device
        self.dqn = dataclasses.replace(dqn, lr=settings.lr, batch_size=settings.batch_size)
        self.target = target
        self.replay = Replay(ReplaySettings(mode="shared", capacity=settings.capacity,
                                             warmup=settings.warmup), 1, 1, settings.batch_size)
        self.learner: DQNLearner | None = None
        self.individual = None
        self.updates = 0

    def due(self, generation: int) -> bool:
        return self.settings.every > 0 and generation > 0 and generation % self.settings.every == 0

    # --- training ---
    def record(self, data, counted: torch.Tensor) -> None:
        """A batch of the population's training (``[K, N, T]`` or ``[K, N]``): its counted
        transitions into the shared replay."""
        self.replay.add(data, counted)

    def reset_to(self, ind) -> None:
        """The learner becomes a copy of ``ind``'s assessed trees (fresh Adam and target)."""
        trees = list(ind.phenotype) if getattr(ind, "phenotype", None) is not None else list(ind)
        self.individual = Individual(copy.deepcopy(tree) for tree in trees)
        self.learner = DQNLearner([self.individual], self.pset, 1, 1, dqn=self.dqn,
                                  replay=ReplaySettings(), target=self.target, device=self.device)
        self.learner.buffer = self.replay

    def train(self) -> None:
        """``updates`` DQN updates of the learner on the shared replay (once it is warm)."""
        if self.learner is None or not self.replay.ready():
            return
        learning = torch.ones(1, dtype=torch.bool, device=self.device)
        for _ in range(self.settings.updates):
            self.learner.update(learning)
        self.updates += self.settings.updates

    def injected(self):
        """A new individual: the learner's trees with its trained constants (not assessed),
        and whether the learner diverged."""
        learner = self.learner
        with torch.no_grad():
            learner.diverged.logical_or_(~torch.isfinite(learner.forest.constants).all(dim=1))
        learner.forest.write_back()
        return (Individual(copy.deepcopy(tree) for tree in self.individual),
                bool(learner.diverged[0]))

    # --- checkpoint ---
    def state(self, out_dir: Path, generation: int) -> dict | None:
        """The learner's state in a file of ``out_dir`` (named and hashed), or None before
        it exists."""
        if self.learner is None:
            return None
        learner = self.learner
        data = io.BytesIO()
        torch.save({
            "trees": to_string(self.individual), "loss": learner.loss.state_dict(),
            "optimizer": learner.optimizer.state_dict(),
            "counter": int(getattr(learner.updater, "counter", 0)),
            "diverged": learner.diverged.clone(), "updates": self.updates,
            "learner_updates": learner.updates,
            "replay": buffer_state(self.replay.buffer, self.settings.capacity),
        }, data)
        content = data.getvalue()
        name = self.FILE.format(generation)
        atomic_write_bytes(out_dir / name, content)
        for old in out_dir.glob(self.FILE.format("*")):  # the previous checkpoint's stays
            if old.name not in (name, self.FILE.format(generation - 1)):
                old.unlink()
        return {"learner": name, "sha256": hashlib.sha256(content).hexdigest()}

    def restore(self, state: dict, out_dir: Path) -> None:
        """Take back what :meth:`state` wrote (ValueError: it does not fit)."""
        path = folder_file(out_dir, state["learner"])
        content = path.read_bytes()
        if hashlib.sha256(content).hexdigest() != state["sha256"]:
            raise ValueError(f"{path.name} does not match the checkpoint (sha256 differs)")
        saved = torch.load(io.BytesIO(content), weights_only=True)
        self.reset_to(Individual(parse_tree(text, self.pset) for text in saved["trees"]))
        learner = self.learner
        learner.loss.load_state_dict(saved["loss"])
        learner.optimizer.load_state_dict(saved["optimizer"])
        if hasattr(learner.updater, "counter"):
            learner.updater.counter = saved["counter"]
        learner.diverged.copy_(saved["diverged"])
        learner.updates, self.updates = saved["learner_updates"], saved["updates"]
        self.replay.buffer.load_state_dict(saved["replay"])


class InjectionLoop:
    """The injection steps of a :class:`~gp_torchrl.algorithms.algorithm.TreeLoop` (GP-DQN,
    pg), mixed in before it: :meth:`setup_injection` in ``__init__``, :attr:`observe` handed
    to the population's training and :meth:`train_learner` after it."""

    injector: Injector | None = None

    def setup_injection(self, cfg, dqn: DQNSettings, target: TargetSettings) -> None:
        """The injector of ``algo.injection`` (None when ``every`` is 0)."""
        settings = from_node(InjectionSettings, cfg.algo.get("injection") or {})
        self.injector = Injector(settings, self.pset, dqn, target, self.ctx.device) \
            if settings.every else None

    @property
    def observe(self):
        """What sees every batch of the population's training: the shared replay, or None."""
        return None if self.injector is None else self.injector.record

    def train_learner(self) -> None:
        """The learner's updates on all of the population's experience (after its training)."""
        if self.injector is not None:
            self.injector.train()

    def initial_population(self) -> list:
        population = super().initial_population()
        if self.injector is not None:  # the learner starts from the fittest
            self.injector.reset_to(fittest(population))
        return population

    def next_generation(self, population: list, generation: int) -> list:
        survivors = super().next_generation(population, generation)
        if self.injector is not None and self.injector.due(generation):
            self.inject(survivors)
        return survivors

    def inject(self, population: list) -> None:
        """A copy of the learner, assessed greedily as any new individual, in place of the
        worst of ``population`` (in place); the learner then restarts from the fittest."""
        new, diverged = self.injector.injected()
        self.assess_trained([new], [new], [diverged])
        population[worst(population)] = new
        self.injector.reset_to(fittest(population))

    def final_report(self, best, recorder) -> dict:
        """best.json's ``injection`` record when it is on (its rows are tabled apart:
        :func:`~gp_torchrl.run.reporting.algo_label`)."""
        report = super().final_report(best, recorder)
        if self.injector is not None:
            report["injection"] = {"every": self.injector.settings.every,
                                   "learner_updates": self.injector.updates}
        return report

    def checkpoint_state(self, out_dir, generation: int) -> dict | None:
        return None if self.injector is None else self.injector.state(out_dir, generation)

    def restore_state(self, state: dict, out_dir) -> None:
        if self.injector is None:
            raise ValueError("a learner's state, but algo.injection.every is 0")
        self.injector.restore(state, out_dir)
