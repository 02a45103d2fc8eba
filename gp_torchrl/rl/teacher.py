"""Neural teachers for distillation (``algo=distill``): DQN, PPO or SAC agents trained with
TorchRL's own parts, saved as a state dict plus a JSON spec, loaded without unpickling code.

* ``teacher=dqn``: an MLP ``QValueActor`` with ``EGreedyModule`` exploration, a ``Collector``, a
  ``TensorDictReplayBuffer``, ``DQNLoss`` and ``HardUpdate``; the teacher's outputs are its
  Q-values.
* ``teacher=ppo``: a ``ProbabilisticActor`` over an MLP, a ``ValueOperator`` critic, ``GAE`` and
  ``ClipPPOLoss``, on a ``Collector``. On a Discrete action space a categorical head over the
  MLP's logits (the outputs: the logits); on a Box one (as TorchRL's ppo_mujoco) a ``TanhNormal``
  over the MLP's loc and a state-independent scale (``AddStateIndependentNormalScale``).
* ``teacher=sac`` (Box only, as TorchRL's sota SAC): a ``TanhNormal`` actor
  (``NormalParamExtractor`` over an MLP), twin Q critics (an MLP on ``[observation,
  action]``), ``SACLoss``, ``SoftUpdate``, a ``TensorDictReplayBuffer`` and a ``Collector``
  (uniform random actions first, optionally ``OrnsteinUhlenbeckProcessModule`` noise).
* ``teacher=file``: a teacher saved by an earlier run (``teacher.path``: its folder or its
  ``teacher.json``).

A Box teacher's outputs (``Teacher.outputs``, ``Teacher.action``, its greedy ``policy``) are its
deterministic action: the tanh of the mean scaled to the action bounds, clipped (TanhNormal's
deterministic sample). A SAC teacher also gives ``Teacher.q_value`` (the min of its twin critics).

Training is measured greedily every ``eval_every`` collector batches on ``eval_episodes``
episodes; the best weights are kept, and training stops once that measure reaches
``stop_return`` (or at ``max_frames``). The kept teacher is then measured on
``final_episodes`` fresh episodes (100 by default); a teacher below ``target_return`` stops the
run with a :class:`TeacherError` rather than being distilled. Every env frame the teacher used
(training, its measures) is recorded in its spec, so a distilled run counts them. With a
``checkpoint_dir`` the training writes a checkpoint at every measure and a killed training
resumes from it to the same teacher (``gp_torchrl.rl.teacher_train``).

Files (in the run folder): ``teacher.pt`` (the network's state dict, ``torch.load(...,
weights_only=True)``) and ``teacher.json`` (:class:`TeacherSpec`), hashed like the checkpoint:
``teacher.json`` (version 2) holds ``weights_sha256`` (the SHA-256 of ``teacher.pt``, 64 hex
digits, never empty) and ``sha256``, the SHA-256 of the canonical JSON of its other fields
(``return_mean``, ``frames``, ... count toward a run's totals: an edited one is refused). A
version 1 ``teacher.json`` (before ``sha256``) is read only when it holds exactly the fields
version 1 had (the committed teachers under ``results/``): one edited down from version 2 (a
``sha256`` key or a Box field left) is refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import torch
from omegaconf import OmegaConf
from tensordict.nn import (
    AddStateIndependentNormalScale,
    NormalParamExtractor,
    TensorDictModule,
    TensorDictSequential,
)
from torch import nn
from torchrl.modules import MLP

from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.run.config import ConfigError, Schema, defaults, from_node, key
from gp_torchrl.run.files import UnsafePath, atomic_write_bytes, read_bytes

__all__ = [
    "TEACHER_FILES",
    "TEACHER_SCHEMAS",
    "BoxActor",
    "DQNTeacherConfig",
    "EnvSpaces",
    "FileTeacherConfig",
    "PPOTeacherConfig",
    "SACTeacherConfig",
    "Teacher",
    "TeacherError",
    "TeacherProgress",
    "TeacherSpec",
    "env_spaces",
    "load_teacher",
    "save_teacher",
    "teacher_settings",
]

TEACHER_VERSION = 2
TEACHER_VERSIONS = (1, 2)  # 1: before teacher.json's own sha256
HASH_KEY = "sha256"
MAX_JSON_BYTES = 1 << 20  # a larger teacher.json is refused before it is read
MAX_WEIGHTS_BYTES = 1 << 30
MAX_DEPTH = 32  # deeper JSON nesting than a spec has is refused
TEACHER_FILES = ("teacher.pt", "teacher.json")
_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}
_BOX_FIELDS = ("box", "action_low", "action_high")  # (absent from a Discrete teacher's JSON)
_V1_FIELDS = frozenset({"kind", "env_id", "n_inputs", "n_actions", "hidden", "activation",
                        "frames", "episodes", "wall_s", "return_mean", "return_std",
                        "final_episodes", "config", "weights_sha256", "version"})
SAC_SCALE_LB = 0.1  # NormalParamExtractor's least scale (TorchRL's sota SAC)
PPO_SCALE_LB = 1e-4  # AddStateIndependentNormalScale's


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
                              low=1)
    attempts: int = key(1, "trainings, each from fresh seeds, until one reaches target_return "
                        "(every attempt's frames count)", "int", low=1, high=4)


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
class SACTeacherConfig(_TrainedTeacher):
    """``teacher=sac`` (conf/teacher/sac.yaml): Box action spaces only."""

    kind: str = key("sac", "the teacher kind", "str", choices=("sac",))
    # (TorchRL's sota SAC on Pendulum-v1 at 8 updates per 4 x 8 frames: -138 in 24k frames)
    activation: str = key("relu", "tanh or relu", "str", choices=("tanh", "relu"))
    envs: int = key(4, "collector lanes", "int", low=1)
    steps: int = key(8, "steps per lane per collector batch", "int", low=1)
    lr: float = key(0.001, "Adam learning rate", "float", low=0, low_open=True)
    gamma: float = key(0.99, "discount", "float", low=0, high=1)
    grad_clip: float = key(10.0, "gradient-norm clipping", "float", low=0, low_open=True)
    max_frames: int = key(24_000, "training budget (frames)", "int", low=1)
    eval_every: int = key(100, "collector batches between greedy measures", "int", low=1)
    eval_episodes: int = key(10, "episodes of a greedy measure", "int", low=1)
    updates: int = key(8, "gradient updates per collector batch", "int", low=1)
    batch_size: int = key(256, "transitions per update", "int", low=1)
    buffer_size: int = key(100_000, "replay buffer transitions", "int", low=1)
    learning_starts: int = key(1000, "frames of uniform random actions before the first update",
                               "int", low=0)
    loss: str = key("l2", "SACLoss loss_function: l2 or smooth_l1", "str",
                    choices=("l2", "smooth_l1"))
    tau: float = key(0.005, "SoftUpdate: target <- (1 - tau) target + tau critic", "float",
                     low=0, high=1, low_open=True)
    alpha_init: float = key(1.0, "initial entropy coefficient (learned, target entropy -A)",
                            "float", low=0, low_open=True)
    ou_sigma: float = key(0.0, "Ornstein-Uhlenbeck exploration noise added to the actor's "
                          "samples (0: none)", "float", low=0)
    ou_theta: float = key(0.15, "its mean reversion", "float", low=0, low_open=True)
    ou_frames: int = key(10_000, "its scale annealed linearly to 0 over this many frames", "int",
                         low=1)


@dataclass
class FileTeacherConfig(_TeacherBase):
    """``teacher=file teacher.path=...`` (conf/teacher/file.yaml): a saved teacher."""

    kind: str = key("file", "the teacher kind", "str", choices=("file",))
    path: str = key("???", "the folder (or teacher.json) of a saved teacher", "str")

    def check(self) -> None:
        if self.path in ("", "???"):
            raise ConfigError("teacher.path must name a saved teacher (teacher=file "
                              "teacher.path=RUN)")


@dataclass
class AutoTeacherConfig(Schema):
    """``teacher=auto``, algo=distill's default (conf/teacher/auto.yaml): an env with a
    ``conf/teacher/tuned/auto_<env>.yaml`` gets the teacher kind and settings that file names
    (the one that works there: DQN on MountainCar, say); any other env, the schema's defaults of
    :func:`default_kind` (:func:`concrete_teacher`)."""

    section: ClassVar[str] = "teacher"
    hint: ClassVar[str] = ("teacher=auto here is the schema's defaults of sac (Box actions) or "
                           "ppo: to change a setting, name the kind (teacher=sac teacher.lr=...)")
    kind: str = key("auto", "the teacher kind", "str", choices=("auto",))


TEACHER_SCHEMAS = {"ppo": PPOTeacherConfig, "dqn": DQNTeacherConfig, "sac": SACTeacherConfig,
                   "file": FileTeacherConfig, "auto": AutoTeacherConfig}
TRAINED_KINDS = ("dqn", "ppo", "sac")


def default_kind(box: bool) -> str:
    """The teacher kind of ``teacher=auto`` for an env with no teacher file of its own: SAC for
    Box actions (PPO is weak on Pendulum-like tasks), PPO for discrete ones."""
    return "sac" if box else "ppo"


def concrete_teacher(node, box: bool):
    """``node`` itself, or for ``kind: auto`` the schema's defaults of :func:`default_kind` (an
    OmegaConf node, as the composed ``teacher`` node is)."""
    if node is None or node.get("kind") != "auto":
        return node
    return OmegaConf.create(defaults(TEACHER_SCHEMAS[default_kind(box)]))


def teacher_settings(node) -> _TrainedTeacher | FileTeacherConfig:
    """The ``teacher`` node (a dict or an OmegaConf node) checked against the schema of its
    ``kind`` (:class:`~gp_torchrl.run.config.ConfigError`, one line)."""
    kind = node.get("kind") if hasattr(node, "get") else None
    if kind not in TEACHER_SCHEMAS:
        raise ConfigError(f"teacher.kind must be one of {sorted(TEACHER_SCHEMAS)}, got {kind!r}")
    return from_node(TEACHER_SCHEMAS[kind], node, "teacher")


# --- the spec and the networks --------------------------------------------------------------------
@dataclass
class TeacherSpec:
    """What ``teacher.json`` holds: enough to rebuild the network, and the teacher's record."""

    kind: str  # "dqn" (outputs: Q-values), "ppo" (logits; Box: actions) or "sac" (Box: actions)
    env_id: str
    n_inputs: int
    n_actions: int  # Discrete: the actions; Box: the action's dimension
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
    box: bool = False  # a Box action space (then its bounds, one per action dimension)
    action_low: list[float] | None = None
    action_high: list[float] | None = None

    @property
    def outputs(self) -> str:
        return "action" if self.box else "q" if self.kind == "dqn" else "logits"


