"""Neural teachers for distillation (``algo=distill``): a DQN or PPO agent trained with TorchRL's
own parts, saved as a state dict plus a JSON spec, loaded without unpickling code.

* ``teacher=dqn``: an MLP ``QValueActor`` with ``EGreedyModule`` exploration, a ``Collector``, a
  ``TensorDictReplayBuffer``, ``DQNLoss`` and ``HardUpdate``; the teacher's outputs are its
  Q-values.
* ``teacher=ppo``: a ``ProbabilisticActor`` with a categorical head over an MLP's logits, a
  ``ValueOperator`` critic, ``GAE`` and ``ClipPPOLoss``, on a ``Collector``; the outputs are the
  logits.
* ``teacher=file``: a teacher saved by an earlier run (``teacher.path``: its folder or its
  ``teacher.json``).

Training is measured greedily every ``eval_every`` collector batches on ``eval_episodes``
episodes; the best weights are kept, and training stops once that measure reaches
``stop_return`` (or at ``max_frames``). The kept teacher is then measured on
``final_episodes`` fresh episodes (100 by default); a teacher below ``target_return`` stops the
run with a :class:`TeacherError` rather than being distilled. Every env frame the teacher used
(training, its measures) is recorded in its spec, so a distilled run counts them.

Files (in the run folder): ``teacher.pt`` (the network's state dict, ``torch.load(...,
weights_only=True)``) and ``teacher.json`` (:class:`TeacherSpec`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.modules import MLP, EGreedyModule, ProbabilisticActor, QValueActor, ValueOperator
from torchrl.objectives import ClipPPOLoss, DQNLoss, HardUpdate
from torchrl.objectives.value import GAE

from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.rl.assessment import assess
from gp_torchrl.rl.envs import make_lanes, reseed
from gp_torchrl.run.config import ConfigError, Schema, key
from gp_torchrl.trees.export import atomic_write_bytes

__all__ = [
    "TEACHER_FILES",
    "TEACHER_SCHEMAS",
    "DQNTeacherConfig",
    "FileTeacherConfig",
    "PPOTeacherConfig",
    "Teacher",
    "TeacherError",
    "TeacherSpec",
    "load_teacher",
    "save_teacher",
    "train_teacher",
]

TEACHER_VERSION = 1
TEACHER_FILES = ("teacher.pt", "teacher.json")
_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


class TeacherError(ValueError):
    """A teacher that cannot be used: unreadable or foreign files, or one below its target."""


# --- settings (the teacher config groups' schemas, conf/teacher/) -----------------------------
@dataclass
class _TeacherBase(Schema):
    section: ClassVar[str] = "teacher"
    target_return: float | None = key(None, "a teacher below this return stops the run",
                                      "float", null=True)


@dataclass
class _TrainedTeacher(_TeacherBase):
    hidden: list = key([64, 64], "the MLP's hidden widths", "ints", low=1)
    activation: str = key("tanh", "tanh or relu", "str", choices=("tanh", "relu"))
    envs: int = key(16, "collector lanes", "int", low=1)
    steps: int = key(1024, "steps per lane per collector batch", "int", low=1)
    lr: float = key(0.0003, "Adam learning rate", "float", low=0, low_open=True)
    gamma: float = key(0.999, "discount", "float", low=0, high=1)
    grad_clip: float = key(0.5, "gradient-norm clipping", "float", low=0, low_open=True)
    max_frames: int = key(2_000_000, "training budget (frames)", "int", low=1)
    eval_every: int = key(2, "collector batches between greedy measures", "int", low=1)
    eval_episodes: int = key(20, "episodes of a greedy measure", "int", low=1)
    stop_return: float | None = key(None, "stop once a greedy measure reaches this", "float",
                                    null=True)
    final_episodes: int = key(100, "episodes of the kept teacher's recorded return", "int",
                              low=0)


@dataclass
class PPOTeacherConfig(_TrainedTeacher):
    """``teacher=ppo`` (conf/teacher/ppo.yaml)."""

    kind: str = key("ppo", "the teacher kind", "str", choices=("ppo",))
    minibatch: int = key(64, "PPO minibatch", "int", low=1)
    epochs: int = key(4, "PPO epochs per collector batch", "int", low=1)
    gae_lambda: float = key(0.98, "GAE lambda", "float", low=0, high=1)
    clip: float = key(0.2, "PPO clip", "float", low=0, low_open=True)
    entropy: float = key(0.01, "entropy bonus coefficient", "float", low=0)
    critic_coeff: float = key(0.5, "critic loss coefficient", "float", low=0)

    def check(self) -> None:
        if self.minibatch > self.envs * self.steps:
            raise ConfigError("teacher.minibatch must be at most teacher.envs * teacher.steps")


@dataclass
class DQNTeacherConfig(_TrainedTeacher):
    """``teacher=dqn`` (conf/teacher/dqn.yaml)."""

    kind: str = key("dqn", "the teacher kind", "str", choices=("dqn",))
    updates: int = key(1, "gradient updates per collector batch", "int", low=1)
    batch_size: int = key(128, "transitions per update", "int", low=1)
    buffer_size: int = key(50_000, "replay buffer transitions", "int", low=1)
    learning_starts: int = key(1000, "frames before the first update", "int", low=0)
    loss: str = key("smooth_l1", "DQNLoss loss_function: l2 or smooth_l1", "str",
                    choices=("l2", "smooth_l1"))
    target_interval: int = key(250, "HardUpdate: updates between target copies", "int", low=1)
    eps_start: float = key(1.0, "epsilon-greedy start", "float", low=0, high=1)
    eps_end: float = key(0.1, "epsilon-greedy end", "float", low=0, high=1)
    eps_frames: int = key(12_000, "linear epsilon decay over this many frames", "int", low=1)


@dataclass
class FileTeacherConfig(_TeacherBase):
    """``teacher=file teacher.path=...`` (conf/teacher/file.yaml): a saved teacher."""

    kind: str = key("file", "the teacher kind", "str", choices=("file",))
    path: str = key("???", "the folder (or teacher.json) of a saved teacher", "str")

    def check(self) -> None:
        if self.path in ("", "???"):
            raise ConfigError("teacher.path must name a saved teacher (teacher=file "
                              "teacher.path=RUN)")


TEACHER_SCHEMAS = {"ppo": PPOTeacherConfig, "dqn": DQNTeacherConfig, "file": FileTeacherConfig}


@dataclass
class TeacherSpec:
    """What ``teacher.json`` holds: enough to rebuild the network, and the teacher's record."""

    kind: str  # "dqn" (outputs: Q-values) or "ppo" (outputs: logits)
    env_id: str
    n_inputs: int
    n_actions: int
    hidden: list[int]
    activation: str
    frames: int = 0  # env frames of its training and measures, all counted
    episodes: int = 0
    wall_s: float = 0.0
    return_mean: float | None = None  # on `final_episodes` fresh episodes
    return_std: float | None = None
    final_episodes: int = 0
    config: dict = field(default_factory=dict)  # the teacher config it was trained with
    weights_sha256: str = ""
    version: int = TEACHER_VERSION

    @property
    def outputs(self) -> str:
        return "q" if self.kind == "dqn" else "logits"


