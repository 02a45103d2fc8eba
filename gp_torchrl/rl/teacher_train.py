"""Training the teachers of :mod:`gp_torchrl.rl.teacher` with TorchRL's parts, in segments of
``eval_every`` collector batches, with checkpoints that resume a killed training exactly.

Each segment builds its collector env afresh, seeded from the teacher's own seed stream
(:class:`TeacherRun`), runs ``eval_every`` collector batches on a new ``Collector``, then the
greedy measure. So the state carried from one segment to the next is all in tensors: the
networks, optimizers, losses (their target networks), exploration modules, the replay buffer,
the target updater's counter, torch's generator, the counters and the best weights; and that is
what a checkpoint holds (``teacher-checkpoint.json``, strict JSON with the sha256 of
``teacher-checkpoint-<batches>.pt``, tensors only, loaded with ``weights_only=True``). A training
resumed from the checkpoint of a segment runs the very segments an uninterrupted one runs.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import InteractionType, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.modules import (
    EGreedyModule,
    OrnsteinUhlenbeckProcessModule,
    ProbabilisticActor,
    QValueActor,
    TanhNormal,
    ValueOperator,
)
from torchrl.objectives import ClipPPOLoss, DQNLoss, HardUpdate, SACLoss, SoftUpdate
from torchrl.objectives.value import GAE

from gp_torchrl.rl.env_config import SEED_CALLS
from gp_torchrl.rl.teacher import (
    Teacher,
    TeacherError,
    TeacherProgress,
    TeacherSpec,
    below_target,
    env_spaces,
    make_mlp,
    make_network,
    teacher_settings,
)
from gp_torchrl.rl.teacher_lanes import TeacherRun, check_shards
from gp_torchrl.run.files import UnsafePath, atomic_write_bytes, read_bytes

CHECKPOINT_VERSION = 1
CHECKPOINT_JSON = "teacher-checkpoint.json"
ATTEMPTS_JSON = "teacher-attempts.json"
ATTEMPT_STRIDE = SEED_CALLS // 8  # attempt a's env seeds from seed + a * stride (the teacher's
# share of a run seed's calls is SEED_CALLS / 2: 4 attempts at most)
ATTEMPT_KEYS = ("seed", "return_mean", "frames", "episodes", "wall_s")


def _orthogonal(mlp: nn.Module, last_gain: float) -> None:
    linears = [m for m in mlp.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, gain=last_gain if i == len(linears) - 1 else math.sqrt(2))
        nn.init.zeros_(layer.bias)


# --- the trainers (TorchRL parts) -----------------------------------------------------------------
@dataclass
class Parts:
    """One kind's training: the collector ``policy`` and ``learn(batch, frames)`` on each
    collector batch (``frames``: the training frames so far, this batch's included); what
    carries over from one segment to the next (``modules``, ``optimizers``, ``buffer``,
    ``counters``: name -> (object, attribute)); ``finish()`` brings ``network`` up to date (the
    SAC critics' weights) before it is measured or saved."""

    network: nn.Module
    policy: nn.Module
    learn: Callable
    per_batch: int
    modules: dict = field(default_factory=dict)
    optimizers: dict = field(default_factory=dict)
    buffer: TensorDictReplayBuffer | None = None
    counters: dict = field(default_factory=dict)
    random_frames: int = 0  # uniform random actions for the first frames (Collector's)
    wrap_env: Callable | None = None
    finish: Callable = lambda: None


def _ppo_actor(network: nn.Module, spec, box: bool, low=None, high=None):
    if not box:
        return ProbabilisticActor(
            TensorDictModule(network, in_keys=["observation"], out_keys=["logits"]),
            in_keys=["logits"], spec=spec, distribution_class=torch.distributions.Categorical,
            return_log_prob=True)
    return ProbabilisticActor(
        TensorDictModule(nn.Sequential(network.body, network.scale), in_keys=["observation"],
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": low, "high": high},
        default_interaction_type=InteractionType.RANDOM, return_log_prob=True)


def _ppo(network: nn.Module, settings, run: TeacherRun) -> Parts:
    """PPO (``ClipPPOLoss``, ``GAE``): ``envs`` lanes, ``steps`` per lane per batch,
    ``epochs`` passes of minibatches of ``minibatch`` transitions (a new buffer per batch)."""
    env = run.lanes(settings.envs, None)
    spec = env.action_spec_unbatched if run.box else env.action_spec
    env.close()
    _orthogonal(network.body if run.box else network, 0.01)
    n_inputs = next(m for m in network.modules() if isinstance(m, nn.Linear)).in_features
    critic = make_mlp(n_inputs, 1, settings.hidden, settings.activation)
    _orthogonal(critic, 1.0)
    actor = _ppo_actor(network, spec, run.box, *((network.low, network.high) if run.box else ()))
    value = ValueOperator(critic, in_keys=["observation"])
    advantage = GAE(gamma=settings.gamma, lmbda=settings.gae_lambda, value_network=value,
                    average_gae=False)
    loss = ClipPPOLoss(actor, value, clip_epsilon=settings.clip, entropy_coeff=settings.entropy,
                       critic_coeff=settings.critic_coeff, loss_critic_type="l2",
                       normalize_advantage=True)
    optim = torch.optim.Adam(loss.parameters(), lr=settings.lr, eps=1e-5)
    per_batch = settings.envs * settings.steps

    def learn(batch, frames: int) -> None:
        with torch.no_grad():
            advantage(batch)
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(per_batch),
                                        sampler=SamplerWithoutReplacement(),
                                        batch_size=settings.minibatch)
        with _quiet_torchrl():  # (its INFO line per new storage would split the progress bar)
            buffer.extend(batch.reshape(-1))
        for _ in range(settings.epochs):
            for _ in range(per_batch // settings.minibatch):
                parts = loss(buffer.sample())
                total = parts["loss_objective"] + parts["loss_critic"] + parts["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss.parameters(), settings.grad_clip)
                optim.step()

    return Parts(network, actor, learn, per_batch, modules={"loss": loss},
                 optimizers={"adam": optim})


@contextlib.contextmanager
def _quiet_torchrl():
    """torchrl's logger at WARNING for the block (then as it was)."""
    log = logging.getLogger("torchrl")
    level = log.level
    log.setLevel(logging.WARNING)
    try:
        yield
    finally:
        log.setLevel(level)


def _dqn(network: nn.Module, settings, run: TeacherRun) -> Parts:
    """DQN (``QValueActor``, ``EGreedyModule``, ``DQNLoss``, ``HardUpdate``) with a replay
    buffer."""
    if run.box:
        raise TeacherError(f"teacher=dqn needs a Discrete action space; {run.env_id}'s is a "
                           f"Box (teacher=sac or ppo)")
    env = run.lanes(settings.envs, None)
    action_spec = env.full_action_spec["action"]
    env.close()
    qnet = QValueActor(network, in_keys=["observation"], action_space="categorical")
    explore = EGreedyModule(action_spec, eps_init=settings.eps_start, eps_end=settings.eps_end,
                            annealing_num_steps=max(1, settings.eps_frames // settings.envs))
    loss = DQNLoss(qnet, action_space="categorical", delay_value=True,
                   loss_function=settings.loss)
    loss.make_value_estimator(gamma=settings.gamma)
    target = HardUpdate(loss, value_network_update_interval=settings.target_interval)
    optim = torch.optim.Adam(loss.parameters(), lr=settings.lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(settings.buffer_size),
                                    batch_size=settings.batch_size)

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

    return Parts(network, TensorDictSequential(qnet, explore), learn,
                 settings.envs * settings.steps, modules={"loss": loss, "explore": explore},
                 optimizers={"adam": optim}, buffer=buffer,
                 counters={"target": (target, "counter")})


def _sac(network: nn.Module, settings, run: TeacherRun) -> Parts:
    """SAC (TorchRL's sota-implementations/sac): ``SACLoss`` with a TanhNormal actor and twin Q
    critics, ``SoftUpdate``, a replay buffer; uniform random actions for the first
    ``learning_starts`` frames, then the actor's samples (plus OU noise when ``ou_sigma``)."""
    if not run.box:
        raise TeacherError(f"teacher=sac needs a Box action space; {run.env_id}'s is Discrete "
                           f"(teacher=dqn or ppo)")
    env = run.lanes(settings.envs, None)
    spec = env.action_spec_unbatched
    env.close()
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(network.body, network.scale), in_keys=["observation"],
                         out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": network.low, "high": network.high},
        default_interaction_type=InteractionType.RANDOM, return_log_prob=False)
    n_in = network.critics[0][0].in_features
    qvalue = ValueOperator(make_mlp(n_in, 1, settings.hidden, settings.activation),
                           in_keys=["observation", "action"])
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function=settings.loss,
                   alpha_init=settings.alpha_init, action_spec=spec, delay_qvalue=True)
    loss.make_value_estimator(gamma=settings.gamma)
    target = SoftUpdate(loss, tau=settings.tau)
    optim = torch.optim.Adam(loss.parameters(), lr=settings.lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(settings.buffer_size),
                                    batch_size=settings.batch_size)
    modules, policy, wrap = {"loss": loss}, actor, None
    if settings.ou_sigma > 0:
        noise = OrnsteinUhlenbeckProcessModule(
            spec, eps_init=1.0, eps_end=0.0, annealing_num_steps=settings.ou_frames,
            theta=settings.ou_theta, sigma=settings.ou_sigma)
        modules["noise"], policy = noise, TensorDictSequential(actor, noise)

        def wrap(env):
            return TransformedEnv(env, InitTracker(), auto_unwrap=True)

    def learn(batch, frames: int) -> None:
        buffer.extend(batch.reshape(-1))
        if "noise" in modules:
            modules["noise"].step(batch.numel())
        if frames < settings.learning_starts:
            return
        for _ in range(settings.updates):
            parts = loss(buffer.sample())
            optim.zero_grad()
            (parts["loss_actor"] + parts["loss_qvalue"] + parts["loss_alpha"]).backward()
            nn.utils.clip_grad_norm_(loss.parameters(), settings.grad_clip)
            optim.step()
            target.step()

    def finish() -> None:  # the trained twin critics into the teacher's network
        params = loss.qvalue_network_params
        for i, critic in enumerate(network.critics):
            critic.load_state_dict({".".join(k[1:]): v[i].detach().clone()
                                    for k, v in params.items(True, True)})

    return Parts(network, policy, learn, settings.envs * settings.steps, modules=modules,
                 optimizers={"adam": optim}, buffer=buffer, random_frames=settings.learning_starts,
                 wrap_env=wrap, finish=finish)


TRAINERS = {"ppo": _ppo, "dqn": _dqn, "sac": _sac}


# --- checkpoints ----------------------------------------------------------------------------------
@dataclass
class _Record:
    """A training's counters and its best measure (its weights: ``best_state``)."""

    frames: int = 0  # training frames
    batches: int = 0
    stopped: bool = False
    best_return: float = -math.inf
    last_return: float | None = None
    best_state: dict | None = None
    wall_s: float = 0.0  # of the sessions before this one

    def meta(self) -> dict:
        return {"frames": self.frames, "batches": self.batches, "stopped": self.stopped,
                "best_return": None if self.best_state is None else self.best_return,
                "last_return": self.last_return, "wall_s": self.wall_s}


def buffer_state(buffer: TensorDictReplayBuffer, capacity: int) -> dict:
    """A replay buffer's state dict (tensors and ints: ``weights_only`` loading), its rows not
    yet written zeroed: its storage of ``capacity`` rows is allocated uninitialised, and those
    bytes would differ from run to run (the teacher's checkpoint, distill's DAgger dataset)."""
    filled = len(buffer)

    def zero_unwritten(node):
        if isinstance(node, dict):
            copy = type(node)((key, zero_unwritten(value)) for key, value in node.items())
            if hasattr(node, "_metadata"):  # (a TensorDict's state dict keeps its shape there)
                copy._metadata = node._metadata
            return copy
        if isinstance(node, torch.Tensor) and node.dim() > 0 and len(node) == capacity \
                and filled < capacity:
            node = node.clone()
            node[filled:] = 0
        return node

    return zero_unwritten(buffer.state_dict())


def _tensors(parts: Parts, rec: _Record) -> dict:
    state = {"network": parts.network.state_dict(),
             "modules": {name: m.state_dict() for name, m in parts.modules.items()},
             "optimizers": {name: o.state_dict() for name, o in parts.optimizers.items()},
             "rng": torch.get_rng_state()}
    if parts.buffer is not None:
        state["buffer"] = buffer_state(parts.buffer, parts.buffer._storage.max_size)
    if rec.best_state is not None:
        state["best"] = rec.best_state
    return state


def _meta_ok(meta: dict, parts: Parts) -> bool:
    def is_int(value):
        return isinstance(value, int) and not isinstance(value, bool) and value >= 0

    def is_number(value):
        return value is None or (isinstance(value, int | float) and not isinstance(value, bool)
                                 and math.isfinite(value))

    run, counters = meta.get("run"), meta.get("counters")
    return (all(is_int(meta.get(k)) for k in ("frames", "batches"))
            and isinstance(meta.get("stopped"), bool)
            and all(is_number(meta.get(k)) for k in ("best_return", "last_return", "wall_s"))
            and meta.get("wall_s") is not None
            and isinstance(run, dict) and all(is_int(run.get(k)) for k in
                                              ("calls", "frames", "episodes"))
            and isinstance(counters, dict) and set(counters) == set(parts.counters)
            and all(is_int(v) for v in counters.values()))


class CheckpointStore:
    """``teacher-checkpoint.json`` (strict JSON: what the training is, its counters, the name and
    sha256 of its tensors) and ``teacher-checkpoint-<batches>.pt`` (``torch.save`` of tensors
    and plain values, read with ``weights_only=True``) in ``folder``. The tensors are written
    first, then the JSON, each atomically; the older tensors file goes last: a kill at any
    moment leaves a whole checkpoint."""

    def __init__(self, folder: str | Path, identity: dict):
        self.folder = Path(folder)
        self.identity = json.loads(json.dumps(identity))  # (as it reads back)

    def load(self, parts: Parts) -> tuple[dict, dict] | None:
        path = self.folder / CHECKPOINT_JSON
        if not path.exists():
            return None
        try:
            meta = json.loads(read_bytes(path).decode())  # (never through a link)
        except UnsafePath as error:
            raise TeacherError(str(error)) from None
        except (ValueError, UnicodeDecodeError) as error:
            raise TeacherError(f"{path} is not JSON ({str(error)[:100]}): delete it to start "
                               f"the teacher afresh") from None
        if not isinstance(meta, dict) or meta.get("version") != CHECKPOINT_VERSION:
            raise TeacherError(f"{path} is not a teacher checkpoint of version "
                               f"{CHECKPOINT_VERSION}")
        if meta.get("identity") != self.identity:
            raise TeacherError(f"{path} is the checkpoint of another teacher training (other "
                               f"config, env or seed): use another folder or delete it")
        name = meta.get("weights")
        if not (isinstance(name, str) and name.startswith("teacher-checkpoint-")
                and name.endswith(".pt") and "/" not in name and _meta_ok(meta, parts)):
            raise TeacherError(f"{path} is not a teacher checkpoint (bad fields)")
        weights = self.folder / name
        try:
            data = read_bytes(weights) if weights.is_file() else b""
        except UnsafePath as error:
            raise TeacherError(str(error)) from None
        if hashlib.sha256(data).hexdigest() != meta.get("weights_sha256"):
            raise TeacherError(f"{weights} does not match {CHECKPOINT_JSON} (missing, or sha256 "
                               f"differs: truncated or replaced): delete the checkpoint")
        try:
            state = torch.load(io.BytesIO(data), weights_only=True)
        except Exception as error:  # torch raises several kinds for a bad file
            raise TeacherError(f"{weights} is not readable "
                               f"({str(error).splitlines()[0][:200]})") from None
        return meta, state

    def save(self, parts: Parts, run: TeacherRun, rec: _Record) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()
        torch.save(_tensors(parts, rec), buffer)
        data = buffer.getvalue()
        name = f"teacher-checkpoint-{rec.batches}.pt"
        atomic_write_bytes(self.folder / name, data)
        meta = {"version": CHECKPOINT_VERSION, "identity": self.identity, **rec.meta(),
                "run": run.state(),
                "counters": {k: int(getattr(obj, attr)) for k, (obj, attr) in
                             parts.counters.items()},
                "weights": name, "weights_sha256": hashlib.sha256(data).hexdigest()}
        atomic_write_bytes(self.folder / CHECKPOINT_JSON,
                           json.dumps(meta, indent=1, allow_nan=False).encode())
        for old in self.folder.glob("teacher-checkpoint-*.pt"):
            if old.name != name:
                old.unlink()

    def clear(self) -> None:
        """Remove the checkpoint (its JSON first)."""
        (self.folder / CHECKPOINT_JSON).unlink(missing_ok=True)
        for old in self.folder.glob("teacher-checkpoint-*.pt"):
            old.unlink()


def _resume(parts: Parts, run: TeacherRun, rec: _Record, meta: dict, state: dict) -> None:
    """Everything a checkpoint holds put back; torch's generator last (the modules are built)."""
    try:
        for name, module in parts.modules.items():
            module.load_state_dict(state["modules"][name])
        parts.network.load_state_dict(state["network"])
        for name, optimizer in parts.optimizers.items():
            optimizer.load_state_dict(state["optimizers"][name])
        if parts.buffer is not None:
            parts.buffer.load_state_dict(state["buffer"])
        rec.best_state = state.get("best")
        rng = state["rng"]
    except (KeyError, RuntimeError, TypeError, ValueError) as error:
        raise TeacherError(f"the teacher checkpoint does not fit this training "
                           f"({str(error).splitlines()[0][:200]})") from None
    run.load(meta["run"])
    for name, (obj, attr) in parts.counters.items():
        setattr(obj, attr, meta["counters"][name])
    rec.frames, rec.batches, rec.stopped = meta["frames"], meta["batches"], meta["stopped"]
    rec.last_return, rec.wall_s = meta["last_return"], meta["wall_s"]
    rec.best_return = -math.inf if meta["best_return"] is None else meta["best_return"]
    torch.set_rng_state(rng)


# --- the loop -------------------------------------------------------------------------------------
def _measure(parts: Parts, settings, run: TeacherRun, rec: _Record, report) -> None:
    """A greedy measure: the best weights kept; ``stopped`` once it reaches ``stop_return``."""
    parts.finish()
    returns = run.measure(parts.network, settings.eval_episodes)
    mean = float(np.mean(returns))
    if mean > rec.best_return:
        rec.best_return = mean
        rec.best_state = {k: v.detach().clone() for k, v in parts.network.state_dict().items()}
    rec.last_return = mean
    rec.stopped = settings.stop_return is not None and mean >= settings.stop_return
    report(tuple(float(r) for r in returns))


def _segments(parts: Parts, settings, run: TeacherRun, rec: _Record,
              store: CheckpointStore | None, report, bar) -> None:
    """Segments of ``eval_every`` collector batches (a new ``Collector`` each, on lanes seeded
    from ``run``: a fresh env, or W > 1's ``ParallelEnv`` reseeded), each followed by a measure
    and a checkpoint, until a measure says stop or ``max_frames`` (rounded up to whole batches)
    are collected. (The collector runs unbounded, left after ``size`` batches: one that reaches
    its ``total_frames`` closes its env.)"""
    n_batches = -(-settings.max_frames // parts.per_batch)
    while not rec.stopped and rec.batches < n_batches:
        size = min(settings.eval_every, n_batches - rec.batches)
        lanes = run.lanes(settings.envs, run.next_seed())
        env = lanes if parts.wrap_env is None else parts.wrap_env(lanes)
        collector = Collector(env, parts.policy, frames_per_batch=parts.per_batch,
                              total_frames=-1, track_traj_ids=False,
                              init_random_frames=max(0, parts.random_frames - rec.frames),
                              auto_register_policy_transforms=False)  # (wrap_env adds them)
        try:
            for batch in collector:
                rec.frames += batch.numel()
                run.episodes += int(batch["next", "done"].sum())
                parts.learn(batch, rec.frames)
                rec.batches += 1
                if bar is not None:
                    bar.update(batch.numel())
                size -= 1
                if size == 0:
                    break
        finally:
            collector.shutdown(close_env=False)
            run.release(lanes)  # (closed, unless it is W > 1's ParallelEnv, kept)
        if rec.batches % settings.eval_every == 0:
            _measure(parts, settings, run, rec, report)
            if store is not None:
                store.save(parts, run, rec)


def _identity(config: dict, env_id: str, max_episode_steps, seed: int, spec: TeacherSpec):
    return {"kind": spec.kind, "env_id": env_id, "max_episode_steps": max_episode_steps,
            "seed": seed, "n_inputs": spec.n_inputs, "n_actions": spec.n_actions,
            "config": config}


def _spec(values, config: dict, env_id: str, spaces) -> TeacherSpec:
    return TeacherSpec(kind=values.kind, env_id=env_id, n_inputs=spaces.n_inputs,
                       n_actions=spaces.n_actions, hidden=list(values.hidden),
                       activation=values.activation, config=config, box=spaces.box,
                       action_low=list(spaces.low) if spaces.box else None,
                       action_high=list(spaces.high) if spaces.box else None)


def train(settings, env_id: str, max_episode_steps: int | None, n_inputs: int, n_actions: int,
          seed: int, *, progress=None, checkpoint_dir: str | Path | None = None,
          workers: int = 1) -> Teacher:
    """:func:`gp_torchrl.rl.teacher.train_teacher` (its docstring)."""
    config = dict(settings) if isinstance(settings, dict) else OmegaConf.to_container(
        settings, resolve=True)
    config.pop("attempts", None)  # (how many trainings: not a setting of this one; see
    values = teacher_settings(config)  # train_to_target)
    if values.kind not in TRAINERS:
        raise TeacherError(f"teacher={values.kind} is not trained (dqn, ppo or sac are)")
    check_shards(values.envs, workers)
    spaces = env_spaces(env_id)
    if (spaces.n_inputs, spaces.n_actions) != (n_inputs, n_actions):
        raise TeacherError(f"{env_id} has {spaces.n_inputs} inputs and {spaces.n_actions} "
                           f"actions, not {n_inputs} and {n_actions}")
    spec = _spec(values, config, env_id, spaces)
    network = make_network(spec)
    run = TeacherRun(env_id, max_episode_steps, seed, box=spaces.box, workers=workers)
    parts = TRAINERS[values.kind](network, values, run)
    rec, start = _Record(), time.perf_counter()
    store = None if checkpoint_dir is None else CheckpointStore(
        checkpoint_dir, _identity(config, env_id, max_episode_steps, seed, spec))
    loaded = store.load(parts) if store is not None else None
    if loaded is not None:
        _resume(parts, run, rec, *loaded)
    total = -(-values.max_frames // parts.per_batch) * parts.per_batch
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=total, initial=rec.frames, unit="frame", unit_scale=True,
                   desc=f"teacher {values.kind} {env_id}")

    def report(returns: tuple) -> None:
        if bar is not None:
            bar.set_postfix(greedy=f"{rec.last_return:.1f}", best=f"{rec.best_return:.1f}")
        elif callable(progress):
            progress(TeacherProgress(rec.frames, total, returns, rec.last_return,
                                     rec.best_return))

    try:
        _segments(parts, values, run, rec, store, report, bar)
    finally:
        run.close()
        if bar is not None:
            bar.close()
    parts.finish()
    if rec.best_state is not None:
        network.load_state_dict(rec.best_state)
    returns = run.measure(network, values.final_episodes) if values.final_episodes else \
        np.zeros(0)
    spec.frames = int(rec.frames + run.frames)
    spec.episodes = int(run.episodes)  # (training episodes, counted by the loop, and measures)
    spec.wall_s = round(rec.wall_s + time.perf_counter() - start, 3)
    if len(returns):
        spec.return_mean, spec.return_std = float(np.mean(returns)), float(np.std(returns))
        spec.final_episodes = len(returns)
    return Teacher(network, spec)


def collect(settings, env_id: str, max_episode_steps: int | None, seed: int, batches: int, *,
            workers: int = 1) -> tuple[int, nn.Module]:
    """``batches`` collector batches of the training ``settings`` describes, each learned from
    as :func:`train` learns (one segment, with no greedy measure and no checkpoint): (its
    training frames, the network). What ``scripts/bench.py teacher`` times."""
    config = settings if isinstance(settings, dict) else OmegaConf.to_container(settings,
                                                                              resolve=True)
    values = teacher_settings({**config, "eval_every": batches + 1})
    check_shards(values.envs, workers)
    spaces = env_spaces(env_id)
    spec = _spec(values, config, env_id, spaces)
    run = TeacherRun(env_id, max_episode_steps, seed, box=spaces.box, workers=workers)
    parts = TRAINERS[values.kind](make_network(spec), values, run)
    values.max_frames = batches * parts.per_batch
    rec = _Record()
    try:
        _segments(parts, values, run, rec, None, lambda returns: None, None)
    finally:
        run.close()
    return rec.frames, parts.network


def clear_checkpoint(folder: str | Path) -> None:
    """Remove a teacher checkpoint from ``folder`` (once its teacher is saved)."""
    CheckpointStore(folder, {}).clear()


def train_teacher(settings: DictConfig, env_id: str, max_episode_steps: int | None,
                  n_inputs: int, n_actions: int, seed: int,
                  progress: Callable[[TeacherProgress], None] | bool | None = None, *,
                  checkpoint_dir: str | Path | None = None, workers: int = 1) -> Teacher:
    """Train the teacher ``settings`` describes (the ``teacher`` config: kind dqn, ppo or sac,
    checked against its schema) on ``env_id`` (its action space, Discrete or Box, read from the
    env; ``n_inputs`` and ``n_actions`` must fit it), with env seeds derived from ``seed`` and
    torch's generator as it stands.

    ``progress``: a callable, called with a :class:`TeacherProgress` after each greedy measure;
    True: a tqdm bar of the training frames (postfix: the last greedy return, the best).
    ``checkpoint_dir``: a folder for a checkpoint written atomically at every measure; training
    started again with the same folder resumes from it to the same teacher (a run killed at any
    point included). The result does not depend on whether, or how often, it was resumed.
    ``workers`` (``env.workers``): W > 1 steps the training lanes in a TorchRL ``ParallelEnv``
    of W processes (``teacher.envs`` must be a multiple of W; :mod:`~gp_torchrl.rl.teacher_lanes`),
    to the same teacher as W = 1; the greedy measures stay in this process."""
    return train(settings, env_id, max_episode_steps, n_inputs, n_actions, seed,
                 progress=progress, checkpoint_dir=checkpoint_dir, workers=workers)


# --- attempts: trainings from fresh seeds until one reaches the target ---------------------------
def read_attempts(folder: str | Path | None) -> list[dict]:
    """The records of the attempts below target that ``folder``'s ``teacher-attempts.json``
    holds ([] without one): strict JSON, a list of objects of :data:`ATTEMPT_KEYS` (ints, and
    finite numbers for the return and the time); anything else is a one-line
    :class:`TeacherError`."""
    path = None if folder is None else Path(folder) / ATTEMPTS_JSON
    if path is None or not path.exists():
        return []
    try:
        raw = json.loads(read_bytes(path, limit=1 << 16),
                         parse_constant=lambda token: float("nan"))
    except (OSError, UnsafePath, ValueError) as error:
        raise TeacherError(f"{path}: not a teacher attempts record ({error})") from None
    ok = isinstance(raw, list) and len(raw) < 4 and all(
        isinstance(r, dict) and set(r) == set(ATTEMPT_KEYS)
        and all(isinstance(r[k], int) and not isinstance(r[k], bool) and r[k] >= 0
                for k in ("seed", "frames", "episodes"))
        and all(isinstance(r[k], (int, float)) and not isinstance(r[k], bool)
                and math.isfinite(r[k]) for k in ("return_mean", "wall_s")) for r in raw)
    if not ok:
        raise TeacherError(f"{path}: not a teacher attempts record (a list of at most 3 "
                           f"{{{', '.join(ATTEMPT_KEYS)}}})")
    return raw


def train_to_target(settings: DictConfig, env_id: str, max_episode_steps: int | None,
                    n_inputs: int, n_actions: int, seed: int, *, progress=None,
                    checkpoint_dir: str | Path | None = None,
                    workers: int = 1) -> tuple[Teacher, list[dict]]:
    """:func:`train_teacher` up to ``settings.attempts`` times, until a teacher reaches
    ``settings.target_return`` (or the last attempt ends). Attempt ``a`` trains from the env
    seeds of ``seed + a * ATTEMPT_STRIDE`` (attempt 0: ``seed`` and torch's generator as it
    stands, hence a teacher of one attempt is that of :func:`train_teacher`; later ones reseed
    torch's generator from their seed). An attempt below target is dropped, its record (seed,
    return, frames, episodes, wall time) kept in ``checkpoint_dir``'s ``teacher-attempts.json``
    before the next starts, so that a killed run resumes in the attempt it was in, to the
    same teacher. Returns the last teacher and the records of the attempts before it."""
    attempts = int(settings.get("attempts", 1))
    target = settings.get("target_return")
    failed = read_attempts(checkpoint_dir)
    if len(failed) >= attempts:
        raise TeacherError(f"{Path(checkpoint_dir) / ATTEMPTS_JSON} records {len(failed)} "
                           f"attempts, teacher.attempts={attempts}: use another run folder")
    while True:
        attempt_seed = seed + len(failed) * ATTEMPT_STRIDE
        if failed:
            torch.manual_seed(attempt_seed)
        teacher = train_teacher(settings, env_id, max_episode_steps, n_inputs, n_actions,
                                attempt_seed, progress, checkpoint_dir=checkpoint_dir,
                                workers=workers)
        spec = teacher.spec
        if len(failed) + 1 >= attempts or not below_target(spec, target):
            return teacher, failed
        failed.append({"seed": attempt_seed, "return_mean": spec.return_mean,
                       "frames": spec.frames, "episodes": spec.episodes, "wall_s": spec.wall_s})
        logging.getLogger(__name__).warning(
            "the %s teacher of attempt %d scored %.2f, below teacher.target_return=%s: training "
            "again from other seeds", spec.kind, len(failed), spec.return_mean, target)
        if checkpoint_dir is not None:
            clear_checkpoint(checkpoint_dir)  # (killed here: attempt a again, the same teacher)
            atomic_write_bytes(Path(checkpoint_dir) / ATTEMPTS_JSON,
                               json.dumps(failed, indent=1, allow_nan=False).encode())
