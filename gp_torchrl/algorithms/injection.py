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
from torchrl.data import Bounded
from torchrl.modules import ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss

from gp_torchrl.algorithms.dqn_training import (
    TRANSITION_KEYS,
    DQNLearner,
    DQNSettings,
    Replay,
    ReplaySettings,
    TargetSettings,
)
from gp_torchrl.rl.actors import ClipAction, make_deterministic_actor
from gp_torchrl.rl.teacher import make_mlp
from gp_torchrl.rl.teacher_train import buffer_state
from gp_torchrl.run.config import ConfigError, Schema, from_node, key
from gp_torchrl.run.files import atomic_write_bytes, folder_file
from gp_torchrl.trees.evolution import Individual
from gp_torchrl.trees.export import parse_tree, to_string
from gp_torchrl.trees.forest import Forest

__all__ = ["BoxInjector", "InjectionLoop", "InjectionSettings", "Injector", "fittest", "worst"]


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
    # Box actions only (a TD3 learner: a tree actor and twin MLP critics)
    critic_hidden: int = key(256, "Box: units of each of the critics' two hidden layers", "int",
                             low=1)
    critic_lr: float = key(3e-4, "Box: the critics' Adam learning rate", "float", low=0,
                           low_open=True)
    tau: float = key(0.005, "Box: the targets' soft update, target = tau * online + ...",
                     "float", low=0, low_open=True, high=1)
    policy_delay: int = key(2, "Box: critic updates per actor update", "int", low=1)
    policy_noise: float = key(0.2, "Box: TD3's target policy smoothing noise (action units)",
                              "float", low=0)
    noise_clip: float = key(0.5, "Box: the smoothing noise's clip", "float", low=0)
    grad_clip: float = key(10.0, "Box: gradient norm clip of the actor and of the critics",
                           "float", low=0, low_open=True)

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


def shared_replay(settings: InjectionSettings) -> Replay:
    """The learner's replay of every individual's counted transitions."""
    return Replay(ReplaySettings(mode="shared", capacity=settings.capacity,
                                 warmup=settings.warmup), 1, 1, settings.batch_size)


class Injector:
    """The learner, its shared replay and the injections (:class:`InjectionSettings`)."""

    FILE = "learner-{}.pt"

    def __init__(self, settings: InjectionSettings, pset, dqn: DQNSettings,
                 target: TargetSettings, device: str):
        self.settings, self.pset, self.device = settings, pset, device
        self.dqn = dataclasses.replace(dqn, lr=settings.lr, batch_size=settings.batch_size)
        self.target = target
        self.replay = shared_replay(settings)
        self.learner: DQNLearner | None = None
        self.individual = self.forest = None  # (forest: the learner's)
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
        self.forest = self.learner.forest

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
    def payload(self) -> dict:
        """What the learner's file holds (loaded back by :meth:`load_payload`)."""
        learner = self.learner
        return {
            "trees": to_string(self.individual), "loss": learner.loss.state_dict(),
            "optimizer": learner.optimizer.state_dict(),
            "counter": int(getattr(learner.updater, "counter", 0)),
            "diverged": learner.diverged.clone(), "updates": self.updates,
            "learner_updates": learner.updates,
            "replay": buffer_state(self.replay.buffer, self.settings.capacity),
        }

    def load_payload(self, saved: dict) -> None:
        self.reset_to(Individual(parse_tree(text, self.pset) for text in saved["trees"]))
        learner = self.learner
        learner.loss.load_state_dict(saved["loss"])
        learner.optimizer.load_state_dict(saved["optimizer"])
        if hasattr(learner.updater, "counter"):
            learner.updater.counter = saved["counter"]
        learner.diverged.copy_(saved["diverged"])
        learner.updates, self.updates = saved["learner_updates"], saved["updates"]
        self.replay.buffer.load_state_dict(saved["replay"])

    def state(self, out_dir: Path, generation: int) -> dict | None:
        """The learner's state in a file of ``out_dir`` (named and hashed), or None before
        it exists."""
        if self.learner is None:
            return None
        data = io.BytesIO()
        torch.save(self.payload(), data)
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
        self.load_payload(torch.load(io.BytesIO(content), weights_only=True))


