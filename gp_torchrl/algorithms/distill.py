"""Distillation (``algo=distill``): a neural teacher imitated by Q-trees, through their gradients.

The thesis' future work ("differentiable trees would enable us to use supervised learning to
learn to imitate a teacher in the form of a neural network"), on GP-DQN's (mu + lambda) loop:

1. A teacher (``gp_torchrl.rl.teacher``: DQN or PPO on TorchRL, or a saved one) is trained once, at
   the start of the run, and kept in the run folder (``teacher.pt``, ``teacher.json``). Its env
   frames and episodes are the run's first (``stats.csv`` counts them).
2. The DAgger dataset (:class:`DAggerDataset`, a bounded TorchRL replay buffer of observations
   and the teacher's outputs on them) starts from ``dagger.teacher_episodes`` greedy teacher
   episodes.
3. Every new individual's constants are fitted to the teacher's outputs on that dataset, all
   offspring at once (:func:`fit_constants`: one Forest, one Adam over its ``[K, C]`` constants,
   each individual's loss its own, so individuals never mix): cross-entropy to the teacher's
   greedy action (``fit.loss: ce``), KL to its action distribution (``kl``), or regression on
   advantage-centred outputs (``advantage``); states optionally weighted by the teacher's gap
   between its best and worst output (``fit.weight: gap``, VIPER's Q-DAgger).
4. Fitness stays the real return on real greedy episodes (``eval_episodes``, re-assessment of
   survivors as GP-DQN's ``reassess_episodes``): imitation only fits constants, the environment
   decides who survives (NSGA-II on return and complexity, GP-DQN's varOr and height limit).
5. The states the students visit in those episodes, labelled by the teacher, join the dataset
   (at most ``dagger.states_per_generation`` per generation, drawn at random).

``best.json`` adds the teacher's record and the student's action agreement with the teacher on
the states of its own final episodes.
"""

from __future__ import annotations

import copy
import hashlib
import io
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from gp_torchrl.algorithms.algorithm import RunContext, TreeAlgoSettings, TreeLoop
from gp_torchrl.algorithms.constant_search import constant_search_settings
from gp_torchrl.rl.env_config import probe, probe_env
from gp_torchrl.rl.teacher import (
    TEACHER_SCHEMAS,
    Teacher,
    TeacherError,
    check_target,
    concrete_teacher,
    load_teacher,
    save_teacher,
    teacher_seed,
)
from gp_torchrl.rl.teacher_lanes import check_shards
from gp_torchrl.rl.teacher_train import (
    buffer_state,
    clear_checkpoint,
    read_attempts,
    train_to_target,
)
from gp_torchrl.run.config import ConfigError, Schema, from_node, group, key
from gp_torchrl.run.files import atomic_write_bytes, folder_file
from gp_torchrl.trees.evolution import linear_height, linear_population
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.population import clip_per_individual
from gp_torchrl.trees.primitives import resolve_names

__all__ = ["DAggerDataset", "DaggerSettings", "Distill", "DistillConfig", "FitSettings",
           "StateRecorder", "fit_constants", "imitation_loss"]


# --- settings -------------------------------------------------------------------------------------
FIT_LOSSES = ("ce", "kl", "advantage")


DISTILL_INITS = ("halfandhalf", "linear")


FIT_WEIGHTS = ("none", "gap")


@dataclass
class FitSettings(Schema):
    """``algo.fit`` (distill): how constants are fitted to the teacher."""

    section: ClassVar[str] = "algo.fit"
    loss: str = key("ce", "ce (teacher's greedy action; Box actions: the squared error of the "
                    "clipped action), kl (its softmax), advantage (regression)", "str",
                    choices=FIT_LOSSES)
    weight: str = key("none", "none, or gap: states weighted by the teacher's max - min output "
                      "(Box: its critic's, over an action grid; teacher=sac)", "str",
                      choices=FIT_WEIGHTS)
    temperature: float = key(1.0, "kl: the teacher's outputs / temperature before the softmax",
                             "float", low=0, low_open=True)
    steps: int = key(100, "Adam steps per fit", "int", low=0)
    batch_size: int = key(512, "states per step (one batch shared by all individuals)", "int",
                          low=1)
    lr: float = key(0.05, "Adam learning rate", "float", low=0, low_open=True)
    grad_clip: float = key(10.0, "per-individual gradient-norm clipping", "float", low=0,
                           low_open=True)


