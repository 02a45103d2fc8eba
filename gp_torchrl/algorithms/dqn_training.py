"""GP-DQN's training of one generation: the whole population learns at once, by DQN.

All individuals of a generation train at once: one Forest holds them all, one env of ``[K, N]``
lanes steps them all (individual k owns lanes ``[k, :]``), and one ``DQNLoss`` call with
``reduction="none"`` gives the ``[K, B]`` losses, summed over individuals after a mean over each
individual's own samples, so every individual's gradient has its own scale.

In the order it runs: the settings (``algo.dqn``, ``buffer``, ``target``), the replay, the
learner (:class:`DQNLearner`: the loss, the optimizer and the target updates of a population),
and its two drivers, :func:`train_population`'s TorchRL ``Collector`` (the reference, written as
TorchRL's ``dqn_cartpole.py`` reads) and the direct loop over the lanes' vector env (the fast
path, held equal to the collector bit for bit).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate

from gp_torchrl.rl.actors import make_q_actor
from gp_torchrl.rl.assessment import EpisodeTracker, LaneAccounts, TrackEpisodes, episode_quota
from gp_torchrl.rl.envs import lane_vector_env
from gp_torchrl.run.config import ConfigError, Schema, from_node, key
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.population import individual_means, step_rows

__all__ = ["DQNSettings", "Replay", "ReplaySettings", "TargetSettings", "TrainResult",
           "collect_episodes", "dqn_settings", "lane_layout", "train_population",
           "trained_result"]


# --- settings -------------------------------------------------------------------------------------
@dataclass
class DQNSettings(Schema):
    """``algo.dqn`` (GP-DQN): the DQN hyperparameters shared by every individual."""

    section: ClassVar[str] = "algo.dqn"
    gamma: float = key(0.99, "discount", "float", low=0, high=1)
    lr: float = key(0.01, "Adam learning rate", "float", low=0, low_open=True)
    batch_size: int = key(64, "transitions per individual per update (replay buffers)", "int",
                          low=1)
    train_freq: int = key(1, "env steps (of all lanes) per collector batch", "int", low=1)
    updates_per_step: int = key(1, "gradient updates per collector batch", "int", low=1)
    loss: str = key("l2", "l2 (MSE) or smooth_l1 (Huber)", "str", choices=("l2", "smooth_l1"))
    grad_clip: float = key(10.0, "per-individual gradient-norm clipping", "float", low=0,
                           low_open=True)
    eps_start: float = key(1.0, "epsilon-greedy, per individual: linear from eps_start ...",
                           "float", low=0, high=1)
    eps_end: float = key(0.05, "... to eps_end ...", "float", low=0, high=1)
    eps_decay: float = key(0.5, "... over this fraction of its train_episodes", "float", low=0)


@dataclass
class ReplaySettings(Schema):
    """``buffer`` (GP-DQN; conf/buffer/): none (online), individual or shared replay."""

    section: ClassVar[str] = "buffer"
    mode: str = key("none", "none, individual (one per individual) or shared", "str",
                    choices=("none", "individual", "shared"))
    capacity: int = key(20000, "individual: transitions per individual; shared: in all", "int",
                        low=1)
    warmup: int = key(256, "transitions (per individual, or shared) before the first update",
                      "int", low=1)

    def check(self) -> None:
        if self.mode != "none" and self.warmup > self.capacity:
            raise ConfigError(f"buffer.warmup ({self.warmup}) must be at most buffer.capacity "
                              f"({self.capacity})")


@dataclass
class TargetSettings(Schema):
    """``target`` (GP-DQN; conf/target/): hard copies or soft (Polyak) updates."""

    section: ClassVar[str] = "target"
    mode: str = key("hard", "hard (copy every interval updates) or soft (Polyak tau)", "str",
                    choices=("hard", "soft"))
    interval: int = key(200, "hard: updates between copies", "int", low=1)
    tau: float = key(0.01, "soft: target = tau * online + (1 - tau) * target", "float", low=0,
                     low_open=True, high=1)


def dqn_settings(cfg: DictConfig) -> tuple[DQNSettings, ReplaySettings, TargetSettings]:
    """The DQN, replay and target settings of a config (checked: ``config.ConfigError``)."""
    return (
        from_node(DQNSettings, cfg.algo.dqn),
        from_node(ReplaySettings, cfg.get("buffer") or {}),  # (absent: the defaults)
        from_node(TargetSettings, cfg.get("target") or {}),
    )


TRANSITION_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
                    ("next", "done"), ("next", "terminated"))


# Collector options: no trajectory ids (unused here: they cost a few ops per step) and the
# batch returned in place (no copy per batch; the loop is done with a batch before the next)
_COLLECTOR_OPTIONS = {"track_traj_ids": False, "return_same_td": True}


@dataclass
class TrainResult:
    """What one generation's DQN training used and produced."""

    frames: int  # env steps on counted lanes
    episodes: int  # completed training episodes, all individuals together
    updates: int  # gradient updates
    diverged: torch.Tensor  # [K] bool: NaN/inf loss or constants; stopped training
    returns: torch.Tensor  # [K, train_episodes] training episode returns (epsilon-greedy)
    trained: list  # the K trained individuals: the inputs themselves (Lamarckian) or copies