class BoxInjector(Injector):
    """The learner for Box actions: a deterministic tree actor (its A trees clipped to the
    bounds, :func:`~gp_torchrl.rl.actors.make_deterministic_actor`) trained by TD3 (TorchRL's
    ``TD3Loss``: twin MLP critics of ``critic_hidden`` units, target policy smoothing, the actor
    updated every ``policy_delay`` critic updates, ``SoftUpdate`` at ``tau``) on the shared
    replay of the population's transitions, their actions as the env took them (clipped).
    The critics and their Adam carry over from one injection to the next; the actor (its
    structure, constants, target and Adam) restarts from the fittest."""

    def __init__(self, settings: InjectionSettings, pset, gamma: float, bounds,
                 n_inputs: int, device: str):
        self.settings, self.pset, self.device, self.gamma = settings, pset, device, gamma
        low, high = bounds
        self.spec = Bounded(torch.tensor(low), torch.tensor(high), shape=(len(low),))
        self.clip = ClipAction(low, high)
        self.replay = shared_replay(settings)
        with torch.random.fork_rng():  # (the run's random state is not drawn from)
            torch.manual_seed(0)
            self.qvalue = ValueOperator(
                make_mlp(n_inputs + len(low), 1, [settings.critic_hidden] * 2, "relu"),
                in_keys=["observation", "action"]).to(device)
        self.learner = self.loss = self.individual = self.forest = None
        self.updates = self.learner_updates = 0

    def record(self, data, counted: torch.Tensor) -> None:
        """The population's batch with its actions clipped to the bounds (the Gaussian
        samples as the env took them) into the shared replay; ``data`` is not changed."""
        data = data.select(*TRANSITION_KEYS)
        data.set("action", self.clip(data["action"]).to(torch.float32))
        self.replay.add(data, counted)

    def reset_to(self, ind) -> None:
        """The actor becomes a copy of ``ind``'s assessed trees (fresh target and Adam); the
        critics, their targets and Adam stay."""
        trees = list(ind.phenotype) if getattr(ind, "phenotype", None) is not None else list(ind)
        self.individual = Individual(copy.deepcopy(tree) for tree in trees)
        self.forest = Forest([self.individual], self.pset, device=self.device)
        critics = None if self.loss is None else (
            {k: v for k, v in self.loss.state_dict().items() if "qvalue" in k},
            self.critic_optimizer.state_dict())
        settings = self.settings
        with torch.random.fork_rng():
            loss = TD3Loss(make_deterministic_actor(self.forest, spec=self.spec), self.qvalue,
                           action_spec=self.spec, num_qvalue_nets=2,
                           policy_noise=settings.policy_noise, noise_clip=settings.noise_clip,
                           loss_function="l2", delay_actor=True, delay_qvalue=True)
        loss.make_value_estimator(gamma=self.gamma)
        self.loss, self.learner = loss, loss
        self.target = SoftUpdate(loss, tau=settings.tau)
        self.actor_optimizer = torch.optim.Adam([self.forest.constants], lr=settings.lr)
        self.critic_params = list(loss.qvalue_network_params.values(True, True))
        self.critic_optimizer = torch.optim.Adam(self.critic_params, lr=settings.critic_lr)
        self.diverged = False
        if critics is not None:
            loss.load_state_dict(critics[0], strict=False)
            self.critic_optimizer.load_state_dict(critics[1])

    def train(self) -> None:
        """``updates`` TD3 updates on the shared replay (once it is warm): the critics every
        update, the actor every ``policy_delay``-th, the targets every update."""
        if self.loss is None or not self.replay.ready() or self.diverged:
            return
        settings, constants = self.settings, self.forest.constants
        for _ in range(settings.updates):
            batch = self.replay.sample()
            value_loss, _ = self.loss.value_loss(batch)
            self.critic_optimizer.zero_grad()
            value_loss.backward()
            torch.nn.utils.clip_grad_norm_(self.critic_params, settings.grad_clip)
            self.critic_optimizer.step()
            self.learner_updates += 1
            if self.learner_updates % settings.policy_delay == 0:
                actor_loss, _ = self.loss.actor_loss(batch)
                self.actor_optimizer.zero_grad()
                actor_loss.backward()
                constants.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
                torch.nn.utils.clip_grad_norm_([constants], settings.grad_clip)
                self.actor_optimizer.step()
            self.target.step()
        self.diverged = not bool(torch.isfinite(constants).all())
        self.updates += settings.updates

    def injected(self):
        self.forest.write_back()
        return Individual(copy.deepcopy(tree) for tree in self.individual), self.diverged

    def payload(self) -> dict:
        return {
            "trees": to_string(self.individual), "loss": self.loss.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "diverged": self.diverged, "updates": self.updates,
            "learner_updates": self.learner_updates,
            "replay": buffer_state(self.replay.buffer, self.settings.capacity),
        }

    def load_payload(self, saved: dict) -> None:
        self.loss = None  # (the saved critics, not these, are loaded below)
        self.reset_to(Individual(parse_tree(text, self.pset) for text in saved["trees"]))
        self.loss.load_state_dict(saved["loss"])
        self.actor_optimizer.load_state_dict(saved["actor_optimizer"])
        self.critic_optimizer.load_state_dict(saved["critic_optimizer"])
        self.diverged = bool(saved["diverged"])
        self.updates, self.learner_updates = saved["updates"], saved["learner_updates"]
        self.replay.buffer.load_state_dict(saved["replay"])


class InjectionLoop:
    """The injection steps of a :class:`~gp_torchrl.algorithms.algorithm.TreeLoop` (GP-DQN,
    pg), mixed in before it: :meth:`setup_injection` in ``__init__``, :attr:`observe` handed
    to the population's training and :meth:`train_learner` after it."""

    injector: Injector | None = None

    def setup_injection(self, cfg, dqn: DQNSettings, target: TargetSettings) -> None:
        """The injector of ``algo.injection`` (None when ``every`` is 0)."""
        settings = from_node(InjectionSettings, cfg.algo.get("injection") or {})
        spaces, ctx = self.ctx.spaces, self.ctx
        if not settings.every:
            self.injector = None
        elif spaces is not None:  # Box actions: a TD3-trained tree actor
            self.injector = BoxInjector(settings, self.pset, dqn.gamma, spaces.bounds,
                                        ctx.n_inputs, ctx.device)
        else:
            self.injector = Injector(settings, self.pset, dqn, target, ctx.device)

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