@dataclass
class DaggerSettings(Schema):
    """``algo.dagger`` (distill): the DAgger dataset."""

    section: ClassVar[str] = "algo.dagger"
    teacher_episodes: int = key(20, "greedy teacher episodes that start the dataset", "int",
                                low=0)
    capacity: int = key(200_000, "states kept (the oldest overwritten first)", "int", low=1)
    states_per_generation: int = key(20_000, "at most this many visited states join per "
                                     "generation", "int", low=1)


@dataclass
class DistillConfig(TreeAlgoSettings):
    """``algo`` of distillation (conf/algo/distill.yaml); its teacher: ``teacher``, one schema
    per ``teacher.kind``."""

    top_groups: ClassVar[dict] = {"teacher": TEACHER_SCHEMAS}  # one schema per teacher.kind
    name: str = key("distill", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("gpdqn", "a primitive set's name or a list of primitives", "names")
    eval_episodes: int = key(10, "greedy episodes that measure a new individual", "int", low=1)
    reassess_episodes: int | None = key(5, "more greedy episodes per survivor each generation",
                                        "int", low=0, null=True)
    lanes_per_individual: int = key(4, "env lanes each individual runs in parallel", "int",
                                    low=1)
    train_survivors: bool = key(False, "survivors fitted and assessed afresh every generation",
                                "bool")
    lamarckian: bool = key(True, "fitted constants written back into the trees", "bool")
    constant_relative: bool = key(True, "constant mutation c + N(0, sigma |c|), else "
                                  "c + N(0, sigma)", "bool")
    init: str = key("halfandhalf", "initial trees: halfandhalf (evolution.init_*_depth) or "
                    "linear (sums of c * x_i + c)", "str", choices=DISTILL_INITS)
    linear_terms: list = key([1, 4], "init linear: least and most inputs per tree", "ints",
                             low=0, length=2)
    term_mutation_rate: float = key(0.0, "share of the other mutations that add, drop or "
                                    "change a linear term", "float", low=0, high=1)
    prescreen: int = key(1, "individuals fitted per one assessed: those agreeing most with "
                         "the teacher are assessed (1: off)", "int", low=1)
    prescreen_states: int = key(4096, "dataset states the prescreen's agreement is measured on",
                                "int", low=1)
    fit: FitSettings = group(FitSettings, "the fit to the teacher")
    dagger: DaggerSettings = group(DaggerSettings, "the DAgger dataset")

    def check(self) -> None:
        super().check()
        if self.prescreen > 1 and not self.lamarckian:
            raise ConfigError("algo.prescreen > 1 keeps the prescreen's fit in the trees: it "
                              "needs algo.lamarckian=true")
        least, most = self.linear_terms
        if least > most:
            raise ConfigError(f"algo.linear_terms must be [least, most] with least <= most, "
                              f"got {list(self.linear_terms)}")
        if self.init == "linear" and not {"add", "mul"} <= set(resolve_names(
                self.primitives if isinstance(self.primitives, str) else list(self.primitives))):
            raise ConfigError("algo.init=linear needs the primitives add and mul")


# --- the dataset ----------------------------------------------------------------------------------
class StateRecorder:
    """An ``observe`` callback of :func:`~gp_torchrl.rl.assessment.assess`: keeps a copy of the
    observations of the lanes that step (the states visited in counted episodes)."""

    def __init__(self):
        self.chunks: list[np.ndarray] = []

    def __call__(self, observation: np.ndarray, active: np.ndarray) -> None:
        self.chunks.append(observation[active.reshape(-1)].copy())

    def states(self) -> np.ndarray:
        return np.concatenate(self.chunks) if self.chunks else np.zeros((0, 0), np.float32)


class DAggerDataset:
    """Observations and the teacher's outputs on them, in a bounded TorchRL replay buffer
    (``TensorDictReplayBuffer`` over a ``LazyTensorStorage``; keys ``"observation"`` ``[n]``
    and ``"teacher"`` ``[A]``; with ``gap_bounds`` (Box actions, ``fit.weight: gap``) also
    ``"weight"``, the teacher's :meth:`~gp_torchrl.rl.teacher.Teacher.action_gap` there)."""

    def __init__(self, teacher: Teacher | None, capacity: int, gap_bounds: tuple | None = None):
        self.teacher, self.capacity, self.gap_bounds = teacher, capacity, gap_bounds
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity))

    def __len__(self) -> int:
        return len(self.buffer)

    def add(self, observations: np.ndarray | torch.Tensor) -> None:
        """Label ``[M, n]`` observations with the teacher and store them."""
        observations = torch.as_tensor(observations, dtype=torch.float32)
        if len(observations) == 0:
            return
        labels = {"observation": observations, "teacher": self.teacher.outputs(observations)}
        if self.gap_bounds is not None:
            labels["weight"] = self.teacher.action_gap(observations, *self.gap_bounds)
        self.buffer.extend(TensorDict(labels, batch_size=[len(observations)]))

    def sample(self, batch_size: int) -> TensorDict:
        return self.buffer.sample(batch_size)

    # (checkpoint: the buffer's own state dict, tensors and ints only: weights_only loading)
    def to_bytes(self) -> bytes:
        """:func:`~gp_torchrl.rl.teacher_train.buffer_state` of the dataset, saved."""
        data = io.BytesIO()
        torch.save(buffer_state(self.buffer, self.capacity), data)
        return data.getvalue()

    def load_bytes(self, data: bytes) -> None:
        self.buffer.load_state_dict(torch.load(io.BytesIO(data), weights_only=True))