def make_mlp(n_in: int, n_out: int, hidden, activation: str) -> MLP:
    return MLP(in_features=n_in, out_features=n_out, num_cells=list(hidden),
               activation_class=_ACTIVATIONS[activation])


class BoxActor(nn.Module):
    """A Box teacher's networks. ``body``: an MLP from observations to the TanhNormal's loc (PPO,
    with ``scale`` an ``AddStateIndependentNormalScale``) or to loc and scale parameters (SAC,
    ``NormalParamExtractor``); SAC's ``critics``: two MLPs on ``[observation, action]``.
    ``forward``: the deterministic action ``[*, A]``, the tanh of loc scaled to the bounds and
    clipped (TanhNormal's ``deterministic_sample``)."""

    def __init__(self, spec: TeacherSpec):
        super().__init__()
        a = spec.n_actions
        self.n_actions = a
        self.body = make_mlp(spec.n_inputs, a if spec.kind == "ppo" else 2 * a, spec.hidden,
                             spec.activation)
        self.scale = AddStateIndependentNormalScale(a, scale_lb=PPO_SCALE_LB) \
            if spec.kind == "ppo" else NormalParamExtractor(scale_lb=SAC_SCALE_LB)
        if spec.kind == "sac":
            self.critics = nn.ModuleList(make_mlp(spec.n_inputs + a, 1, spec.hidden,
                                                  spec.activation) for _ in range(2))
        low = torch.tensor(spec.action_low, dtype=torch.float32)
        high = torch.tensor(spec.action_high, dtype=torch.float32)
        self.register_buffer("low", low, persistent=False)
        self.register_buffer("high", high, persistent=False)

    def distribution_params(self, observation: torch.Tensor):
        """(loc, scale) of the TanhNormal (before its tanh and scaling)."""
        return self.scale(self.body(observation))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        loc = self.body(observation)[..., : self.n_actions]
        mid, half = (self.high + self.low) / 2, (self.high - self.low) / 2
        return torch.clamp(mid + half * torch.tanh(loc), self.low, self.high)

    def q_value(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[*]``: the min of the twin critics' Q(observation, action)."""
        both = torch.cat([observation, action], dim=-1)
        return torch.minimum(self.critics[0](both), self.critics[1](both))[..., 0]


def make_network(spec: TeacherSpec) -> nn.Module:
    """The teacher's network: Discrete, an MLP ``[*batch, n_inputs] -> [*batch, n_actions]``;
    Box, a :class:`BoxActor` (its forward: the deterministic action)."""
    if spec.box:
        return BoxActor(spec)
    return make_mlp(spec.n_inputs, spec.n_actions, spec.hidden, spec.activation)


class Teacher:
    """A trained teacher: its network (``outputs(obs)``: Q-values, logits, or for a Box teacher
    its deterministic actions) and its spec."""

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

    def action(self, observation: torch.Tensor) -> torch.Tensor:
        """The greedy action: Box, ``[*batch, A]`` (within the bounds); Discrete, ``[*batch]``
        (the argmax of the outputs, int64)."""
        out = self.outputs(observation)
        return out if self.spec.box else out.argmax(-1)

    @torch.no_grad()
    def q_value(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[*batch]``: Q(observation, action). SAC: the min of its twin critics (``action``
        ``[*batch, A]``); DQN: its Q-value of the action index ``[*batch]``."""
        if self.spec.kind == "sac":
            return self.network.q_value(observation, action.to(observation.dtype))
        if self.spec.kind == "dqn":
            return self.outputs(observation).gather(-1, action.long()[..., None])[..., 0]
        raise TeacherError(f"a {self.spec.kind} teacher has no Q-values (sac or dqn have)")

    @torch.no_grad()
    def action_gap(self, observation: torch.Tensor, low, high, points: int = 11) -> torch.Tensor:
        """``[B]`` for ``[B, n]`` observations (a Box teacher with a critic: SAC): how much the
        action matters in each state, the spread (max - min) of Q(s, a) over ``points`` evenly
        spaced values of each action dimension in turn from ``low`` to ``high``, the others at
        the teacher's action (and the teacher's action itself): the continuous form of
        VIPER's Q-gap (``algo.fit.weight: gap``)."""
        if self.spec.kind != "sac":
            raise TeacherError(f"a {self.spec.kind} teacher has no critic of actions: the "
                               "action gap needs teacher=sac")
        flat = observation.reshape(-1, self.spec.n_inputs)
        a = self.spec.n_actions
        grid = torch.stack([torch.linspace(float(lo), float(hi), points)
                            for lo, hi in zip(low, high, strict=True)])  # [A, P]
        along = torch.eye(a, dtype=torch.bool)[:, None, :]  # [A, 1, A]: dimension d varies
        chunks = []
        for chunk in flat.split(4096):
            action = self.network(chunk)  # [B, A]
            probes = torch.where(along, grid[:, :, None], action[:, None, None, :])  # [B,A,P,A]
            probes = torch.cat([action[:, None], probes.reshape(len(chunk), a * points, a)], 1)
            values = self.q_value(chunk[:, None].expand(-1, probes.shape[1], -1), probes)
            chunks.append(values.max(-1).values - values.min(-1).values)
        return torch.cat(chunks) if chunks else flat.new_zeros(0)

    def policy(self) -> TensorDictSequential | TensorDictModule:
        """A greedy actor reading ``"observation"``: Discrete, the argmax of the outputs
        (``[K, N, n]``, :func:`~gp_torchrl.rl.actors.make_policy_actor`); Box, the
        deterministic action written to ``"action"``."""
        if self.spec.box:
            return TensorDictModule(self.network, in_keys=["observation"], out_keys=["action"])
        return make_policy_actor(self.network)


# --- files ----------------------------------------------------------------------------------------
def _state_bytes(network: nn.Module) -> bytes:
    buffer = io.BytesIO()
    torch.save({k: v.detach().clone() for k, v in network.state_dict().items()}, buffer)
    return buffer.getvalue()


def content_hash(raw: dict) -> str:
    """SHA-256 of the canonical JSON (keys sorted, no spaces) of every field of a
    ``teacher.json`` but its ``sha256``."""
    fields = {k: v for k, v in raw.items() if k != HASH_KEY}
    return hashlib.sha256(json.dumps(fields, sort_keys=True, separators=(",", ":"),
                                     allow_nan=False, ensure_ascii=True).encode()).hexdigest()


def spec_json(spec: TeacherSpec) -> bytes:
    """``teacher.json``'s bytes (a Discrete teacher's without the Box fields: as before them;
    version 2 with its content hash, version 1 as it was written)."""
    raw = dataclasses.asdict(spec)
    if not spec.box:
        for name in _BOX_FIELDS:
            raw.pop(name)
    if spec.version != 1:
        raw[HASH_KEY] = content_hash(raw)
    return json.dumps(raw, indent=1, allow_nan=False).encode()


def save_teacher(folder: str | Path, teacher: Teacher) -> None:
    """``teacher.pt`` (state dict) then ``teacher.json`` (spec, with the weights' sha256 and
    its own, version 2) in ``folder``, each written atomically (the JSON last: a folder with it
    holds both)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = _state_bytes(teacher.network)
    teacher.spec.weights_sha256 = hashlib.sha256(data).hexdigest()
    teacher.spec.version = TEACHER_VERSION
    atomic_write_bytes(folder / "teacher.pt", data)
    atomic_write_bytes(folder / "teacher.json", spec_json(teacher.spec))


def _teacher_json(path: Path) -> Path:
    """The spec of the teacher at ``path``: the folder's ``teacher.json``, the JSON itself, or
    (a path to the weights, ``teacher.pt``) the JSON beside them."""
    if path.is_dir():
        return path / "teacher.json"
    return path.with_name("teacher.json") if path.name == "teacher.pt" else path


def _is_int(value: Any, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _bounds_ok(spec: TeacherSpec) -> bool:
    if not spec.box:
        return spec.action_low is None and spec.action_high is None
    low, high = spec.action_low, spec.action_high
    return (isinstance(low, list) and isinstance(high, list)
            and len(low) == len(high) == spec.n_actions
            and all(_is_number(v) for v in [*low, *high])
            and all(lo < hi for lo, hi in zip(low, high, strict=True)))


def _is_sha256(value: Any) -> bool:
    return (isinstance(value, str) and len(value) == 64
            and all(c in "0123456789abcdef" for c in value))


def _spec_checks(spec: TeacherSpec) -> list[tuple[bool, str]]:
    sizes = isinstance(spec.hidden, list) and all(
        _is_int(v, 1) for v in [spec.n_inputs, spec.n_actions, *spec.hidden])
    return [
        (_is_int(spec.version, 1) and spec.version in TEACHER_VERSIONS,
         f"version {str(spec.version)[:20]!r}, expected one of {list(TEACHER_VERSIONS)}"),
        (isinstance(spec.kind, str) and spec.kind in TRAINED_KINDS,
         f"kind {str(spec.kind)[:20]!r} (dqn, ppo or sac)"),
        (isinstance(spec.env_id, str), f"env_id {spec.env_id!r}"),
        (isinstance(spec.activation, str) and spec.activation in _ACTIVATIONS,
         f"activation {spec.activation!r}"),
        (sizes, "sizes must be integers >= 1"),
        (_is_int(spec.frames, 0), f"frames {spec.frames!r}"),
        (_is_int(spec.episodes, 0), f"episodes {spec.episodes!r}"),
        (_is_int(spec.final_episodes, 0), f"final_episodes {spec.final_episodes!r}"),
        (_is_number(spec.wall_s), f"wall_s {spec.wall_s!r}"),
        (all(v is None or _is_number(v) for v in (spec.return_mean, spec.return_std)),
         "return_mean and return_std must be numbers or null"),
        (isinstance(spec.config, dict), "config must be a JSON object"),
        (_is_sha256(spec.weights_sha256), "weights_sha256 must be the 64 hex digits of "
         "teacher.pt's SHA-256 (empty: refused, the weights would go unchecked)"),
        (isinstance(spec.box, bool), f"box {spec.box!r} (true or false)"),
        (spec.box or spec.kind != "sac", "a sac teacher needs a Box action space (box: true)"),
        (not isinstance(spec.box, bool) or _bounds_ok(spec),
         "action_low and action_high must be n_actions finite numbers, low < high, for a Box "
         "teacher (null otherwise)"),
    ]


def _depth(value: Any, limit: int) -> int:
    """Nesting depth of ``value``, counted up to ``limit + 1`` at most (no recursion)."""
    stack, deepest = [(value, 1)], 0
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            deepest = max(deepest, depth)
            if deepest > limit:
                return deepest
            stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict)
                                                  else node))
    return deepest


def _no_constant(token: str):
    raise ValueError(f"holds {token}, which is not JSON")


def _parse_spec(text: str | bytes, where: Path) -> TeacherSpec:
    """A ``teacher.json``'s spec, every field checked, then its content hash (version 2; a
    version 1 file: exactly version 1's fields); TeacherError (one line) for anything else."""
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        raw = json.loads(text, parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise TeacherError(f"{where} is not a teacher spec (not UTF-8 text)") from None
    except RecursionError:
        raise TeacherError(f"{where} is nested deeper than {MAX_DEPTH} levels") from None
    except ValueError as error:
        raise TeacherError(f"{where} is not JSON ({' '.join(str(error).split())[:160]})"
                           ) from None
    if not isinstance(raw, dict):
        raise TeacherError(f"{where} is not a teacher spec (a JSON object)")
    if _depth(raw, MAX_DEPTH) > MAX_DEPTH:
        raise TeacherError(f"{where} is nested deeper than {MAX_DEPTH} levels")
    names = {f.name: f for f in dataclasses.fields(TeacherSpec)}
    unknown = sorted(str(k)[:40] for k in set(raw) - set(names) - {HASH_KEY})
    missing = sorted(n for n, f in names.items() if n not in raw and
                     f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    if unknown or missing:
        raise TeacherError(f"{where} is not a teacher spec (unknown keys {unknown}, missing "
                           f"{missing})")
    spec = TeacherSpec(**{k: v for k, v in raw.items() if k != HASH_KEY})  # (the file's hash)
    for ok, why in _spec_checks(spec):
        if not ok:
            raise TeacherError(f"{where}: {why}")
    if spec.version == 1:
        if set(raw) != _V1_FIELDS:
            extra, lacking = sorted(set(raw) - _V1_FIELDS), sorted(_V1_FIELDS - set(raw))
            raise TeacherError(f"{where}: version 1 but not version 1's fields (extra {extra}, "
                               f"missing {lacking}): a version 2 file edited to skip its hash?")
    elif not (_is_sha256(raw.get(HASH_KEY)) and raw[HASH_KEY] == content_hash(raw)):
        raise TeacherError(f"{where}: its content does not match its sha256 (the file was "
                           f"changed or corrupted after it was written)")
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
    try:  # (never through a link: run/files.read_bytes)
        spec = _parse_spec(read_bytes(json_path, limit=MAX_JSON_BYTES), json_path)
        data = read_bytes(weights_path, limit=MAX_WEIGHTS_BYTES)
    except UnsafePath as error:
        raise TeacherError(str(error)) from None
    except OSError as error:
        raise TeacherError(f"{json_path.parent}: cannot read the teacher ({error.strerror})"
                           ) from None
    for name, want, have in (("env", env_id, spec.env_id), ("inputs", n_inputs, spec.n_inputs),
                             ("actions", n_actions, spec.n_actions)):
        if want is not None and want != have:
            raise TeacherError(f"{json_path}: a teacher for {name} {have!r}, this run needs "
                               f"{want!r}")
    if hashlib.sha256(data).hexdigest() != spec.weights_sha256:
        raise TeacherError(f"{weights_path} does not match {json_path.name} (sha256 differs: "
                           f"truncated or replaced)")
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


# --- the env's spaces, training -------------------------------------------------------------------
@dataclass(frozen=True)
class EnvSpaces:
    """An env's observation features and actions (Box: the action's dimension and bounds)."""

    n_inputs: int
    n_actions: int
    box: bool
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None


def env_spaces(env_id: str) -> EnvSpaces:
    """The spaces of a Gymnasium id: a flat Box observation and a Discrete (starting at 0) or a
    flat, bounded Box action space; a :class:`~gp_torchrl.run.config.ConfigError` otherwise."""
    import gymnasium as gym
    import numpy as np

    try:
        env = gym.make(env_id)
    except Exception as error:  # gymnasium raises several kinds for unknown ids
        raise ConfigError(f"unknown environment {env_id!r}: {error}".splitlines()[0]) from None
    try:
        obs, act = env.observation_space, env.action_space
        if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
            raise ConfigError(f"{env_id} has the observation space {obs}; a flat Box is needed")
        if isinstance(act, gym.spaces.Discrete) and int(act.start) == 0:
            return EnvSpaces(int(obs.shape[0]), int(act.n), False)
        if isinstance(act, gym.spaces.Box) and len(act.shape) == 1 and bool(
                np.isfinite(act.low).all() and np.isfinite(act.high).all()):
            return EnvSpaces(int(obs.shape[0]), int(act.shape[0]), True,
                             tuple(float(v) for v in act.low), tuple(float(v) for v in act.high))
        raise ConfigError(f"{env_id} has the action space {act}; a teacher needs a Discrete one "
                          f"or a flat bounded Box")
    finally:
        env.close()


@dataclass(frozen=True)
class TeacherProgress:
    """What a ``progress`` callback of :func:`train_teacher` gets after each greedy measure."""

    frames: int  # training frames so far
    max_frames: int
    returns: tuple[float, ...]  # this measure's episode returns
    last_return: float  # their mean
    best_return: float  # the best mean so far (its weights are kept)


# what a teacher that missed its target may try instead: (kind, Box actions) -> the other kind
_OTHER_KIND = {
    ("ppo", False): "teacher=dqn, which solves sparse-reward tasks such as MountainCar-v0 "
                    "where PPO rarely does",
    ("dqn", False): "teacher=ppo, where the reward is dense (CartPole-v1, LunarLander-v3)",
    ("ppo", True): "teacher=sac, stronger than PPO on Pendulum-v1 and MountainCarContinuous-v0",
    ("sac", True): "teacher=ppo",
}


def below_target(spec: TeacherSpec, target_return: float | None) -> bool:
    """Whether a teacher's measured return misses ``target_return`` (None: no target)."""
    return target_return is not None and (spec.return_mean is None
                                          or not spec.return_mean >= target_return)


def check_target(teacher: Teacher, target_return: float | None, where: str,
                 attempts: int = 1) -> None:
    """A :class:`TeacherError` when the teacher's measured return is below ``target_return``
    (``attempts``: the trainings it was the last of)."""
    spec = teacher.spec
    if below_target(spec, target_return):
        tries = f" (the last of {attempts} attempts)" if attempts > 1 else ""
        raise TeacherError(
            f"the {spec.kind} teacher in {where}{tries} scored {spec.return_mean} on "
            f"{spec.final_episodes} fresh episodes, below teacher.target_return={target_return}: "
            f"not distilled (train longer: teacher.max_frames; or train again from other seeds: "
            f"teacher.attempts; or {_OTHER_KIND[spec.kind, spec.box]}; or lower the target)")


def teacher_seed(run_seed: int) -> int:
    """The base env seed of the teacher of run ``run_seed``: disjoint from the run's training,
    assessment and final calls (:class:`~gp_torchrl.algorithms.algorithm.RunContext`)."""
    from gp_torchrl.rl.env_config import SEED_CALLS

    return (2 * run_seed + 1) * SEED_CALLS + SEED_CALLS // 2
