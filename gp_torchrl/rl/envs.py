"""Env lanes: K individuals x N lanes each as one TorchRL env, exact episode accounting, assessment.

"The population is the batch": :func:`make_lanes` builds one TorchRL env of batch size ``[K, N]``
(individual k owns lanes ``[k, :]``) around one in-process gymnasium ``SyncVectorEnv`` of K*N
sub-envs. Lane ``(k, j)`` is sub-env ``i = k * N + j`` (row-major), so the ``[K, N]`` view and the
flat ``[K*N]`` view are the same memory order.

Autoreset, termination and truncation (torchrl 0.14.1, gymnasium >= 1.1)
------------------------------------------------------------------------
* gymnasium's default vector autoreset mode, ``NEXT_STEP``, resets a finished sub-env on the *next*
  ``step`` call and returns a bogus transition there (reset observation, reward 0, action ignored).
  torchrl's ``GymWrapper`` refuses it (``RuntimeError: The auto-reset mode must be one of
  SAME_STEP or DISABLED``).
* ``SAME_STEP`` is accepted: gymnasium resets inside ``step`` and puts the true last observation in
  ``info["final_obs"]``; torchrl then adds a ``VecGymEnvTransform`` (plus an info reader looping
  over lanes) that swaps it back into ``("next", "observation")``. It is slower and breaks under a
  ``BatchSizeTransform`` reshape (batch-size mismatch in ``_complete_done``).
* ``DISABLED`` (used here; torchrl calls it "preferred") makes torchrl's own partial-reset
  mechanism do the work: ``env.step`` returns the true transition with per-lane
  ``("next", "terminated")``, ``("next", "truncated")`` (``TimeLimit``) and
  ``("next", "done") = terminated | truncated``; ``env.step_and_maybe_reset`` (used by
  ``env.rollout`` and the collectors) then calls ``reset`` with a ``"_reset"`` mask, which
  ``GymWrapper`` hands to ``SyncVectorEnv.reset(options={"reset_mask": ...})``, so only the done
  lanes are reset and the *next* root tensordict starts their new episode. No transition is ever
  a reset transition. Calling ``env.step`` twice without a reset in between on a done lane is an
  error in gymnasium (an assertion), as it should be.

Paused lanes
------------
torchrl's partial-step key ``"_step"`` (a ``[K, N]`` bool entry of the input tensordict) is
honoured: lanes where it is False are not simulated for that step (same observation, reward 0, not
done). :func:`assess` sets it to the :class:`EpisodeTracker`'s ``active`` mask, so lanes of
individuals that already have their episodes cost no simulator time.

Seeds
-----
Lane i gets the seed ``seed * LANE_SEED_STRIDE + i`` (:func:`lane_seeds`), applied at its first
reset (a small gymnasium wrapper), later resets continue each lane's own generator, as a plain
gymnasium loop ``env.reset(seed=s); env.reset(); ...`` would. Distinct seeds give disjoint lane
seeds as long as K*N < ``LANE_SEED_STRIDE``. (``env.set_seed(s)`` still works the torchrl way: it
reseeds the vector env with ``s + i`` for sub-env i.)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from copy import deepcopy
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import concatenate
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import Tensor
from torchrl.envs import BatchSizeTransform, EnvBase, GymWrapper, Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = [
    "LANE_SEED_STRIDE",
    "Assessment",
    "EnvWorkerError",
    "EpisodeTracker",
    "LaneAccounts",
    "TrackEpisodes",
    "assess",
    "episode_quota",
    "lane_seeds",
    "lane_vector_env",
    "make_lanes",
    "reseed",
]

LANE_SEED_STRIDE = 1_000_003  # a prime; lane seeds of different base seeds never overlap


# --- building the lanes ---------------------------------------------------------------------------
def lane_seeds(seed: int, n_lanes: int) -> list[int]:
    """The seeds of ``n_lanes`` lanes built with base ``seed``: ``seed * LANE_SEED_STRIDE + i``."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if not 0 < n_lanes < LANE_SEED_STRIDE:
        raise ValueError(f"need 0 < number of lanes < {LANE_SEED_STRIDE}, got {n_lanes}")
    return [seed * LANE_SEED_STRIDE + i for i in range(n_lanes)]