def make_network(spec: TeacherSpec) -> nn.Module:
    """The teacher's MLP, ``[*batch, n_inputs] -> [*batch, n_actions]``."""
    return MLP(in_features=spec.n_inputs, out_features=spec.n_actions, num_cells=list(spec.hidden),
               activation_class=_ACTIVATIONS[spec.activation])


class Teacher:
    """A trained teacher: its network (``outputs(obs)``: Q-values or logits) and its spec."""

    def __init__(self, network: nn.Module, spec: TeacherSpec):
        self.network, self.spec = network.eval(), spec

    @torch.no_grad()
    def outputs(self, observation: torch.Tensor) -> torch.Tensor:
        """``[*batch, n_inputs]`` float32 -> ``[*batch, n_actions]`` (in chunks: no big
        intermediate for a large dataset)."""
        flat = observation.reshape(-1, self.spec.n_inputs)
        out = torch.cat([self.network(chunk) for chunk in flat.split(65536)]) if len(flat) else \
            flat.new_zeros(0, self.spec.n_actions)
        return out.reshape(*observation.shape[:-1], self.spec.n_actions)

    def policy(self) -> TensorDictSequential:
        """A greedy actor (argmax of the outputs) reading ``"observation"`` ``[K, N, n]``."""
        return make_policy_actor(self.network)


# --- files ----------------------------------------------------------------------------------------
def _state_bytes(network: nn.Module) -> bytes:
    import io

    buffer = io.BytesIO()
    torch.save({k: v.detach().clone() for k, v in network.state_dict().items()}, buffer)
    return buffer.getvalue()