# --- fitting --------------------------------------------------------------------------------------
def imitation_loss(outputs: torch.Tensor, teacher: torch.Tensor, settings: FitSettings,
                   bounds: tuple | None = None, weight: torch.Tensor | None = None
                   ) -> torch.Tensor:
    """Per-state imitation loss ``[K, B]`` of student outputs ``[K, B, A]`` against teacher
    outputs ``[B, A]`` (see :class:`FitSettings`), weighted when ``weight`` is ``gap``.

    ``bounds`` (Box actions: ``(low, high)``): the teacher's outputs are its actions, and the
    loss is the squared error of the student's clipped action, summed over the dimensions;
    where the student's output is past a bound that the teacher's action sits on, the error
    is 0, elsewhere its gradient is the unclipped output's (so an output past the bounds is
    pulled back). With ``gap``, each state's error is weighted by ``weight`` ``[B]`` (the
    dataset's: the teacher critic's :meth:`~gp_torchrl.rl.teacher.Teacher.action_gap`), over
    its batch mean."""
    if bounds is not None:
        per_state = action_error(outputs, teacher, bounds)
        if settings.weight == "gap":
            if weight is None:
                raise ValueError("fit.weight=gap on Box actions needs the dataset's weights")
            per_state = per_state * (weight / weight.mean().clamp(min=1e-8))
        return per_state
    if settings.loss == "ce":
        per_state = F.cross_entropy(outputs.transpose(1, 2),
                                    teacher.argmax(-1).expand(outputs.shape[0], -1),
                                    reduction="none")
    elif settings.loss == "kl":
        target = F.log_softmax(teacher / settings.temperature, dim=-1)
        per_state = (target.exp() * (target - F.log_softmax(outputs, dim=-1))).sum(-1)
    elif settings.loss == "advantage":  # the state value's scale does not enter
        centred = teacher - teacher.mean(-1, keepdim=True)
        per_state = (outputs - outputs.mean(-1, keepdim=True) - centred).pow(2).mean(-1)
    else:
        raise ValueError(f"unknown fit loss {settings.loss!r}: {', '.join(FIT_LOSSES)}")
    if settings.weight == "gap":  # Q-DAgger: how much the choice matters in that state
        gap = teacher.max(-1).values - teacher.min(-1).values
        per_state = per_state * (gap / gap.mean().clamp(min=1e-8))
    elif settings.weight != "none":
        raise ValueError(f"unknown fit weight {settings.weight!r}: {', '.join(FIT_WEIGHTS)}")
    return per_state