class _SeedFirstReset(gym.Wrapper):
    """Uses ``seed`` for the first ``reset()`` that is called without one."""

    def __init__(self, env: gym.Env, seed: int):
        super().__init__(env)
        self._pending_seed: int | None = seed
        self.step = env.step  # (steps go straight to the env: one call less per lane-step)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is None:
            seed = self._pending_seed
        self._pending_seed = None
        return self.env.reset(seed=seed, options=options)


class _MakeLane:
    """A picklable factory for one seeded lane (``SyncVectorEnv`` wants callables)."""

    def __init__(self, env_id: str, seed: int, max_episode_steps: int | None):
        self.env_id, self.seed, self.max_episode_steps = env_id, seed, max_episode_steps

    def __call__(self) -> gym.Env:
        env = gym.make(self.env_id, max_episode_steps=self.max_episode_steps)
        return _SeedFirstReset(env, self.seed)


class _LaneSyncVectorEnv(SyncVectorEnv):
    """A ``SyncVectorEnv`` (autoreset ``DISABLED``) that can pause lanes.

    While ``step_mask`` (``[n_lanes]`` bool numpy array) is set, ``step`` only steps the lanes where
    it is True; a paused lane keeps its observation and returns reward 0, not terminated, not
    truncated. This is what keeps frozen lanes (individuals past their episode quota) from
    costing simulator time. The mask is read when it is set (a loop that keeps one mask for
    many steps sets it once); to change it, set a new one.
    """

    _step_mask: np.ndarray | None = None
    _step_lanes: list[int] | None = None  # the lanes the mask steps; None: all of them
    _obs_filled = False

    @property
    def step_mask(self) -> np.ndarray | None:
        return self._step_mask

    @step_mask.setter
    def step_mask(self, mask: np.ndarray | None) -> None:
        self._step_mask = mask
        lanes = None if mask is None else np.flatnonzero(mask)
        self._step_lanes = None if lanes is None or len(lanes) == mask.size else lanes.tolist()

    def reset(self, *, seed=None, options=None):
        if not self._obs_filled:  # a masked reset restacks every lane, also one never reset
            space = self.single_observation_space
            self._env_obs = [np.zeros(space.shape, space.dtype) if obs is None else obs
                             for obs in self._env_obs]
            self._obs_filled = True
        return super().reset(seed=seed, options=options)

    def step(self, actions):
        lanes = self._step_lanes
        if lanes is None:
            return super().step(actions)
        # the paused lanes: reward 0, not terminated, not truncated, their observation kept
        self._rewards.fill(0.0)
        self._terminations.fill(False)
        self._truncations.fill(False)
        infos: dict[str, Any] = {}
        # a Box observation is written row by row, only for the lanes that stepped, rather than
        # restacked for all lanes
        rows = isinstance(self.single_observation_space, gym.spaces.Box)
        for i in lanes:
            if self._autoreset_envs[i]:
                raise AssertionError("step on a done lane without a reset")
            (
                self._env_obs[i],
                self._rewards[i],
                self._terminations[i],
                self._truncations[i],
                env_info,
            ) = self.envs[i].step(actions[i])
            if env_info:
                infos = self._add_info(infos, env_info, i)
            if rows:
                self._observations[i] = self._env_obs[i]
        if not rows:
            self._observations = concatenate(
                self.single_observation_space, self._env_obs, self._observations
            )
        self._autoreset_envs = np.logical_or(self._terminations, self._truncations)
        if not self.copy:  # (the direct assessment loop reads them before the next step)
            return (self._observations, self._rewards, self._terminations, self._truncations,
                    infos)
        return (
            deepcopy(self._observations),
            np.copy(self._rewards),
            np.copy(self._terminations),
            np.copy(self._truncations),
            infos,
        )


