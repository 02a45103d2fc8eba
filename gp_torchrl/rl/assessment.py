"""Exact episode accounting and greedy assessment on env lanes (:mod:`gp_torchrl.rl.envs`).

* :class:`EpisodeTracker`: per-individual episode accounting over ``[K, N]`` lanes, each
  individual to an exact quota (torch, for any env and collector); :class:`TrackEpisodes` is it as
  an env transform.
* :func:`assess`: greedy episodes of K individuals, exactly their quotas, as an
  :class:`Assessment`. On a CPU lanes env it runs a direct loop on the gymnasium vector env
  (``_assess_direct``, with :class:`LaneAccounts`: the tracker's rules in numpy); elsewhere the
  torchrl loop (``_assess_torchrl``, with the tracker). Tests hold the two equal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import Tensor
from torchrl.envs import EnvBase, Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type

from gp_torchrl.rl.envs import lane_shape, lane_vector_env

__all__ = [
    "Assessment",
    "EpisodeTracker",
    "LaneAccounts",
    "TrackEpisodes",
    "assess",
    "episode_quota",
]


# --- exact episode accounting ---------------------------------------------------------------------
class EpisodeTracker:
    """Per-individual episode accounting over ``[K, N]`` lanes, each individual to an exact quota.

    Individual k must complete exactly ``quota[k]`` episodes, spread over its N lanes. At the
    start, its first ``min(N, quota[k])`` lanes are active (each starts an episode); when an active
    lane finishes an episode, it starts a new one only while the individual has started fewer than
    ``quota[k]`` episodes (ties between lanes finishing on the same step: lowest lane first), else
    it is frozen: its later steps are ignored and not counted. Every started episode is run to its
    end, so which episodes count is decided when they start, never by their outcome.

    Call :meth:`update` once per env step with that step's rewards and dones (all lanes, frozen
    ones included); everything is tensor ops over ``[K, N]``, no Python loop over lanes. In a
    manual ``step_and_maybe_reset`` loop on :func:`make_lanes` lanes, set
    ``td["_step"] = tracker.active`` before stepping: frozen lanes are then paused, not simulated
    (as :func:`assess` does). With a collector, either feed its batches to
    :meth:`update_rollout`, or add a :class:`TrackEpisodes` transform to the env so that the
    tracker is updated inside the rollout, after every step (then a policy that writes
    ``"_step"`` from :attr:`active` pauses lanes the step after their quota is met, even in the
    middle of a multi-step batch).

    Attributes (after updates):
        returns: ``[K, E_max]`` float64, episode returns in start order (slot s = the s-th
            episode the individual started); NaN where not (yet) complete or beyond the quota.
        lengths: ``[K, E_max]`` int64 episode lengths (0 where not complete).
        completed: ``[K]`` episodes completed.  started: ``[K]`` episodes started.
        active: ``[K, N]`` bool, lanes whose next transition counts.
        frames: ``[]`` int64, env steps counted on active lanes (= the sum of the lengths of the
            completed episodes once :attr:`finished`).
        changes: ``int``, the number of updates on which some counted episode ended (so
            :attr:`completed`, :attr:`started` and :attr:`active` changed); a cheap way for a
            caller to skip recomputing what depends on them.
    """

    def __init__(
        self,
        n_individuals: int,
        lanes_per_individual: int,
        quota: int | Tensor,
        *,
        device: str | torch.device = "cpu",
    ):
        k, n = n_individuals, lanes_per_individual
        quota = torch.as_tensor(quota, dtype=torch.long, device=device).expand(k).clone()
        if (quota < 0).any():
            raise ValueError(f"episode quotas must be >= 0, got {quota.tolist()}")
        self.quota = quota  # [K]
        self.n_slots = int(quota.max())
        lane = torch.arange(n, device=device).expand(k, n)
        self.active = lane < quota[:, None]  # [K, N]
        self.slot = torch.where(self.active, lane, self.n_slots)  # [K, N]; n_slots = dump column
        self.started = self.active.sum(1)  # [K]
        self.completed = torch.zeros(k, dtype=torch.long, device=device)
        self.lane_return = torch.zeros(k, n, dtype=torch.float64, device=device)
        self.lane_length = torch.zeros(k, n, dtype=torch.long, device=device)
        # one extra dump column receives the writes of lanes that did not finish an episode
        self._returns = torch.full(
            (k, self.n_slots + 1), float("nan"), dtype=torch.float64, device=device
        )
        self._lengths = torch.zeros(k, self.n_slots + 1, dtype=torch.long, device=device)
        self.frames = torch.zeros((), dtype=torch.long, device=device)
        self.changes = 0

    @property
    def returns(self) -> Tensor:
        """``[K, E_max]`` float64 returns in start order (NaN: not complete / beyond the quota)."""
        return self._returns[:, : self.n_slots]

    @property
    def lengths(self) -> Tensor:
        """``[K, E_max]`` int64 episode lengths in start order (0: not complete)."""
        return self._lengths[:, : self.n_slots]

    @property
    def finished(self) -> bool:
        """True once every individual has completed its quota (no lane is active)."""
        return not bool(self.active.any())

    @property
    def episodes(self) -> int:
        """Episodes completed so far, all individuals together."""
        return int(self.completed.sum())

    def update(self, reward: Tensor, done: Tensor) -> Tensor:
        """Account one env step. ``reward``, ``done``: ``[K, N]`` or ``[K, N, 1]``.

        Returns the ``[K, N]`` bool mask of the lanes whose transition counted this step (the
        active lanes before the update): a trainer keeps only those transitions.
        """
        counted = self.active
        reward = reward.reshape(counted.shape)
        done = done.reshape(counted.shape)
        self.lane_return += torch.where(counted, reward.to(torch.float64), 0.0)
        self.lane_length += counted
        self.frames += counted.sum()
        ended = done & counted
        if bool(ended.any()):  # (most steps end no episode: skip the bookkeeping)
            self._record(ended)
            self._restart(ended)
            self.changes += 1
        return counted

    def update_rollout(self, reward: Tensor, done: Tensor) -> Tensor:
        """Account a rollout / collector batch: ``reward``, ``done`` ``[K, N, T]`` (or
        ``[K, N, T, 1]``), time last, as torchrl stacks them. Returns the ``[K, N, T]`` mask of
        the transitions that counted. (A loop over the T steps, not over lanes.)
        """
        steps = done.shape[2]
        counted = [self.update(reward[:, :, t], done[:, :, t]) for t in range(steps)]
        return torch.stack(counted, dim=2)

    def _record(self, ended: Tensor) -> None:
        """Write the episodes that ended this step into their slots; clear those lanes."""
        slot = torch.where(ended, self.slot, self.n_slots)
        self._returns.scatter_(1, slot, self.lane_return)
        self._lengths.scatter_(1, slot, self.lane_length)
        self._returns[:, self.n_slots] = float("nan")  # the dump column stays unused
        self.completed += ended.sum(1)
        self.lane_return.masked_fill_(ended, 0.0)
        self.lane_length.masked_fill_(ended, 0)

    def _restart(self, ended: Tensor) -> None:
        """Lanes that ended start a new episode while their individual is under quota."""
        rank = ended.cumsum(1) - 1  # [K, N]: rank of an ended lane among its individual's
        room = (self.quota - self.started)[:, None]
        restart = ended & (rank < room)
        self.slot = torch.where(restart, self.started[:, None] + rank, self.slot)
        self.started += restart.sum(1)
        self.active = (self.active & ~ended) | restart


class TrackEpisodes(Transform):
    """Env transform: updates an :class:`EpisodeTracker` from every step's ``("next", "reward")``
    and ``("next", "done")``, inside ``env.step`` (so inside a collector's rollout).

    Add it last to a ``[K, N]`` env (``TransformedEnv(env, TrackEpisodes(tracker))``: torchrl
    unwraps the env's own transforms into a new env, the original env is not changed). A
    policy that writes ``"_step"`` from ``tracker.active`` then always sees the current mask,
    also within a batch of several steps, so no lane outlives its individual's quota.

    Each update's ``[K, N]`` counted mask (:meth:`EpisodeTracker.update`) is kept until
    :meth:`take` collects them; ``on_update(tracker)`` (optional) runs after every update (e.g.
    an exploration schedule driven by completed episodes). A step where every lane is paused is
    skipped by torchrl without calling the transform (no lane counts then; :meth:`take` fills
    it in). Resets pass through untouched.
    """

    def __init__(self, tracker: EpisodeTracker, on_update=None):
        super().__init__()
        self.tracker = tracker
        self.on_update = on_update
        self._counted: list[Tensor] = []

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        counted = self.tracker.update(next_tensordict.get("reward"), next_tensordict.get("done"))
        self._counted.append(counted)
        if self.on_update is not None:
            self.on_update(self.tracker)
        return next_tensordict

    def take(self, steps: int) -> Tensor:
        """The counted masks of the last ``steps`` steps as ``[K, N, steps]`` (time last, as a
        collector batch), and forget them. Steps torchrl skipped (all lanes paused: the tracker
        had finished) are the last ones; they count nowhere."""
        counted = self._counted
        self._counted = []
        if len(counted) > steps:
            raise RuntimeError(f"{len(counted)} env steps tracked, expected at most {steps}")
        if len(counted) < steps:
            counted.extend([torch.zeros_like(self.tracker.active)] * (steps - len(counted)))
        if steps == 1:
            return counted[0][..., None]
        return torch.stack(counted, dim=-1)


# --- assessment -----------------------------------------------------------------------------------
@dataclass
class Assessment:
    """Greedy episodes of K individuals.

    returns: ``[K, E]`` float64 episode returns (start order; NaN beyond an individual's quota
        when quotas differ). lengths: ``[K, E]`` int64. frames: env steps on active lanes.
    """

    returns: Tensor
    lengths: Tensor
    frames: int

    @property
    def episodes(self) -> int:
        """Episodes completed, all individuals together."""
        return int((~self.returns.isnan()).sum())

    @property
    def mean(self) -> Tensor:
        """``[K]`` mean return (over each individual's own episodes)."""
        return self.returns.nanmean(dim=1)

    @property
    def std(self) -> Tensor:
        """``[K]`` standard deviation of the return (population std, ddof 0)."""
        centred = self.returns - self.mean[:, None]
        return centred.pow(2).nanmean(dim=1).sqrt()


def assess(
    env: EnvBase,
    policy: TensorDictModuleBase,
    n_episodes: int | Tensor,
    *,
    max_steps: int | None = None,
    direct: bool = True,
    observe: Callable[[np.ndarray, np.ndarray], None] | None = None,
) -> Assessment:
    """Run ``policy`` greedily on ``env`` until each individual has exactly its episodes.

    ``env``: batch size ``[K, N]`` (:func:`make_lanes`); it is fully reset first. ``policy``: reads
    ``"observation"`` ``[K, N, n]``, writes ``"action"`` ``[K, N]`` (a Box action space: ``[K, N,
    A]`` floats within the bounds, as :func:`~gp_torchrl.rl.actors.make_policy_actor` clips
    them); run under ``torch.no_grad()`` and ``ExplorationType.DETERMINISTIC``. ``n_episodes``:
    an int, or a ``[K]`` tensor of per-individual quotas (e.g. 0 for individuals that need no
    more episodes). N may be smaller or larger than the quota (see :class:`EpisodeTracker`).
    ``max_steps`` (optional) guards against envs without a time limit: ``RuntimeError`` if the
    quotas are not met within that many steps.

    ``direct`` (default): on a :func:`make_lanes` env, step its gymnasium vector env directly
    instead of through torchrl's ``step_and_maybe_reset`` (whose per-call overhead dominates
    narrow batches), with the accounting in numpy and, for a
    :func:`~gp_torchrl.rl.actors.make_policy_actor` policy around a Forest or a Linear GP
    ``ProgramBatch``, their compiled evaluator called on the numpy observations
    (:func:`_array_chain`): the same paused lanes, float32 observations and rewards, and the same
    episodes, returns and frames as the torchrl loop (``direct=False``; a test holds them
    equal), several times faster. Only the lanes that start another episode are reset (lanes
    done with their individual's quota are left for the next full reset). Any other env takes
    the torchrl loop.

    ``observe`` (optional): called before every step with the ``[K*N, n]`` float32
    observations and the ``[K, N]`` bool mask of the lanes that step on them (the states the
    policy visits in counted episodes, e.g. for DAgger); it must copy what it keeps.
    """
    k, n = lane_shape(env)
    on_cpu = env.device is None or env.device.type == "cpu"
    vec = lane_vector_env(env) if direct and on_cpu else None
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        if vec is not None:
            accounts = LaneAccounts(k, n, episode_quota(n_episodes, k))
            _assess_direct(vec, policy, accounts, k, n, max_steps, observe)
            return Assessment(returns=torch.from_numpy(accounts.returns),
                              lengths=torch.from_numpy(accounts.lengths),
                              frames=accounts.frames)
        tracker = EpisodeTracker(k, n, n_episodes, device=env.device or "cpu")
        _assess_torchrl(env, policy, tracker, max_steps, observe)
    return Assessment(
        returns=tracker.returns.cpu(), lengths=tracker.lengths.cpu(), frames=int(tracker.frames)
    )


def _check_steps(steps: int, max_steps: int | None) -> None:
    if max_steps is not None and steps >= max_steps:
        raise RuntimeError(f"assess: quotas not met after {max_steps} steps")


def _assess_torchrl(env: EnvBase, policy, tracker: EpisodeTracker, max_steps,
                    observe=None) -> None:
    steps = 0
    td = env.reset()
    while not tracker.finished:
        _check_steps(steps, max_steps)
        if observe is not None:
            observation = td["observation"]
            observe(observation.reshape(-1, observation.shape[-1]).cpu().numpy(),
                    tracker.active.cpu().numpy())
        td = policy(td)
        td.set("_step", tracker.active)  # frozen lanes are paused, not simulated
        td, td_next = env.step_and_maybe_reset(td)
        tracker.update(td["next", "reward"], td["next", "done"])
        td = td_next
        steps += 1


def _tensor_chain(policy):
    """``observation -> action`` as plain tensor calls, for a ``TensorDictSequential`` of plain
    one-key ``TensorDictModule`` s chained from ``"observation"`` to ``"action"`` (what
    :func:`~gp_torchrl.rl.actors.make_policy_actor` builds); None for any other policy.

    The modules are the policy's own, called in its order: the same computation without the
    tensordict reads and writes around each of them (most of a narrow step's cost)."""
    if type(policy) is not TensorDictSequential:
        return None
    modules, key = list(policy.module), "observation"
    for module in modules:
        if type(module) is not TensorDictModule or list(module.in_keys) != [key]:
            return None
        if len(module.out_keys) != 1:
            return None
        key = module.out_keys[0]
    if key != "action" or not modules:
        return None
    inner = [module.module for module in modules]

    def chain(observation: Tensor) -> Tensor:
        for module in inner:
            observation = module(observation)
        return observation

    return chain


# held equal to EpisodeTracker by tests/test_envs.py::test_tracker_exact_quota
class LaneAccounts:
    """:class:`EpisodeTracker`'s accounting (the same rules) in numpy, for :func:`assess`'s direct
    loop: on a few dozen lanes a numpy op costs a fraction of a torch op's call overhead, and the
    narrow steps of an assessment's last episodes are where its time goes. Returns and lengths are
    ``[K, E_max]`` (NaN / 0 where not complete); the direct-vs-torchrl test holds them equal."""

    def __init__(self, k: int, n: int, quota: np.ndarray, *, idle: bool = False):
        self.quota = quota  # [K] int64
        n_slots = int(quota.max()) if k else 0
        lane = np.broadcast_to(np.arange(n), (k, n))
        # idle: no lane starts an episode (a scheduler starts them, :meth:`start`)
        self.active = (lane < quota[:, None]) & (not idle)  # [K, N]
        self.slot = np.where(self.active, lane, n_slots)  # the episode slot each lane runs
        self.started = self.active.sum(1)
        self.completed = np.zeros(k, dtype=np.int64)
        self.lane_return = np.zeros((k, n), dtype=np.float64)
        self.steps = 0  # updates so far; a lane's episode length is steps - lane_start
        self.lane_start = np.zeros((k, n), dtype=np.int64)
        self.returns = np.full((k, n_slots), np.nan, dtype=np.float64)
        self.lengths = np.zeros((k, n_slots), dtype=np.int64)
        self.frames = 0
        self.n_active = int(self.active.sum())

    def update(self, reward: np.ndarray, done: np.ndarray) -> np.ndarray | None:
        """One step: ``reward`` (float32), ``done`` ``[K, N]``. Returns the ``[K, N]`` lanes that
        start a new episode (to be reset), or None when no counted episode ended."""
        active = self.active
        # (the few ops of a step where no episode ends: most steps, and on narrow steps each
        # numpy call counts; np.count_nonzero costs a fraction of ndarray.any)
        np.add(self.lane_return, reward, out=self.lane_return, where=active)
        self.steps += 1
        self.frames += self.n_active
        if not np.count_nonzero(done):
            return None
        ended = done & active
        if not np.count_nonzero(ended):
            return None
        rows, lanes = np.nonzero(ended)
        slots = self.slot[rows, lanes]
        self.returns[rows, slots] = self.lane_return[rows, lanes]
        self.lengths[rows, slots] = self.steps - self.lane_start[rows, lanes]
        self.completed += ended.sum(1)
        self.lane_return[ended] = 0.0
        rank = ended.cumsum(1) - 1  # rank of an ended lane among its individual's
        restart = ended & (rank < (self.quota - self.started)[:, None])
        self.lane_start[restart] = self.steps
        self.slot = np.where(restart, self.started[:, None] + rank, self.slot)
        self.started += restart.sum(1)
        self.active = (active & ~ended) | restart
        self.n_active = int(self.active.sum())
        return restart

    def start(self, rows: np.ndarray, lanes: np.ndarray) -> None:
        """Idle lanes ``(rows, lanes)`` start their individuals' next episodes (pairs sorted by
        row; an individual's lanes take its next episode slots in that order)."""
        first = np.searchsorted(rows, rows)  # the first pair of each row
        self.slot[rows, lanes] = self.started[rows] + np.arange(len(rows)) - first
        self.started += np.bincount(rows, minlength=len(self.started))
        self.lane_start[rows, lanes] = self.steps
        self.active = self.active.copy()  # (a mask handed out before stays as it was)
        self.active[rows, lanes] = True
        self.n_active = int(self.active.sum())


def episode_quota(n_episodes: int | Tensor, k: int) -> np.ndarray:
    """``[K]`` int64 quotas (as :class:`EpisodeTracker` takes them)."""
    quota = np.array(torch.as_tensor(n_episodes, dtype=torch.long).expand(k).cpu().numpy())
    if (quota < 0).any():
        raise ValueError(f"episode quotas must be >= 0, got {quota.tolist()}")
    return quota


def _array_chain(policy, n: int):
    """``[K*N, n]`` float32 numpy observations -> ``[K*N]`` numpy actions (``[K*N, A]`` for a
    Box policy), for the policy :func:`~gp_torchrl.rl.actors.make_policy_actor` builds around a
    module that binds a numpy evaluator (:meth:`Forest.numpy_forward
    <gp_torchrl.trees.forest.Forest.numpy_forward>`): the same actions as the actor's (argmax,
    or :class:`~gp_torchrl.rl.actors.ClipAction`'s clip), without a tensor per call. None for
    any other policy."""
    if _tensor_chain(policy) is None:
        return None
    from gp_torchrl.rl.actors import ArgmaxAction, ClipAction

    modules = [module.module for module in policy.module]
    if len(modules) != 2 or type(modules[1]) not in (ArgmaxAction, ClipAction):
        return None
    outputs = modules[0]
    if not hasattr(outputs, "numpy_forward"):
        return None
    forward = outputs.numpy_forward(n)
    if forward is None:
        return None
    if type(modules[1]) is ClipAction:
        clip = modules[1].numpy

        def clip_chain(observation: np.ndarray) -> np.ndarray:
            actions = forward(observation)
            return clip(actions.reshape(-1, actions.shape[-1]))

        return clip_chain

    def chain(observation: np.ndarray) -> np.ndarray:
        return ArgmaxAction.numpy(forward(observation)).reshape(-1)

    return chain


# held equal to _assess_torchrl by tests/test_envs.py::
# test_direct_assessment_equals_the_torchrl_loop, and to plain gymnasium by
# ::test_assess_matches_plain_gymnasium
def _assess_direct(vec: gym.vector.VectorEnv, policy, accounts: LaneAccounts, k: int, n: int,
                   max_steps, observe=None) -> None:
    """:func:`assess`'s loop on the vector env itself (what torchrl's loop does, minus its
    per-call machinery): a full reset, then per step the policy on a ``[K, N]`` tensordict (or,
    for a chain of plain modules, on the observation tensor itself, :func:`_tensor_chain`, or
    on the numpy array, :func:`_array_chain`), ``step`` with the paused lanes masked, and a
    partial reset of the lanes that start another episode. (A lane that ends its individual's
    last episode is not reset, as it is not simulated again before the next full reset: the
    same episodes as torchrl's loop, which resets it.)"""
    td = TensorDict({}, batch_size=[k, n])
    array_chain = _array_chain(policy, n)
    chain = None if array_chain is not None else _tensor_chain(policy)
    # (a CUDA policy: the CPU lanes' observations go to its device)
    tensor = next(iter([*policy.parameters(), *policy.buffers()]), None)
    policy_device = torch.device("cpu") if tensor is None else tensor.device
    action_shape = (k * n, *vec.single_action_space.shape)  # ([K*N]; a Box: [K*N, A])
    copy, vec.copy = vec.copy, False  # each observation is read before the next step
    try:
        obs, _ = vec.reset()
        steps, active = 0, None
        while accounts.n_active:
            _check_steps(steps, max_steps)
            if observe is not None:
                observe(obs.astype(np.float32, copy=False), accounts.active)
            if array_chain is not None:
                actions = array_chain(obs.astype(np.float32, copy=False))
            elif chain is not None:
                observation = torch.as_tensor(obs, dtype=torch.float32).reshape(k, n, -1)
                actions = chain(observation.to(policy_device)).reshape(action_shape)
                actions = actions.cpu().numpy()
            else:
                observation = torch.as_tensor(obs, dtype=torch.float32).reshape(k, n, -1)
                td.set("observation", observation.to(policy_device))
                actions = policy(td).get("action").reshape(action_shape).cpu().numpy()
            if vec.step_mask is None or accounts.active is not active:  # (set once per mask)
                active = accounts.active
                vec.step_mask = active.reshape(-1)
            obs, reward, terminated, truncated, _ = vec.step(actions)
            # rewards pass through float32 as torchrl's reward spec makes them
            restart = accounts.update(reward.astype(np.float32).reshape(k, n),
                                      (terminated | truncated).reshape(k, n))
            if restart is not None and np.count_nonzero(restart):
                vec.step_mask = None
                obs, _ = vec.reset(options={"reset_mask": restart.reshape(-1)})
            steps += 1
    finally:
        vec.step_mask, vec.copy = None, copy