def save_teacher(folder: str | Path, teacher: Teacher) -> None:
    """``teacher.pt`` (state dict) then ``teacher.json`` (spec, with the weights' sha256) in
    ``folder``, each written atomically (the JSON last: a folder with it holds both)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = _state_bytes(teacher.network)
    teacher.spec.weights_sha256 = hashlib.sha256(data).hexdigest()
    atomic_write_bytes(folder / "teacher.pt", data)
    atomic_write_bytes(folder / "teacher.json",
                  json.dumps(dataclasses.asdict(teacher.spec), indent=1, allow_nan=False).encode())


def _teacher_json(path: Path) -> Path:
    return path / "teacher.json" if path.is_dir() else path


def _parse_spec(text: str, where: Path) -> TeacherSpec:
    try:
        raw = json.loads(text)
    except ValueError as error:
        raise TeacherError(f"{where} is not JSON ({error})") from None
    if not isinstance(raw, dict):
        raise TeacherError(f"{where} is not a teacher spec (a JSON object)")
    names = {f.name: f for f in dataclasses.fields(TeacherSpec)}
    unknown = sorted(set(raw) - set(names))
    missing = sorted(n for n, f in names.items() if n not in raw and
                     f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    if unknown or missing:
        raise TeacherError(f"{where} is not a teacher spec (unknown keys {unknown}, missing "
                           f"{missing})")
    spec = TeacherSpec(**raw)
    checks = [
        (spec.version == TEACHER_VERSION, f"version {spec.version!r}, expected {TEACHER_VERSION}"),
        (spec.kind in ("dqn", "ppo"), f"kind {spec.kind!r} (dqn or ppo)"),
        (spec.activation in _ACTIVATIONS, f"activation {spec.activation!r}"),
        (all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in
             [spec.n_inputs, spec.n_actions, *spec.hidden]) and isinstance(spec.hidden, list),
         "sizes must be integers >= 1"),
        (isinstance(spec.frames, int) and spec.frames >= 0, f"frames {spec.frames!r}"),
        (isinstance(spec.episodes, int) and spec.episodes >= 0, f"episodes {spec.episodes!r}"),
        (isinstance(spec.weights_sha256, str), "weights_sha256 must be a string"),
    ]
    for ok, why in checks:
        if not ok:
            raise TeacherError(f"{where}: {why}")
    return spec


def load_teacher(path: str | Path, *, env_id: str | None = None, n_inputs: int | None = None,
                 n_actions: int | None = None) -> Teacher:
    """The teacher saved in ``path`` (a folder with ``teacher.json`` and ``teacher.pt``, or the
    JSON itself). Parsed, never unpickled (``weights_only=True``); a truncated, foreign or
    mismatched file (another env, other sizes, weights whose sha256 differs) is a
    :class:`TeacherError` with a one-line message."""
    json_path = _teacher_json(Path(path))
    weights_path = json_path.with_name("teacher.pt")
    if not json_path.is_file() or not weights_path.is_file():
        raise TeacherError(f"no teacher at {path} (need teacher.json and teacher.pt)")
    spec = _parse_spec(json_path.read_text(), json_path)
    for name, want, have in (("env", env_id, spec.env_id), ("inputs", n_inputs, spec.n_inputs),
                             ("actions", n_actions, spec.n_actions)):
        if want is not None and want != have:
            raise TeacherError(f"{json_path}: a teacher for {name} {have!r}, this run needs "
                               f"{want!r}")
    data = weights_path.read_bytes()
    if spec.weights_sha256 and hashlib.sha256(data).hexdigest() != spec.weights_sha256:
        raise TeacherError(f"{weights_path} does not match {json_path.name} (sha256 differs: "
                           f"truncated or replaced)")
    import io

    try:
        state = torch.load(io.BytesIO(data), weights_only=True)
    except Exception as error:  # torch raises several kinds for a bad file
        raise TeacherError(f"{weights_path} is not a readable state dict "
                           f"({str(error).splitlines()[0][:200]})") from None
    network = make_network(spec)
    try:
        network.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as error:
        raise TeacherError(f"{weights_path} does not fit {json_path.name} "
                           f"({str(error).splitlines()[0][:200]})") from None
    return Teacher(network, spec)


# --- measuring ------------------------------------------------------------------------------------
class TeacherRun:
    """Env seeds and frame counts of one teacher's training (its own seed space)."""

    def __init__(self, env_id: str, max_episode_steps: int | None, seed: int):
        self.env_id, self.max_episode_steps = env_id, max_episode_steps
        self.seed, self.calls = seed, 0
        self.frames = self.episodes = 0

    def next_seed(self) -> int:
        self.calls += 1
        return self.seed + self.calls

    def measure(self, network: nn.Module, episodes: int, *, observe=None) -> np.ndarray:
        """Greedy returns of ``network`` on ``episodes`` fresh episodes (counted)."""
        lanes = min(episodes, 50)
        env = make_lanes(self.env_id, 1, lanes, seed=0, max_episode_steps=self.max_episode_steps)
        reseed(env, self.next_seed())
        was_training = network.training
        network.eval()
        try:
            result = assess(env, make_policy_actor(network), episodes, observe=observe)
        finally:
            network.train(was_training)
            env.close()
        self.frames += result.frames
        self.episodes += result.episodes
        return result.returns[0].numpy()