class _LaneGymWrapper(GymWrapper):
    """``GymWrapper`` honouring torchrl's partial-step key ``"_step"`` (``[*batch]`` bool).

    ``EnvBase.step`` leaves ``"_step"`` to batch-locked envs; here it becomes the vector env's
    ``step_mask``: lanes where it is False are paused (not simulated) for that step.
    """

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get("_step", None)
        self._env.step_mask = None if mask is None else mask.reshape(-1).cpu().numpy()
        try:
            return super()._step(tensordict)
        finally:
            self._env.step_mask = None


class _Unflatten:
    """``[K*N] -> [K, N]`` reshape of data or specs (a class, so the env stays picklable)."""

    def __init__(self, k: int, n: int):
        self.k, self.n = k, n

    def __call__(self, data):
        return data.reshape(self.k, self.n)


class _LaneBatchSize(BatchSizeTransform):
    """``BatchSizeTransform`` ``[K*N] -> [K, N]`` with the env batch size computed once.

    (The base class recomputes it, on a meta tensor, each time ``env.batch_size`` is read:
    several times per step.)
    """

    def __init__(self, k: int, n: int):
        super().__init__(reshape_fn=_Unflatten(k, n))
        self._lane_batch_size = torch.Size([k, n])

    def transform_env_batch_size(self, batch_size: torch.Size) -> torch.Size:
        return self._lane_batch_size


def _check_spaces(env_id: str, max_episode_steps: int | None) -> None:
    """One-line ``ValueError``: unknown id, non-discrete action space, non-flat observations."""
    try:
        probe = gym.make(env_id, max_episode_steps=max_episode_steps)
    except gym.error.Error as err:
        message = " ".join(str(err).split())  # one line
        raise ValueError(f"unknown Gymnasium environment {env_id!r}: {message}") from None
    action_space, obs_space = probe.action_space, probe.observation_space
    probe.close()
    if not isinstance(action_space, gym.spaces.Discrete):
        raise ValueError(
            f"{env_id} has the action space {action_space}: only discrete (Discrete) action spaces "
            f"are supported"
        )
    if int(action_space.start) != 0:
        raise ValueError(f"{env_id}: Discrete action space must start at 0, got {action_space}")
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
        raise ValueError(
            f"{env_id} has the observation space {obs_space}: only flat Box observations are "
            f"supported"
        )


def make_lanes(
    env_id: str,
    n_individuals: int,
    lanes_per_individual: int,
    *,
    seed: int,
    max_episode_steps: int | None = None,
    device: str | torch.device = "cpu",
    workers: int = 1,
) -> EnvBase:
    """One TorchRL env of batch size ``[K, N]`` = (``n_individuals``, ``lanes_per_individual``).

    A ``GymWrapper`` around a gymnasium ``SyncVectorEnv`` of K*N ``gymnasium.make(env_id,
    max_episode_steps=...)`` envs in autoreset mode ``DISABLED`` (see the module docstring),
    reshaped by a ``BatchSizeTransform``. Keys: ``"observation"`` ``[K, N, n]`` float32,
    ``"action"`` ``[K, N]`` int64 (categorical), ``("next", "reward")`` ``[K, N, 1]``,
    ``"done"``/``"terminated"``/``"truncated"`` ``[K, N, 1]`` bool. Lane ``(k, j)`` is seeded with
    ``lane_seeds(seed, K*N)[k * N + j]``; the same seed gives identical trajectories.

    ``workers`` (W, ``env.workers``): 1 (default) steps every lane in this process; W > 1 splits
    the lanes into W contiguous shards, each stepped in its own worker process
    (:class:`_ShardedLaneVectorEnv`): the same lanes, seeds and arrays, so the same results on
    every W. Close the env (``env.close()``) to end the workers.

    Raises ``ValueError`` (one line) for an unknown id, a non-discrete action space, a non-flat
    observation space or impossible sizes.
    """
    if n_individuals < 1 or lanes_per_individual < 1:
        raise ValueError(
            f"need n_individuals >= 1 and lanes_per_individual >= 1, got {n_individuals} and "
            f"{lanes_per_individual}"
        )
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"env.workers must be an integer >= 1, got {workers!r}")
    _check_spaces(env_id, max_episode_steps)
    n_lanes = n_individuals * lanes_per_individual
    seeds = lane_seeds(seed, n_lanes)
    factories = [_MakeLane(env_id, s, max_episode_steps) for s in seeds]
    if workers > 1:
        vec = _ShardedLaneVectorEnv(factories, workers)
    else:
        vec = _LaneSyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED)
    base = _LaneGymWrapper(vec, categorical_action_encoding=True, device=device)
    return TransformedEnv(base, _LaneBatchSize(n_individuals, lanes_per_individual))