# --- replay ---------------------------------------------------------------------------------------
class Replay:
    """The three buffer modes behind one interface: ``add`` a collector batch (``[K, N, T]``,
    T env steps, time last), ``sample`` a [K, B] batch.

    * none: the batch is the T steps just collected (``[K, N * T]``), weights = counted lanes.
    * individual: storage of steps ``[K, N]`` (individual k's slice holds only its own lanes);
      a sample of S steps gives individual k the ``[S * N]`` transitions of its own lanes,
      weighted by whether they counted. Individuals never mix.
    * shared: storage of single transitions from every individual's counted lanes; every
      individual draws its own ``batch_size`` transitions from all of them.

    Steps enter the storages in time order (step by step), so the oldest are overwritten first.
    """

    def __init__(self, settings: ReplaySettings, n_individuals: int, lanes: int, batch_size: int):
        self.mode = settings.mode
        self.k, self.n = n_individuals, lanes
        self.batch_size = batch_size
        self.warmup = settings.warmup
        self.last: TensorDictBase | None = None
        if self.mode == "none":
            self.buffer = None
        elif self.mode == "individual":
            steps = max(1, settings.capacity // lanes)
            self.steps_per_sample = max(1, math.ceil(batch_size / lanes))
            self.buffer = TensorDictReplayBuffer(
                storage=LazyTensorStorage(steps), batch_size=self.steps_per_sample
            )
        elif self.mode == "shared":
            self.buffer = TensorDictReplayBuffer(
                storage=LazyTensorStorage(settings.capacity),
                batch_size=n_individuals * batch_size,
            )
        else:
            raise ValueError(f"unknown buffer mode {self.mode!r}: use none, individual or shared")

    def add(self, batch: TensorDictBase, counted: torch.Tensor) -> None:
        """``batch``: ``[K, N, T]`` transitions (T env steps, time last, as a collector batch)
        or one step ``[K, N]``; ``counted``: bool of the same shape."""
        batch = batch.select(*TRANSITION_KEYS)
        if batch.batch_dims == 3 and batch.shape[-1] == 1:  # (indexing beats a reshape)
            batch, counted = batch[..., 0], counted[..., 0]
        if batch.batch_dims == 2:
            self.add_step(batch, counted)
            return
        batch["weight"] = counted.to(torch.float32)
        if self.mode == "none":
            self.last = batch.reshape(self.k, -1)
        elif self.mode == "individual":
            self.buffer.extend(batch.permute(2, 0, 1))  # [T, K, N]: step by step
        elif counted.any():
            self.buffer.extend(batch.permute(2, 0, 1)[counted.permute(2, 0, 1)])

    def add_step(self, step: TensorDictBase, counted: torch.Tensor) -> None:
        """One step ``[K, N]`` holding exactly the transition keys (the direct loop's, or
        :meth:`add`'s after its key selection)."""
        step["weight"] = counted.to(torch.float32)
        if self.mode == "none":
            self.last = step
        elif self.mode == "individual":
            self.buffer.add(step)
        elif counted.any():
            self.buffer.extend(step[counted])

    def ready(self) -> bool:
        if self.mode == "none":
            return self.last is not None
        stored = len(self.buffer) * (self.n if self.mode == "individual" else 1)
        return stored >= self.warmup

    def sample(self) -> TensorDictBase:
        """A ``[K, B]`` batch with a ``"weight"`` entry (0 for transitions that do not count)."""
        if self.mode == "none":
            return self.last
        batch = self.buffer.sample()
        if self.mode == "individual":  # [S, K, N] -> [K, S * N]
            return batch.permute(1, 0, 2).reshape(self.k, -1)
        return batch.reshape(self.k, self.batch_size)


# --- one generation's training --------------------------------------------------------------------
def _target_updater(loss: DQNLoss, target: TargetSettings):
    if target.mode == "soft":
        return SoftUpdate(loss, tau=target.tau)
    if target.mode == "hard":
        # torchrl's HardUpdate copies when its counter reaches the interval, then restarts at 0:
        # once every interval + 1 calls.
        return HardUpdate(loss, value_network_update_interval=target.interval - 1)
    raise ValueError(f"unknown target mode {target.mode!r}: use hard or soft")


class _ActiveLanes(torch.nn.Module):
    """``[K, N, n]`` observations -> the tracker's ``[K, N]`` mask of lanes still counting."""

    def __init__(self, tracker: EpisodeTracker):
        super().__init__()
        self.tracker = tracker

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.tracker.active.clone()


def _epsilon(dqn: DQNSettings, completed: torch.Tensor, train_episodes: int) -> torch.Tensor:
    """``[K]`` epsilon: linear from eps_start to eps_end over the first ``eps_decay *
    train_episodes`` completed episodes of each individual, then eps_end."""
    span = max(dqn.eps_decay * train_episodes, 1e-9)
    progress = (completed.to(torch.float32) / span).clamp(max=1.0)
    return dqn.eps_start + (dqn.eps_end - dqn.eps_start) * progress


def _clip_per_individual(grad: torch.Tensor, max_norm: float) -> None:
    """Scale each row (individual) of ``grad [K, C]`` to norm at most ``max_norm``, in place."""
    norms = grad.norm(dim=1, keepdim=True)
    grad.mul_((max_norm / (norms + 1e-6)).clamp(max=1.0))


class DQNLearner:
    """The DQN learner of a population: one Forest of the K individuals, ``DQNLoss``
    (``reduction="none"``: ``[K, B]``), Adam on the ``[K, C]`` constants, the target updater,
    the replay (:class:`Replay`) and each individual's epsilon ``[K, 1]``. What drives it (the
    TorchRL ``Collector``, or the direct loop) hands it batches through :meth:`learn`."""

    def __init__(self, individuals, pset, k: int, n: int, *, dqn: DQNSettings,
                 replay: ReplaySettings, target: TargetSettings,
                 device: str | torch.device = "cpu", observe=None):
        self.dqn, self.device, self.observe = dqn, device, observe
        self.forest = Forest(individuals, pset, device=device)
        self.actor = make_q_actor(self.forest, action_space="categorical")
        # epsilon per individual, [K, 1] (EGreedyModule's draws are rand([K, N]) < eps): each
        # its own schedule, driven by its own completed episodes (see _epsilon), not env steps
        self.eps = torch.full((k, 1), dqn.eps_start, device=device)
        self.loss = DQNLoss(self.actor, delay_value=True, loss_function=dqn.loss,
                            reduction="none", action_space="categorical")
        self.loss.make_value_estimator(gamma=dqn.gamma)
        self.updater = _target_updater(self.loss, target)
        self.optimizer = torch.optim.Adam([self.forest.constants], lr=dqn.lr)
        self.buffer = Replay(replay, k, n, dqn.batch_size)
        self.diverged = torch.zeros(k, dtype=torch.bool, device=device)
        self.updates = 0

    def follow_episodes(self, completed: torch.Tensor, train_episodes: int) -> None:
        """Each individual's epsilon from its ``[K]`` completed episodes."""
        self.eps.copy_(_epsilon(self.dqn, completed, train_episodes)[:, None])

    def learn(self, data: TensorDictBase, counted: torch.Tensor) -> None:
        """One batch ``[K, N, T]`` of T env steps (or one step ``[K, N]`` of the direct loop,
        exactly the transition keys): into the buffer, then ``updates_per_step`` updates."""
        if self.observe is not None:
            self.observe(data, counted)
        if data.batch_dims == 2:
            self.buffer.add_step(data, counted)
        else:
            self.buffer.add(data, counted)
        if self.buffer.ready():
            # an individual with all its episodes (before this batch) is done
            learning = counted.flatten(1).any(dim=1)
            for _ in range(self.dqn.updates_per_step):
                self.update(learning)

    def update(self, learning: torch.Tensor) -> None:
        """One gradient step for the ``learning`` individuals ([K] bool: those still running
        their episodes this step and not diverged); the others' constants do not move (Adam's
        momentum would otherwise keep moving them after their last episode)."""
        constants, diverged = self.forest.constants, self.diverged
        batch = self.buffer.sample()
        weight = batch["weight"] * (learning & ~diverged)[:, None]
        per_sample = self.loss(batch)["loss"]  # [K, B]
        # (the deadly triad: a non-finite loss marks its individual, the others go on)
        per_individual = individual_means(per_sample, weight, diverged)
        constants.grad = None  # (zero_grad(set_to_none): backward writes it afresh)
        per_individual.sum().backward()
        grad = constants.grad
        grad.masked_fill_(diverged[:, None] | ~torch.isfinite(grad), 0.0)
        _clip_per_individual(grad, self.dqn.grad_clip)
        step_rows(self.optimizer, [constants], ~learning | diverged)
        self.updater.step()
        self.updates += 1

    def result(self, frames: int, episodes: int, returns: torch.Tensor) -> TrainResult:
        return trained_result(self.forest, self.diverged, self.updates, frames, episodes,
                              returns)


def trained_result(forest: Forest, diverged: torch.Tensor, updates: int, frames: int,
                   episodes: int, returns: torch.Tensor) -> TrainResult:
    """A learner's trained constants written back into the trees (an individual whose
    constants are not finite marked in ``diverged``, in place); the generation's record."""
    with torch.no_grad():
        diverged.logical_or_(~torch.isfinite(forest.constants).all(dim=1))
    forest.write_back()
    return TrainResult(frames=frames, episodes=episodes, updates=updates,
                       diverged=diverged.cpu(), returns=returns.cpu(),
                       trained=forest.individuals)


def train_population(
    individuals,
    pset,
    env: EnvBase,
    *,
    train_episodes: int,
    dqn: DQNSettings,
    replay: ReplaySettings,
    target: TargetSettings,
    device: str | torch.device = "cpu",
    lamarckian: bool = True,
    direct: bool = True,
    lanes_per_individual: int | None = None,
    observe=None,
) -> TrainResult:
    """Train K individuals with DQN for exactly ``train_episodes`` episodes each.

    ``env`` has batch size ``[K, N]`` (``gp_torchrl.rl.envs.make_lanes``). The trained constants
    are written back into the trees (``Forest.write_back``): into ``individuals`` themselves
    when ``lamarckian`` (offspring inherit them), else into copies (``TrainResult.trained``), so
    the genotypes keep their constants. Bootstrapping stops on termination, not on truncation
    (torchrl's TD(0) estimator reads ``("next", "terminated")``).

    The collector gathers ``dqn.train_freq`` env steps of all lanes per batch, then
    ``dqn.updates_per_step`` gradient updates follow. The episode tracker is updated inside the
    rollout after every step (a :class:`~gp_torchrl.rl.assessment.TrackEpisodes` transform on a
    copy of ``env``'s transforms; ``env`` itself is not changed), so lanes pause the step after
    their individual has its episodes and epsilon follows the completed episodes step by step.

    ``direct`` (default): on a CPU :func:`~gp_torchrl.rl.envs.make_lanes` env, the steps are
    gathered by stepping its gymnasium vector env directly (:func:`_collect_direct`) instead of
    through the ``Collector``: the policy is the Forest's compiled evaluator on the numpy
    observations, exploration draws what ``EGreedyModule`` draws, and the episode accounting
    runs in numpy. The updates and results are the collector's bit for bit (a test holds them
    equal; only transitions of weight 0 can differ, see :func:`_collect_direct`); the per-step
    machinery of torchrl's env and collector is what it saves.
    Any other env, or ``direct=False``, takes the collector.

    ``lanes_per_individual`` (N, optional; the direct loop only): the env's lanes, whatever its
    batch size, form a pool shared by the K individuals, each running at most N of them at a
    time (:class:`_LanePool`): a lane whose individual has started all its episodes goes to one
    that has not. Without it, the env is ``[K, N]`` and individual k owns lanes ``[k, :]``.
    ``observe(batch, counted)``: sees every batch first, unchanged (injection's shared replay).
    """
    if not (isinstance(dqn.train_freq, int) and dqn.train_freq >= 1):
        raise ValueError(f"algo.dqn.train_freq must be an integer >= 1, got {dqn.train_freq!r}")
    k, n, individuals = lane_layout(individuals, env, lanes_per_individual, lamarckian)
    learner = DQNLearner(individuals, pset, k, n, dqn=dqn, replay=replay, target=target,
                         device=device, observe=observe)
    vec = lane_vector_env(env) if direct and torch.device(device).type == "cpu" else None
    on_cpu = env.device is None or env.device.type == "cpu"
    if vec is not None and on_cpu:
        return _train_direct(learner, vec, k, n, train_episodes, lanes_per_individual)
    if lanes_per_individual is not None:
        raise ValueError("a lane pool (lanes_per_individual) needs the direct loop: a CPU "
                         "make_lanes env, a CPU Forest with its compiled evaluator")
    return _train_with_collector(learner, env, k, n, train_episodes)


def lane_layout(individuals, env: EnvBase, lanes_per_individual: int | None,
                lamarckian: bool) -> tuple[int, int, list]:
    """``(K, N, the individuals to train)`` of a generation's training on ``env``: its ``[K,
    N]`` batch size (individual k owns lanes ``[k, :]``), or, with ``lanes_per_individual``
    (N), the K individuals on a pool of lanes; the individuals themselves when ``lamarckian``
    (trained constants written back into them), else copies."""
    if lanes_per_individual is None:
        k, n = env.batch_size
        if k != len(individuals):
            raise ValueError(f"an env of batch size [K, N] = {list(env.batch_size)} for "
                             f"{len(individuals)} individuals")
    else:
        k, n = len(individuals), lanes_per_individual
        if n < 1:
            raise ValueError(f"lanes_per_individual must be >= 1, got {n}")
    if not lamarckian:
        individuals = [copy.deepcopy(list(ind)) for ind in individuals]
    return k, n, individuals


def _train_with_collector(learner: DQNLearner, env: EnvBase, k: int, n: int,
                          train_episodes: int) -> TrainResult:
    """The reference driver, in the shape of TorchRL's ``dqn_cartpole.py``: the Q-actor, then
    ``EGreedyModule``, in a ``TensorDictSequential``; a ``Collector`` of ``train_freq`` steps of
    all K x N lanes per batch; every batch into the learner."""
    dqn, device = learner.dqn, learner.device
    explore = EGreedyModule(env.full_action_spec["action"], eps_init=dqn.eps_start,
                            eps_end=dqn.eps_end)
    explore.eps = learner.eps
    tracker = EpisodeTracker(k, n, train_episodes, device=device)
    seen_changes = [tracker.changes]

    def follow_epsilon(tracker: EpisodeTracker) -> None:
        """After every env step: each individual's epsilon from its completed episodes (they
        only change when an episode ends)."""
        if tracker.changes != seen_changes[0]:
            seen_changes[0] = tracker.changes
            learner.follow_episodes(tracker.completed, train_episodes)

    tracking = TrackEpisodes(tracker, on_update=follow_epsilon)
    # (auto-unwrapped: a new env on the same base env with env's transforms then tracking)
    tracked_env = TransformedEnv(env, tracking, auto_unwrap=True)
    # lanes whose individual has all its episodes are paused (not simulated): "_step" = active
    pause_done_lanes = TensorDictModule(
        _ActiveLanes(tracker), in_keys=["observation"], out_keys=["_step"]
    )
    policy = TensorDictSequential(learner.actor, explore, pause_done_lanes)
    # the episode quotas are checked after every step (tracking), so each individual trains on
    # exactly its episodes
    collector = Collector(  # (a CUDA population: the collector moves steps to its device)
        tracked_env, policy, frames_per_batch=dqn.train_freq * k * n, total_frames=-1,
        auto_register_policy_transforms=False, env_device=env.device,
        policy_device=device, storing_device=device, **_COLLECTOR_OPTIONS,
    )
    try:
        for data in collector:  # [K, N, T]
            learner.learn(data, tracking.take(dqn.train_freq))  # counted: [K, N, T]
            if tracker.finished:
                break
    finally:
        collector.shutdown(close_env=False)  # (the env is the caller's: its workers live on)
    return learner.result(int(tracker.frames), tracker.episodes, tracker.returns)


def _train_direct(learner: DQNLearner, vec, k: int, n: int, train_episodes: int,
                  lanes_per_individual: int | None) -> TrainResult:
    """The fast driver: :func:`collect_episodes` on the lanes' vector env, epsilon-greedy."""
    greedy, eps = learner.forest.numpy_forward(n), learner.eps
    n_actions = int(vec.single_action_space.n)

    def epsilon_greedy(observation: np.ndarray) -> torch.Tensor:
        """The greedy actions of the compiled evaluator, then ``EGreedyModule``'s draws in its
        order (``torch.rand([K, N]) < eps``, then the random actions ``torch.randint``), so the
        torch random stream is the collector's."""
        action = torch.from_numpy(greedy(observation).argmax(axis=-1))
        explore = torch.rand(k, n) < eps
        return torch.where(explore, torch.randint(0, n_actions, (k, n)), action)

    accounts = collect_episodes(
        vec, epsilon_greedy, learner.learn, k, n, train_episodes, learner.dqn.train_freq,
        on_episode_end=lambda accounts: learner.follow_episodes(
            torch.from_numpy(accounts.completed), train_episodes),
        lanes_per_individual=lanes_per_individual,
    )
    return learner.result(accounts.frames, int(accounts.completed.sum()),
                          torch.from_numpy(accounts.returns))


def collect_episodes(vec, act, learn, k: int, n: int, episodes: int, steps_per_batch: int, *,
                     on_episode_end=None, lanes_per_individual: int | None = None,
                     to_env=None) -> LaneAccounts:
    """K individuals' ``episodes`` episodes each on the lanes' vector env ``vec`` (a CPU
    :func:`~gp_torchrl.rl.envs.make_lanes` env's, :func:`~gp_torchrl.rl.envs.lane_vector_env`),
    stepped by :func:`_collect_direct`: ``act`` (``[K*N, n]`` float32 numpy observations -> the
    ``[K, N]`` actions, a torch tensor) picks every step's actions, ``learn(batch, counted)``
    gets every ``steps_per_batch`` steps (``[K, N, T]``; one step: ``[K, N]``) and
    ``on_episode_end(accounts)`` is called after a step in which a counted episode ended.
    ``lanes_per_individual`` (N): the lanes form a pool, N at most per individual
    (:class:`_LanePool`); else individual k owns lanes ``[k, :]``. ``to_env``: the actions as
    the env gets them (default: as ``act`` gave them). Returns the accounts (frames, completed
    episodes and their returns)."""
    pooled = lanes_per_individual is not None
    accounts = LaneAccounts(k, n, episode_quota(episodes, k), idle=pooled)
    lanes = _LanePool(accounts, vec.num_envs) if pooled else _BoundLanes(accounts)
    _collect_direct(vec, act, accounts,
                    (lambda: None) if on_episode_end is None else
                    (lambda: on_episode_end(accounts)),
                    learn, k, n, steps_per_batch, lanes,
                    (lambda action: action.numpy()) if to_env is None else to_env)
    return accounts


class _LanePool:
    """``L`` env lanes shared by K individuals of N slots each (``algo.lane_pool``).

    A lane runs one episode of one individual at a time, in one of the individual's N slots
    (the ``[K, N]`` layout the Forest, the buffers and the loss see). When a lane's episode
    ends, it goes on with its individual while that one has episodes to start (as bound lanes
    do); otherwise it is free, and free lanes go to the individuals with the most episodes
    still to start that have a free slot (the r-th new lane of an individual counts as having
    r fewer to start; ties: the lower index). So no lane idles while an individual waits for
    its episodes, and a generation is not held to the pace of its longest-running individual
    on N fixed lanes. Each individual still trains on exactly its episodes, in start order.
    """

    def __init__(self, accounts: LaneAccounts, n_lanes: int):
        self.accounts = accounts
        self.k, self.n = accounts.active.shape
        self.lane_slot = np.full(n_lanes, -1, dtype=np.int64)  # flat slot k * N + j, -1 free
        self.slot_lane = np.full(self.k * self.n, -1, dtype=np.int64)

    def assign(self, free: np.ndarray) -> np.ndarray:
        """Give the free lanes ``free`` (ascending) to the individuals as the rule says; returns
        the lanes that start an episode (to be reset). Vectorised: one sort, no loop."""
        acc, k, n = self.accounts, self.k, self.n
        occupied = (self.slot_lane >= 0).reshape(k, n)
        to_start = acc.quota - acc.started
        room = np.minimum(to_start, n - occupied.sum(1))
        total = int(room.sum())
        take = min(len(free), total)
        if take == 0:
            return free[:0]
        who = np.repeat(np.arange(k), room)  # one entry per lane an individual could take
        rank = np.arange(total) - np.repeat(np.cumsum(room) - room, room)
        chosen = who[np.lexsort((who, rank - to_start[who]))[:take]]
        counts = np.bincount(chosen, minlength=k)
        rows, cols = np.nonzero(~occupied)  # free slots, by individual then slot
        first = np.searchsorted(rows, np.arange(k))
        use = np.arange(len(rows)) - first[rows] < counts[rows]
        rows, cols = rows[use], cols[use]
        lanes = free[:take]
        acc.start(rows, cols)
        self.lane_slot[lanes] = rows * n + cols
        self.slot_lane[rows * n + cols] = lanes
        return lanes

    def release(self, lanes: np.ndarray) -> None:
        self.slot_lane[self.lane_slot[lanes]] = -1
        self.lane_slot[lanes] = -1

    # --- the direct loop's steps (the same methods as _BoundLanes') ---
    def start(self, vec) -> np.ndarray:
        """Lanes given to the individuals, those reset; the first observations."""
        starting = np.zeros(vec.num_envs, dtype=bool)
        starting[self.assign(np.arange(vec.num_envs))] = True
        obs = _reset(vec, starting)
        self.slot_obs = np.zeros((self.k * self.n, obs.shape[-1]), dtype=np.float32)
        return obs

    def gather(self, obs: np.ndarray) -> np.ndarray:
        """The lanes' observations into their slots; a slot without a lane keeps its last."""
        self.running = self.lane_slot >= 0
        self.slots = self.lane_slot[self.running]
        self.slot_obs[self.slots] = obs[self.running]
        return self.slot_obs.copy()

    def step(self, vec, action: np.ndarray, counted: np.ndarray) -> tuple:
        """The slots' ``[K, N]`` actions to their lanes, one step, back in the slots' layout."""
        running, slots, shape = self.running, self.slots, (self.k, self.n)
        vec.step_mask = running
        flat = action.reshape(self.k * self.n, *action.shape[2:])  # (Box: [K*N, A] floats)
        dtype = flat.dtype if flat.ndim > 1 else np.int64
        lane_action = np.zeros((len(running), *flat.shape[1:]), dtype)
        lane_action[running] = flat[slots]
        obs, lane_reward, lane_term, lane_trunc, _ = vec.step(lane_action)
        reward = np.zeros(self.k * self.n, dtype=np.float32)
        reward[slots] = lane_reward[running]
        terminated = np.zeros(self.k * self.n, dtype=bool)
        terminated[slots] = lane_term[running]
        done = terminated.copy()
        done[slots] |= lane_trunc[running]
        next_obs = self.slot_obs.copy()
        next_obs[slots] = obs[running]
        return (obs, reward.reshape(shape), terminated.reshape(shape), done.reshape(shape),
                next_obs)

    def after_episodes(self, vec, ended: np.ndarray, restart: np.ndarray) -> np.ndarray:
        """Lanes that go on in their slot, and freed lanes given to others: those to reset."""
        reset = np.zeros(vec.num_envs, dtype=bool)
        reset[self.slot_lane[restart.reshape(-1)]] = True
        freed = np.sort(self.slot_lane[(ended & ~restart).reshape(-1)])
        self.release(freed)
        reset[self.assign(freed)] = True
        return reset


class _BoundLanes:
    """The direct loop's lanes bound to slots: individual k owns lanes ``[k, :]`` (the methods
    of :class:`_LanePool`, without a pool)."""

    def __init__(self, accounts: LaneAccounts):
        self.accounts = accounts
        self.k, self.n = accounts.active.shape

    def start(self, vec) -> np.ndarray:
        obs = _reset(vec, self.accounts.active.reshape(-1))
        # the collector's setup runs the policy once on the first observations (a probe of its
        # outputs), drawing one exploration pair: drawn here too, for its stream (a Box: none)
        if (actions := getattr(vec.single_action_space, "n", None)) is not None:
            torch.rand(self.k, self.n), torch.randint(0, int(actions), (self.k, self.n))
        return obs

    def gather(self, obs: np.ndarray) -> np.ndarray:
        return np.array(obs, dtype=np.float32)

    def step(self, vec, action: np.ndarray, counted: np.ndarray) -> tuple:
        shape = (self.k, self.n)
        vec.step_mask = counted.reshape(-1)
        obs, reward, terminated, truncated, _ = vec.step(
            action.reshape(self.k * self.n, *action.shape[2:]))
        terminated = terminated.reshape(shape).copy()
        done = terminated | truncated.reshape(shape)
        return (obs, reward.astype(np.float32).reshape(shape), terminated, done,
                np.array(obs, dtype=np.float32))

    def after_episodes(self, vec, ended: np.ndarray, restart: np.ndarray) -> np.ndarray:
        return restart.reshape(-1)  # the lanes that go on (one ending its last episode waits)


def _reset(vec, starting: np.ndarray) -> np.ndarray:
    """Only the lanes that start an episode are reset (a Lunar Lander reset costs about
    0.8 ms); the others, not run in this call, show zeros."""
    obs, _ = vec.reset() if starting.all() else vec.reset(options={"reset_mask": starting})
    obs[~starting] = 0.0
    return obs


# held equal to torchrl's Collector (direct=False) by tests/test_gpdqn.py::
# test_direct_steps_train_as_the_collector_does_bit_for_bit
def _collect_direct(vec, act, accounts: LaneAccounts, on_episode_end, learn, k: int, n: int,
                    steps_per_batch: int, lanes: _BoundLanes | _LanePool, to_env) -> None:
    """:func:`train_population`'s steps without the collector: what its rollout does, on the
    vector env itself.

    Per step: the actions ``act`` picks on the current observations (``[K*N, n]`` numpy ->
    ``[K, N]``; GP-DQN's: epsilon-greedy with ``EGreedyModule``'s draws in its order, so the
    torch random stream is the collector's); the step with the paused lanes masked; the numpy
    accounting (:class:`~gp_torchrl.rl.assessment.LaneAccounts`); the transition as a ``[K, N]``
    tensordict of the keys and dtypes the collector gives; a reset of the lanes whose counted
    episode ended and that start another (torchrl resets every lane whose episode ended, and
    all lanes at the start: the lanes it resets and this loop does not are never stepped again
    in the call, so only their weight-0 transitions differ). Every ``steps_per_batch`` steps,
    ``learn`` gets the ``[K, N, T]`` batch (one step: ``[K, N]``) and its counted mask. Once
    every individual has its episodes, the last batch is filled with steps of all lanes paused
    (as the collector's is) and learned.

    ``to_env``: the actions (torch) as the env steps with them (numpy; e.g. clipped samples).

    ``lanes``: :class:`_BoundLanes` (lane ``[k, j]`` is individual k's slot j), or a
    :class:`_LanePool` whose lanes are not bound to slots: each step gathers the lanes'
    observations into their slots and the slots' actions back to the lanes; a slot without a
    lane keeps its last observation and does not count. Only the lanes that start an episode
    are reset.
    """
    copy, vec.copy = vec.copy, False  # every array is copied or read before the next step
    steps: list[TensorDictBase] = []
    counted_steps: list[np.ndarray] = []
    try:
        obs = lanes.start(vec)
        while accounts.n_active or steps:
            observation = lanes.gather(obs)
            action = act(observation)
            counted = accounts.active
            obs, reward, terminated, done, next_obs = lanes.step(vec, to_env(action), counted)
            ended = done & counted
            restart = accounts.update(reward, done)
            steps.append(_transition(observation, action, next_obs, reward, done, terminated,
                                     k, n))
            counted_steps.append(counted)
            if ended.any():
                on_episode_end()
                reset = lanes.after_episodes(vec, ended, restart)
                vec.step_mask = None
                if reset.any():
                    obs, _ = vec.reset(options={"reset_mask": reset})
            if steps_per_batch == 1:  # (the step as it is: no time dimension to stack)
                learn(steps.pop(), torch.from_numpy(counted_steps.pop()))
            elif len(steps) == steps_per_batch:
                learn(torch.stack(steps, -1), torch.from_numpy(np.stack(counted_steps, axis=-1)))
                steps, counted_steps = [], []
    finally:
        vec.step_mask, vec.copy = None, copy


def _transition(observation, action, next_obs, reward, done, terminated, k: int, n: int
                ) -> TensorDictBase:
    """One ``[K, N]`` step as the collector gives it (its keys and dtypes)."""
    return TensorDict({
        "observation": torch.from_numpy(observation.reshape(k, n, -1)),
        "action": action,
        "next": TensorDict({
            "observation": torch.from_numpy(next_obs.reshape(k, n, -1)),
            "reward": torch.from_numpy(reward[..., None]),
            "done": torch.from_numpy(done[..., None]),
            "terminated": torch.from_numpy(terminated[..., None]),
        }, batch_size=[k, n]),
    }, batch_size=[k, n])


# --- the evolutionary loop (driven by gp_torchrl.run.experiment.run) ------------------------------