def _orthogonal(mlp: nn.Module, last_gain: float) -> None:
    linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, gain=last_gain if i == len(linears) - 1 else math.sqrt(2))
        nn.init.zeros_(layer.bias)


def train_teacher(settings: DictConfig, env_id: str, max_episode_steps: int | None,
                  n_inputs: int, n_actions: int, seed: int,
                  progress: Callable[[str], None] | None = None) -> Teacher:
    """Train the teacher ``settings`` describes (``teacher`` config: kind dqn or ppo) on
    ``env_id``, with env seeds derived from ``seed`` and torch's generator as it stands."""
    config = OmegaConf.to_container(settings, resolve=True)
    spec = TeacherSpec(kind=settings.kind, env_id=env_id, n_inputs=n_inputs, n_actions=n_actions,
                       hidden=list(settings.hidden), activation=settings.activation,
                       config=config)
    network = make_network(spec)
    run = TeacherRun(env_id, max_episode_steps, seed)
    start = time.perf_counter()
    best = {"return": -math.inf, "state": None}

    def checkpoint(frames: int) -> bool:
        """Measure, keep the best weights; True once the measure reaches ``stop_return``."""
        mean = float(np.mean(run.measure(network, settings.eval_episodes)))
        if mean > best["return"]:
            best.update(state={k: v.detach().clone() for k, v in network.state_dict().items()},
                        **{"return": mean})
        if progress is not None:
            progress(f"teacher {settings.kind}: {frames:,} frames, greedy {mean:.1f} "
                     f"(best {best['return']:.1f})")
        return settings.stop_return is not None and mean >= settings.stop_return

    trainer = {"dqn": _train_dqn, "ppo": _train_ppo}[settings.kind]
    frames = trainer(network, settings, run, checkpoint)
    if best["state"] is not None:
        network.load_state_dict(best["state"])
    returns = run.measure(network, settings.final_episodes) if settings.final_episodes else \
        np.zeros(0)
    spec.frames = int(frames + run.frames)
    spec.episodes = int(run.episodes)  # (training episodes are counted by the trainers)
    spec.wall_s = round(time.perf_counter() - start, 3)
    if len(returns):
        spec.return_mean, spec.return_std = float(np.mean(returns)), float(np.std(returns))
        spec.final_episodes = len(returns)
    return Teacher(network, spec)


def check_target(teacher: Teacher, target_return: float | None, where: str) -> None:
    """A :class:`TeacherError` when the teacher's measured return is below ``target_return``."""
    spec = teacher.spec
    if target_return is None:
        return
    if spec.return_mean is None or not spec.return_mean >= target_return:
        raise TeacherError(
            f"the {spec.kind} teacher in {where} scored {spec.return_mean} on "
            f"{spec.final_episodes} fresh episodes, below teacher.target_return={target_return}: "
            f"not distilled (train longer: teacher.max_frames, or lower the target)")


# --- the trainers (TorchRL parts) ---------------------------------------------------------------
def _collector_env(settings, run: TeacherRun):
    env = make_lanes(run.env_id, 1, settings.envs, seed=0,
                     max_episode_steps=run.max_episode_steps)
    reseed(env, run.next_seed())
    return env


def _episodes_in(batch) -> int:
    return int(batch["next", "done"].sum())


def _drive(collector, env, run: TeacherRun, eval_every: int, checkpoint, learn) -> int:
    """The trainers' loop: ``learn(batch, frames)`` on each collector batch (``frames``: the
    training frames so far, this batch's included), ``checkpoint(frames)``
    (a greedy measure) every ``eval_every`` batches until it says stop or the collector's
    frames run out; the collector and env shut down either way. Returns training frames."""
    frames = 0
    try:
        for i, batch in enumerate(collector):
            frames += batch.numel()
            run.episodes += _episodes_in(batch)
            learn(batch, frames)
            if (i + 1) % eval_every == 0 and checkpoint(frames):
                break
    finally:
        collector.shutdown()
        env.close()
    return frames