def reseed(env: EnvBase, seed: int, *, common: bool = False) -> None:
    """Make the next reset of every lane of ``env`` (:func:`make_lanes`) use the seeds
    ``lane_seeds(seed, K*N)``, as if the lanes had just been built with ``seed``.

    The run loop calls this before each training or assessment call with a seed derived from
    the run seed and a call counter, so that a run resumed from a checkpoint replays exactly the
    episodes of an uninterrupted run (no env generator state needs to be saved).

    ``common=True``: common random numbers. Lane ``j`` of every individual gets the seed
    ``lane_seeds(seed, N)[j]``, so all K individuals start from the same states (paired
    comparisons).
    """
    vec = env.base_env._env if isinstance(env, TransformedEnv) else env._env
    if common:
        k, n = _lane_shape(env)
        seeds = lane_seeds(seed, n) * k  # lanes are individual-major: lane k * N + j
    else:
        seeds = lane_seeds(seed, vec.num_envs)
    if isinstance(vec, _ShardedLaneVectorEnv):
        vec.set_pending_seeds(seeds)
        return
    for lane, lane_seed in zip(vec.envs, seeds, strict=True):
        lane._pending_seed = lane_seed


# --- lanes in worker processes (env.workers) ------------------------------------------------------
class EnvWorkerError(RuntimeError):
    """An env worker process died (or failed): the run stops; its checkpoint resumes it."""


def _shard_bounds(n_lanes: int, workers: int) -> list[tuple[int, int]]:
    """``workers`` contiguous shards of ``n_lanes`` lanes (the first ``n_lanes % workers`` one
    lane larger; never an empty shard)."""
    workers = min(workers, n_lanes)
    size, extra = divmod(n_lanes, workers)
    bounds, lo = [], 0
    for w in range(workers):
        hi = lo + size + (w < extra)
        bounds.append((lo, hi))
        lo = hi
    return bounds