def action_error(outputs: torch.Tensor, teacher: torch.Tensor, bounds: tuple) -> torch.Tensor:
    """``[K, B]``: sum over the A dimensions of (clip(outputs) - teacher)^2, with the gradient
    of (outputs - teacher) except where both are at (or past) the same bound (see
    :func:`imitation_loss`)."""
    low = torch.as_tensor(bounds[0], dtype=outputs.dtype, device=outputs.device)
    high = torch.as_tensor(bounds[1], dtype=outputs.dtype, device=outputs.device)
    tol = 1e-6 * (high - low)
    agree = (((outputs >= high) & (teacher >= high - tol))
             | ((outputs <= low) & (teacher <= low + tol)))
    error = torch.where(agree, 0.0, outputs - teacher)
    return error.pow(2).sum(-1)


# held equal to fitting each individual alone by tests/test_distill.py::
# test_fitting_k_individuals_at_once_equals_fitting_each_alone
def fit_constants(forest: Forest, dataset: DAggerDataset, settings: FitSettings,
                  bounds: tuple | None = None) -> torch.Tensor:
    """Fit the constants of every individual of ``forest`` to the teacher on ``dataset``:
    ``steps`` Adam steps on batches of ``batch_size`` states (the same batch for all), each
    individual's mean loss its own and its gradient clipped on its own. An individual whose
    loss or constants become non-finite is marked (returned ``[K]`` bool) and its constants
    stop moving. The constants are left in ``forest`` (``write_back`` writes them to the trees).
    """
    k = forest.n_individuals
    diverged = torch.zeros(k, dtype=torch.bool)
    if len(dataset) == 0 or settings.steps == 0:
        return diverged
    optimizer = torch.optim.Adam([forest.constants], lr=settings.lr)
    n_constants = torch.tensor(forest.n_constants, device=forest.constants.device)
    for _ in range(settings.steps):
        batch = dataset.sample(settings.batch_size)
        per_individual = imitation_loss(forest(batch["observation"], shared=True), batch["teacher"],
                                        settings, bounds, batch.get("weight", None)).mean(1)
        bad = ~torch.isfinite(per_individual)
        if bad.any():
            diverged |= bad
            per_individual = torch.where(bad, 0.0, per_individual)
        forest.constants.grad = None
        per_individual.sum().backward()
        grad = forest.constants.grad
        grad.masked_fill_(diverged[:, None] | ~torch.isfinite(grad), 0.0)
        clip_per_individual(grad, n_constants, settings.grad_clip)
        kept = forest.constants.detach()[diverged] if diverged.any() else None
        optimizer.step()
        if kept is not None:
            with torch.no_grad():
                forest.constants[diverged] = kept
    with torch.no_grad():
        diverged |= ~torch.isfinite(forest.constants).all(dim=1)
    return diverged


# --- the algorithm --------------------------------------------------------------------------------
def obtain_teacher(cfg: DictConfig, ctx: RunContext, out_dir: Path | None
                   ) -> tuple[Teacher, list[dict]]:
    """The run's teacher: the one in the run folder (a resumed or restarted run), else the one of
    ``teacher=file`` (copied into the run folder), else a new one trained now (saved there; up
    to ``teacher.attempts`` trainings, :func:`~gp_torchrl.rl.teacher_train.train_to_target`),
    with the records of the attempts below target before it. Below ``teacher.target_return``:
    :class:`~gp_torchrl.rl.teacher.TeacherError`."""
    box = ctx.spaces is not None and ctx.spaces.continuous
    settings, where = concrete_teacher(cfg.teacher, box), "the run folder"
    fits = {"env_id": ctx.env_id, "n_inputs": ctx.n_inputs, "n_actions": ctx.n_actions}
    failed = read_attempts(out_dir)  # (the attempts below target before this teacher)
    if out_dir is not None and (out_dir / "teacher.json").exists():
        teacher = load_teacher(out_dir, **fits)
    elif settings.kind == "file":
        teacher, where = load_teacher(settings.path, **fits), str(settings.path)
    else:  # (a bar while it trains; a checkpoint in the run folder at every greedy measure,
        # from which a killed run resumes to the same teacher; teacher.attempts trainings)
        teacher, failed = train_to_target(
            settings, ctx.env_id, ctx.max_episode_steps, ctx.n_inputs, ctx.n_actions,
            teacher_seed(ctx.seed), workers=ctx.workers,
            progress=bool(cfg.get("progress", False)), checkpoint_dir=out_dir)
    if settings.kind not in ("file", teacher.spec.kind):
        raise TeacherError(f"{where} holds a {teacher.spec.kind} teacher, this run asks for "
                           f"teacher={settings.kind}: use another run folder")
    if out_dir is not None and not (out_dir / "teacher.json").exists():
        save_teacher(out_dir, teacher)
    if out_dir is not None:
        clear_checkpoint(out_dir)  # (the saved teacher replaces it)
    check_target(teacher, settings.get("target_return"), where, attempts=len(failed) + 1)
    return teacher, failed