def _train_ppo(network: nn.Module, settings, run: TeacherRun, checkpoint) -> int:
    """PPO (``ClipPPOLoss``, ``GAE``): ``envs`` lanes, ``steps`` per lane per batch,
    ``epochs`` passes of minibatches of ``minibatch`` transitions; returns training frames."""
    env = _collector_env(settings, run)
    _orthogonal(network, 0.01)
    critic = MLP(in_features=run_inputs(network), out_features=1, num_cells=list(settings.hidden),
                 activation_class=_ACTIVATIONS[settings.activation])
    _orthogonal(critic, 1.0)
    actor = ProbabilisticActor(
        TensorDictModule(network, in_keys=["observation"], out_keys=["logits"]),
        in_keys=["logits"], spec=env.action_spec,
        distribution_class=torch.distributions.Categorical, return_log_prob=True,
    )
    value = ValueOperator(critic, in_keys=["observation"])
    advantage = GAE(gamma=settings.gamma, lmbda=settings.gae_lambda, value_network=value,
                    average_gae=False)
    loss = ClipPPOLoss(actor, value, clip_epsilon=settings.clip, entropy_coeff=settings.entropy,
                       critic_coeff=settings.critic_coeff, loss_critic_type="l2",
                       normalize_advantage=True)
    optim = torch.optim.Adam(loss.parameters(), lr=settings.lr, eps=1e-5)
    per_batch = settings.envs * settings.steps
    collector = Collector(env, actor, frames_per_batch=per_batch, total_frames=settings.max_frames,
                          track_traj_ids=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(per_batch),
                                    sampler=SamplerWithoutReplacement(),
                                    batch_size=settings.minibatch)

    def learn(batch, frames: int) -> None:
        with torch.no_grad():
            advantage(batch)
        buffer.extend(batch.reshape(-1))
        for _ in range(settings.epochs):
            for _ in range(per_batch // settings.minibatch):
                parts = loss(buffer.sample())
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), settings.grad_clip)
                optim.step()

    return _drive(collector, env, run, settings.eval_every, checkpoint, learn)


def run_inputs(network: nn.Module) -> int:
    return next(m for m in network.modules() if isinstance(m, nn.Linear)).in_features


def _train_dqn(network: nn.Module, settings, run: TeacherRun, checkpoint) -> int:
    """DQN (``QValueActor``, ``EGreedyModule``, ``DQNLoss``, ``HardUpdate``) with a replay
    buffer; returns training frames."""
    env = _collector_env(settings, run)
    qnet = QValueActor(network, in_keys=["observation"], action_space="categorical")
    greedy_frames = settings.eps_frames
    explore = EGreedyModule(env.full_action_spec["action"], eps_init=settings.eps_start,
                            eps_end=settings.eps_end,
                            annealing_num_steps=max(1, greedy_frames // settings.envs))
    policy = TensorDictSequential(qnet, explore)
    loss = DQNLoss(qnet, action_space="categorical", delay_value=True,
                   loss_function=settings.loss)
    loss.make_value_estimator(gamma=settings.gamma)
    target = HardUpdate(loss, value_network_update_interval=settings.target_interval)
    optim = torch.optim.Adam(loss.parameters(), lr=settings.lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(settings.buffer_size),
                                    batch_size=settings.batch_size)
    collector = Collector(env, policy, frames_per_batch=settings.envs * settings.steps,
                          total_frames=settings.max_frames, track_traj_ids=False)
    def learn(batch, frames: int) -> None:
        buffer.extend(batch.reshape(-1))
        explore.step(batch.shape[-1])
        if frames >= settings.learning_starts:
            for _ in range(settings.updates):
                parts = loss(buffer.sample())
                optim.zero_grad()
                parts["loss"].backward()
                nn.utils.clip_grad_norm_(loss.parameters(), settings.grad_clip)
                optim.step()
                target.step()

    return _drive(collector, env, run, settings.eval_every, checkpoint, learn)


def teacher_seed(run_seed: int) -> int:
    """The base env seed of the teacher of run ``run_seed``: disjoint from the run's training,
    assessment and final calls (:class:`~gp_torchrl.algorithms.algorithm.RunContext`)."""
    from gp_torchrl.algorithms.algorithm import SEED_CALLS

    return (2 * run_seed + 1) * SEED_CALLS + SEED_CALLS // 2