def _lane_worker(conn, inherited, factories, lo: int, hi: int, buffers, parent: int) -> None:
    """One env worker: the lanes ``[lo, hi)`` as a :class:`_LaneSyncVectorEnv` whose observation
    array is the shard's slice of the shared one (so the parent reads every write, as it reads
    an in-process vector env's own array); rewards, terminations and truncations are copied
    into the shared arrays after each step. Commands come over ``conn``."""
    for other in inherited:  # (the parent's ends of every pipe: only the parent holds them)
        other.close()
    torch.set_num_threads(1)
    obs, actions, rewards, terminations, truncations, mask = _buffer_views(buffers)
    try:
        vec = _LaneSyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED, copy=False)
        vec._observations = obs[lo:hi]  # (gymnasium writes observations in place)
    except Exception as error:  # noqa: BLE001 (reported to the parent, which raises)
        conn.send(("error", type(error).__name__, str(error)))
        return
    conn.send(("ok",))
    while True:
        if not conn.poll(1.0):
            if os.getppid() != parent:  # the parent was killed: nobody will ask again
                return
            continue
        try:
            command, *args = conn.recv()
        except EOFError:
            return
        try:
            if command == "step":
                if args[0] == "mask":
                    vec.step_mask = mask[lo:hi].copy()
                elif args[0] == "all":
                    vec.step_mask = None
                _, reward, terminated, truncated, _ = vec.step(actions[lo:hi])
                rewards[lo:hi] = reward
                terminations[lo:hi] = terminated
                truncations[lo:hi] = truncated
            elif command == "reset":
                seed, masked = args
                vec.step_mask = None
                options = {"reset_mask": mask[lo:hi].copy()} if masked else None
                vec.reset(seed=seed, options=options)
                terminations[lo:hi] = vec._terminations
                truncations[lo:hi] = vec._truncations
            elif command == "seeds":
                for lane, seed in zip(vec.envs, args[0], strict=True):
                    lane._pending_seed = seed
                continue  # (no answer: the next command's answer follows it in order)
            elif command == "close":
                vec.close()
                conn.send(("ok",))
                return
            conn.send(("ok",))
        except Exception as error:  # noqa: BLE001 (reported to the parent, which raises)
            conn.send(("error", type(error).__name__, str(error)))


def _buffer_views(buffers):
    """numpy views of the shared arrays ``(raw, dtype, shape)``."""
    return [np.frombuffer(raw, dtype=dtype).reshape(shape) for raw, dtype, shape in buffers]