class Distill(TreeLoop):
    """GP-DQN's loop with DQN training replaced by fitting to a teacher (module docstring)."""

    name = "distill"
    schema = DistillConfig
    box_actions = True  # with a Box teacher (ppo, sac): the student regresses its action

    def __init__(self, cfg: DictConfig, ctx: RunContext):
        super().__init__(cfg, ctx)
        self.fit = from_node(FitSettings, cfg.algo.fit)
        self.dagger = from_node(DaggerSettings, cfg.algo.dagger)
        # Box actions: the teacher's outputs are its actions, the student's clipped to these
        self.bounds = None if ctx.spaces is None else ctx.spaces.bounds
        self.teacher = None  # (prepare: after the checkpoint is accepted)
        self.failed_attempts: list[dict] = []  # (teacher.attempts: those below target)
        gap = self.bounds is not None and self.fit.weight == "gap"  # (Box: the critic's gap)
        self.dataset = DAggerDataset(None, self.dagger.capacity, self.bounds if gap else None)
        self.visited = StateRecorder()

    def prepare(self) -> None:
        """The teacher: loaded from the run folder, or ``teacher=file``'s, or trained now and
        saved there (:func:`obtain_teacher`); only after a checkpoint was accepted."""
        self.teacher, self.failed_attempts = obtain_teacher(self.cfg, self.ctx, self.ctx.out_dir)
        self.dataset.teacher = self.teacher
        if self.dataset.gap_bounds is not None and self.teacher.spec.kind != "sac":
            raise ConfigError(f"algo.fit.weight=gap on Box actions weights states by the "
                              f"teacher's critic: teacher=sac has one, this teacher is "
                              f"{self.teacher.spec.kind} (with it: algo.fit.weight=none)")
        # the streams from here on do not depend on whether the teacher was trained or loaded
        random.seed(self.cfg.seed)
        torch.manual_seed(self.cfg.seed)

    @classmethod
    def check_run(cls, values: dict) -> None:
        algo, evo = values["algo"], values["evolution"]
        try:
            box = probe(values["env"].id).continuous
        except ConfigError:
            box = False  # (the env's own error comes next)
        if box and algo.fit.loss != "ce":
            raise ConfigError(f"{values['env'].id} has Box actions: the student regresses the "
                              f"teacher's action (algo.fit.loss=ce), got loss={algo.fit.loss}")
        if box and values["teacher"].kind == "dqn":
            raise ConfigError(f"teacher=dqn needs discrete actions; {values['env'].id} has Box "
                              f"actions: teacher=sac or ppo")
        kind = values["teacher"].kind
        if kind == "auto":
            kind = concrete_teacher(OmegaConf.create({"kind": "auto"}), box).kind
        if box and algo.fit.weight == "gap" and kind not in ("sac", "file"):
            raise ConfigError(f"algo.fit.weight=gap on Box actions weights states by the "
                              f"teacher's critic: teacher=sac has one, teacher={kind} has "
                              f"not (with it: algo.fit.weight=none)")
        if algo.init == "linear":
            height = linear_height(algo.linear_terms[1])
            if height > evo.height_limit:
                raise ConfigError(f"algo.linear_terms: trees of {algo.linear_terms[1]} inputs "
                                  f"are {height} high, over evolution.height_limit="
                                  f"{evo.height_limit}")
        teacher = values["teacher"]
        if teacher.kind != "file":  # its training lanes in env.workers equal shards
            envs = concrete_teacher(OmegaConf.create({"kind": "auto"}), box).envs \
                if teacher.kind == "auto" else teacher.envs
            try:
                check_shards(envs, values["env"].workers)
            except TeacherError as error:
                raise ConfigError(str(error)) from None
        if teacher.kind != "file" and algo.init != "linear":
            return
        try:
            n_inputs, n_actions = probe_env(values["env"].id)
        except ConfigError:
            return  # (the env's own error comes next)
        if algo.init == "linear" and algo.linear_terms[1] > n_inputs:
            raise ConfigError(f"algo.linear_terms: at most {n_inputs} inputs in "
                              f"{values['env'].id}, got {list(algo.linear_terms)}")
        if teacher.kind != "file":
            return
        try:
            load_teacher(teacher.path, env_id=values["env"].id, n_inputs=n_inputs,
                         n_actions=n_actions)
        except TeacherError as error:
            raise ConfigError(f"teacher.path: {error}") from None

    @property
    def observer(self):  # the states the students visit join the dataset
        return self.visited

    # --- one generation ---
    def _train_and_assess(self, individuals: list) -> None:
        if not individuals:
            return
        algo, ctx = self.cfg.algo, self.ctx
        trained = individuals if algo.lamarckian else [copy.deepcopy(list(ind))
                                                       for ind in individuals]
        forest = Forest(trained, self.pset, device=ctx.device)
        diverged = fit_constants(forest, self.dataset, self.fit, self.bounds)
        forest.write_back()
        ctx.count(0, 0, int(diverged.sum()))
        self.assess_trained(individuals, trained, diverged.tolist())

    def _grow_dataset(self) -> None:
        """The generation's visited states (at most ``states_per_generation``, drawn at random)
        into the dataset, labelled by the teacher."""
        states = self.visited.states()
        self.visited = StateRecorder()
        if len(states) > self.dagger.states_per_generation:
            keep = torch.randperm(len(states))[: self.dagger.states_per_generation]
            states = states[keep.sort().values.numpy()]
        self.dataset.add(states)

    # --- prescreening: more offspring fitted than assessed ---
    def initial_trees(self, n: int) -> list:
        return self.prescreened(super().initial_trees(n * self.cfg.algo.prescreen), n)

    def make_offspring(self, population: list, n: int) -> list:
        return self.prescreened(super().make_offspring(population, n * self.cfg.algo.prescreen),
                                n)

    def prescreened(self, candidates: list, n: int) -> list:
        """With ``algo.prescreen`` > 1: the candidates' constants fitted to the teacher (all at
        once, written back), and the ``n`` whose greedy actions agree most with the teacher's on
        ``algo.prescreen_states`` states of the dataset (then the first drawn) kept, in their
        order, to be fitted once more and assessed; the others are never run. Imitation only
        filters what the environment measures: fitness stays the real return."""
        if len(candidates) <= n:
            return candidates
        forest = Forest(candidates, self.pset, device=self.ctx.device)
        diverged = fit_constants(forest, self.dataset, self.fit, self.bounds)
        forest.write_back()
        states = self.dataset.sample(self.cfg.algo.prescreen_states)
        with torch.no_grad():
            outputs = forest(states["observation"], shared=True)
            if self.bounds is None:
                agree = (outputs.argmax(-1) == states["teacher"].argmax(-1)).double().mean(1)
            else:  # (Box actions: the least error of the clipped action)
                agree = -action_error(outputs, states["teacher"], self.bounds).double().mean(1)
        agree[diverged] = -1.0
        ranked = sorted(range(len(candidates)), key=lambda i: (-float(agree[i]), i))
        return [candidates[i] for i in sorted(ranked[:n])]

    def draw_trees(self, n: int) -> list:
        """``algo.init``: GP-DQN's half-and-half trees, or sparse linear trees
        (:func:`~gp_torchrl.trees.evolution.linear_population`, ``algo.linear_terms`` inputs
        each)."""
        if self.cfg.algo.init == "linear":
            return linear_population(self.pset, n, self.ctx.n_actions,
                                     terms=self.cfg.algo.linear_terms)
        return super().draw_trees(n)

    def initial_population(self) -> list:
        spec, ctx = self.teacher.spec, self.ctx
        failed = self.failed_attempts  # the teachers' frames come first, every attempt's
        ctx.count(spec.episodes + sum(r["episodes"] for r in failed),
                  spec.frames + sum(r["frames"] for r in failed))
        if self.dagger.teacher_episodes > 0:
            recorder = StateRecorder()
            lanes = min(self.dagger.teacher_episodes, 50)
            ctx.assess(self.teacher.policy(), 1, lanes, self.dagger.teacher_episodes,
                       observe=recorder)
            self.dataset.add(recorder.states())
        population = super().initial_population()
        self._grow_dataset()
        return population

    def next_generation(self, population: list, generation: int) -> list:
        survivors = super().next_generation(population, generation)
        self._grow_dataset()
        return survivors

    @classmethod
    def episodes_needed(cls, cfg: DictConfig, generation: int) -> int:
        algo, evo = cfg.algo, cfg.evolution
        search = constant_search_settings(algo.get("constant_search"))
        if generation == 0:
            return (evo.mu * algo.eval_episodes + algo.dagger.teacher_episodes
                    + search.episodes_at_most(evo.mu))
        return (evo.lambda_ * algo.eval_episodes + evo.mu * (algo.get("reassess_episodes") or 0)
                + search.episodes_at_most(evo.mu + evo.lambda_))

    # --- checkpoint: the dataset, in a file of its own beside checkpoint.json ---
    def checkpoint_state(self, out_dir: Path, generation: int) -> dict:
        data = self.dataset.to_bytes()
        name = f"dagger-{generation}.pt"
        atomic_write_bytes(out_dir / name, data)
        for old in out_dir.glob("dagger-*.pt"):  # the one the previous checkpoint names stays
            if old.name not in (name, f"dagger-{generation - 1}.pt"):
                old.unlink()
        return {"dataset": name, "sha256": hashlib.sha256(data).hexdigest()}

    def restore_state(self, state: dict, out_dir: Path) -> None:
        path = folder_file(out_dir, state["dataset"])  # a plain name inside the folder
        if not path.is_file():
            raise ValueError(f"{path.name} is missing")
        data = path.read_bytes()
        if hashlib.sha256(data).hexdigest() != state["sha256"]:
            raise ValueError(f"{path.name} does not match the checkpoint (sha256 differs)")
        self.dataset.load_bytes(data)

    # --- best.json ---
    def final_recorder(self) -> StateRecorder:
        return StateRecorder()

    def final_report(self, best, recorder: StateRecorder | None) -> dict:
        spec = self.teacher.spec
        report = {"teacher": {
            "kind": spec.kind, "return_mean": spec.return_mean, "return_std": spec.return_std,
            "episodes": spec.final_episodes, "frames": spec.frames, "wall_s": spec.wall_s,
            "hidden": list(spec.hidden),
        }}
        if self.failed_attempts:  # (teacher.attempts: the trainings below target before it)
            report["teacher"]["failed_attempts"] = [dict(r) for r in self.failed_attempts]
        states = recorder.states() if recorder is not None else np.zeros((0, 0))
        if len(states):
            obs = torch.as_tensor(states)
            with torch.no_grad():
                student = Forest([best.assessed_trees], self.pset)(obs[None])[0]
                teacher = self.teacher.outputs(obs)
            if self.bounds is None:
                agreement = (student.argmax(-1) == teacher.argmax(-1)).double().mean()
                report["agreement"] = float(agreement)
            else:  # Box actions: how far the clipped actions are from the teacher's (RMS)
                low, high = (torch.tensor(b, dtype=student.dtype) for b in self.bounds)
                error = torch.minimum(torch.maximum(student, low), high) - teacher
                report["action_rmse"] = float(error.double().pow(2).mean().sqrt())
            report["agreement_states"] = len(states)
        return report