class _ShardedLaneVectorEnv(gym.vector.VectorEnv):
    """The lanes of a :class:`_LaneSyncVectorEnv` in W worker processes (``env.workers``).

    The L lanes are split into W contiguous shards (:func:`_shard_bounds`), each a
    :class:`_LaneSyncVectorEnv` of the same seeded lane factories in its own process (forked,
    ``torch.set_num_threads(1)``), so lane i is the same gymnasium env, seeded alike, on every
    W, and every step, reset, pause mask and reseed gives the arrays an in-process one gives.
    Actions, observations, rewards, terminations, truncations and the pause mask live in
    shared memory; a command goes to every shard at once and the parent waits for all of them.
    A shard whose lanes are all paused is not asked to step (its lanes show what a paused lane
    shows). The same interface as :class:`_LaneSyncVectorEnv` (``step_mask``, ``copy``,
    ``num_envs``, masked resets), so the direct loops and torchrl's ``GymWrapper`` take it as
    they take that one. A worker that dies raises :class:`EnvWorkerError` (never a hang).
    """

    def __init__(self, factories: list, workers: int):
        import multiprocessing as mp

        probe = factories[0]()
        self.single_observation_space = probe.observation_space
        self.single_action_space = probe.action_space
        probe.close()
        self.num_envs = len(factories)
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.autoreset_mode = AutoresetMode.DISABLED
        self.metadata = {"autoreset_mode": AutoresetMode.DISABLED}
        self.copy = True
        self.closed = False
        self._step_mask: np.ndarray | None = None
        self._mask_sent: list[bool] = []
        self.bounds = _shard_bounds(self.num_envs, workers)
        context = mp.get_context("fork")  # (no re-import: the lane factories are inherited)
        space, n = self.single_observation_space, self.num_envs
        specs = [((n, *space.shape), space.dtype), ((n,), np.int64), ((n,), np.float64),
                 ((n,), np.bool_), ((n,), np.bool_), ((n,), np.bool_)]
        self._buffers = [(context.RawArray("b", max(1, int(np.prod(shape)) *
                                                    np.dtype(dtype).itemsize)), dtype, shape)
                         for shape, dtype in specs]
        (self._observations, self._actions, self._rewards, self._terminations,
         self._truncations, self._mask) = _buffer_views(self._buffers)
        self._conns, self._processes = [], []
        try:
            for lo, hi in self.bounds:
                mine, theirs = context.Pipe()
                process = context.Process(
                    target=_lane_worker, daemon=True, name=f"gp_torchrl-lanes-{lo}-{hi}",
                    args=(theirs, [*self._conns, mine], factories[lo:hi], lo, hi,
                          self._buffers, os.getpid()))
                process.start()
                theirs.close()
                self._conns.append(mine)
                self._processes.append(process)
                self._mask_sent.append(False)
            self._wait(range(len(self.bounds)))
        except BaseException:
            self.close()
            raise

    # (the workers' answers) ------------------------------------------------------------------
    def _wait(self, shards) -> None:
        failure = None
        for w in shards:
            answer = self._answer(w)
            if answer[0] == "error" and failure is None:
                failure = answer
        if failure is not None:
            _, name, message = failure
            error = AssertionError if name == "AssertionError" else RuntimeError
            raise error(f"env worker: {name}: {message}" if error is RuntimeError else message)

    def _answer(self, w: int):
        conn, process = self._conns[w], self._processes[w]
        while True:
            try:
                if conn.poll(0.5):
                    return conn.recv()
            except (EOFError, OSError):
                pass
            else:
                if process.is_alive():
                    continue
            process.join(1.0)
            lo, hi = self.bounds[w]
            self.close()
            raise EnvWorkerError(f"env worker {w} (lanes {lo}-{hi - 1}, pid {process.pid}) died "
                                 f"(exit code {process.exitcode})")

    def _send(self, w: int, *message) -> None:
        try:
            self._conns[w].send(message)
        except (BrokenPipeError, OSError):
            self._answer(w)  # (it died: raises)

    # (the vector env interface) --------------------------------------------------------------
    @property
    def step_mask(self) -> np.ndarray | None:
        return self._step_mask

    @step_mask.setter
    def step_mask(self, mask: np.ndarray | None) -> None:
        self._step_mask = mask
        if mask is not None:
            self._mask[:] = mask
            self._shard_active = [bool(self._mask[lo:hi].any()) for lo, hi in self.bounds]
        self._mask_sent = [False] * len(self.bounds)

    def set_pending_seeds(self, seeds: list[int]) -> None:
        """The seeds of every lane's next reset (:func:`reseed`)."""
        for w, (lo, hi) in enumerate(self.bounds):
            self._send(w, "seeds", list(seeds[lo:hi]))

    def reset(self, *, seed=None, options=None):
        if self.closed:
            raise RuntimeError("reset on a closed vector env")
        reset_mask = None if options is None else options.pop("reset_mask", None)
        if options:
            raise ValueError(f"reset options other than reset_mask are not supported: {options}")
        if seed is None or isinstance(seed, int):
            seeds = [None if seed is None else seed + lo for lo, _ in self.bounds]
        else:
            seeds = [list(seed[lo:hi]) for lo, hi in self.bounds]
        if reset_mask is not None:
            reset_mask = np.asarray(reset_mask)
            if reset_mask.shape != (self.num_envs,) or reset_mask.dtype != np.bool_:
                raise ValueError(f"reset_mask must be a ({self.num_envs},) bool array")
            if not reset_mask.any():
                raise ValueError("reset_mask must contain at least one True value")
            self._mask[:] = reset_mask
        shards = [w for w, (lo, hi) in enumerate(self.bounds)
                  if reset_mask is None or reset_mask[lo:hi].any()]
        for w in shards:
            self._send(w, "reset", seeds[w], reset_mask is not None)
        self._wait(shards)
        if self._step_mask is not None:  # (the shared mask held the reset mask: send it again)
            self.step_mask = self._step_mask
        observations = self._observations
        return (observations.copy() if self.copy else observations), {}

    def step(self, actions):
        if self.closed:
            raise RuntimeError("step on a closed vector env")
        self._actions[:] = actions
        mask = self._step_mask
        shards = []
        for w, (lo, hi) in enumerate(self.bounds):
            if mask is not None and not self._shard_active[w]:
                self._rewards[lo:hi] = 0.0  # (what a paused lane returns)
                self._terminations[lo:hi] = False
                self._truncations[lo:hi] = False
                continue
            how = "keep" if self._mask_sent[w] else ("all" if mask is None else "mask")
            self._mask_sent[w] = True
            self._send(w, "step", how)
            shards.append(w)
        self._wait(shards)
        arrays = (self._observations, self._rewards, self._terminations, self._truncations)
        if self.copy:
            arrays = tuple(array.copy() for array in arrays)
        return (*arrays, {})

    def close(self, **kwargs) -> None:
        if self.closed:
            return
        self.closed = True
        for conn, process in zip(self._conns, self._processes, strict=True):
            if process.is_alive():
                try:
                    conn.send(("close",))
                    if conn.poll(5.0):
                        conn.recv()
                except (BrokenPipeError, EOFError, OSError):
                    pass
            process.join(1.0)
            if process.is_alive():
                process.terminate()
                process.join(1.0)
            conn.close()

    def worker_pids(self) -> list[int]:
        return [process.pid for process in self._processes]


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


def _lane_shape(env: EnvBase) -> tuple[int, int]:
    if len(env.batch_size) != 2:
        raise ValueError(f"expected an env of batch size [K, N], got {list(env.batch_size)}")
    return int(env.batch_size[0]), int(env.batch_size[1])


def lane_vector_env(env: EnvBase) -> _LaneSyncVectorEnv | _ShardedLaneVectorEnv | None:
    """The gymnasium vector env under a :func:`make_lanes` env, None for any other env (e.g.
    one with more transforms, which the direct loop would bypass)."""
    if not (isinstance(env, TransformedEnv) and type(env.transform) is _LaneBatchSize):
        return None
    base = env.base_env
    if isinstance(base, _LaneGymWrapper) and isinstance(
            base._env, (_LaneSyncVectorEnv, _ShardedLaneVectorEnv)):
        return base._env
    return None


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
    ``"observation"`` ``[K, N, n]``, writes ``"action"`` ``[K, N]``; run under ``torch.no_grad()``
    and ``ExplorationType.DETERMINISTIC``. ``n_episodes``: an int, or a ``[K]`` tensor of per-
    individual quotas (e.g. 0 for individuals that need no more episodes). N may be smaller or
    larger than the quota (see :class:`EpisodeTracker`). ``max_steps`` (optional) guards against
    envs without a time limit: ``RuntimeError`` if the quotas are not met within that many steps.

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
    k, n = _lane_shape(env)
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
    """``[K*N, n]`` float32 numpy observations -> ``[K*N]`` numpy actions, for the policy
    :func:`~gp_torchrl.rl.actors.make_policy_actor` builds around a module that binds a numpy
    evaluator (:meth:`Forest.numpy_forward <gp_torchrl.trees.forest.Forest.numpy_forward>`): the
    same actions as the actor's, without a tensor per call. None for any other policy."""
    if _tensor_chain(policy) is None:
        return None
    from gp_torchrl.rl.actors import ArgmaxAction

    modules = [module.module for module in policy.module]
    if len(modules) != 2 or type(modules[1]) is not ArgmaxAction:
        return None
    outputs = modules[0]
    if not hasattr(outputs, "numpy_forward"):
        return None
    forward = outputs.numpy_forward(n)
    if forward is None:
        return None

    def chain(observation: np.ndarray) -> np.ndarray:
        return ArgmaxAction.numpy(forward(observation)).reshape(-1)

    return chain


def _assess_direct(vec: _LaneSyncVectorEnv, policy, accounts: LaneAccounts, k: int, n: int,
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
                actions = chain(observation.to(policy_device)).reshape(-1).cpu().numpy()
            else:
                observation = torch.as_tensor(obs, dtype=torch.float32).reshape(k, n, -1)
                td.set("observation", observation.to(policy_device))
                actions = policy(td).get("action").reshape(-1).cpu().numpy()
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
