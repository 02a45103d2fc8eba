"""Env lanes: K individuals x N lanes each as one TorchRL env (construction, seeding, workers).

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
done). :func:`~gp_torchrl.rl.assessment.assess` sets it to the
:class:`~gp_torchrl.rl.assessment.EpisodeTracker`'s ``active`` mask, so lanes of individuals that
already have their episodes cost no simulator time. The episode accounting and the assessment on
these lanes are in :mod:`gp_torchrl.rl.assessment`.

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
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import concatenate
from tensordict import TensorDictBase
from torchrl.envs import BatchSizeTransform, EnvBase, GymWrapper, TransformedEnv

from gp_torchrl.rl.spaces import EnvSpaces, probe_spaces

__all__ = [
    "LANE_SEED_STRIDE",
    "EnvWorkerError",
    "lane_seeds",
    "lane_shape",
    "lane_vector_env",
    "make_lanes",
    "reseed",
    "seed_lanes",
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


def _check_spaces(env_id: str, max_episode_steps: int | None) -> EnvSpaces:
    """:func:`~gp_torchrl.rl.spaces.probe_spaces` (the one place that decides): a one-line
    ``SpaceError`` (a ``ValueError``) for an unknown id, an action space other than Discrete or
    a bounded flat Box, a non-flat observation space."""
    return probe_spaces(env_id, max_episode_steps=max_episode_steps)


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
    ``"action"`` ``[K, N]`` int64 (categorical) for a Discrete action space, ``[K, N, A]``
    float32 for a bounded flat Box of A dimensions (continuous control: the policy clips its
    actions to the bounds, :class:`~gp_torchrl.rl.actors.ClipAction`), ``("next", "reward")``
    ``[K, N, 1]``, ``"done"``/``"terminated"``/``"truncated"`` ``[K, N, 1]`` bool. Lane
    ``(k, j)`` is seeded with ``lane_seeds(seed, K*N)[k * N + j]``; the same seed gives
    identical trajectories.

    ``workers`` (W, ``env.workers``): 1 (default) steps every lane in this process; W > 1 splits
    the lanes into W contiguous shards stepped side by side, W - 1 in worker processes and the
    last in this one (:class:`_ShardedLaneVectorEnv`): the same lanes, seeds and arrays, so the
    same results on every W. Close the env (``env.close()``) to end the workers.

    Raises ``ValueError`` (one line; :class:`~gp_torchrl.rl.spaces.SpaceError` for the env) for
    an unknown id, an action space other than Discrete or a bounded flat Box, a non-flat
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
        k, n = lane_shape(env)
        seeds = lane_seeds(seed, n) * k  # lanes are individual-major: lane k * N + j
    else:
        seeds = lane_seeds(seed, vec.num_envs)
    seed_lanes(env, seeds)


def seed_lanes(env: EnvBase, seeds: list[int]) -> None:
    """Make the next reset of lane ``i`` of ``env`` (:func:`make_lanes`) use ``seeds[i]`` (one
    seed per lane, in the flat lane order)."""
    vec = env.base_env._env if isinstance(env, TransformedEnv) else env._env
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


def _shard_env(factories, lo: int, hi: int, views) -> _LaneSyncVectorEnv:
    """The lanes ``[lo, hi)`` as a :class:`_LaneSyncVectorEnv` whose observation array is the
    shard's slice of the shared one (gymnasium writes observations in place, so the parent reads
    every write as it reads an in-process vector env's own array)."""
    vec = _LaneSyncVectorEnv(factories, autoreset_mode=AutoresetMode.DISABLED, copy=False)
    vec._observations = views[0][lo:hi]
    return vec


def _serve(vec: _LaneSyncVectorEnv, command: str, args, views, lo: int, hi: int) -> None:
    """One command on a shard's lanes ``[lo, hi)``, in a worker or in the parent's own shard:
    rewards, terminations and truncations are copied into the shared arrays after each step."""
    _, actions, rewards, terminations, truncations, mask = views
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
    else:
        raise ValueError(f"unknown lane command {command!r}")


def _lane_worker(conn, inherited, factories, lo: int, hi: int, buffers, parent: int) -> None:
    """One env worker: the shard ``[lo, hi)`` (:func:`_shard_env`), commands over ``conn``
    (:func:`_serve`), an answer to each but ``seeds`` (the next command's answer follows it)."""
    for other in inherited:  # (the parent's ends of every pipe: only the parent holds them)
        other.close()
    torch.set_num_threads(1)
    views = _buffer_views(buffers)
    try:
        vec = _shard_env(factories, lo, hi, views)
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
        if command == "close":
            vec.close()
            conn.send(("ok",))
            return
        try:
            _serve(vec, command, args, views, lo, hi)
        except Exception as error:  # noqa: BLE001 (reported to the parent, which raises)
            conn.send(("error", type(error).__name__, str(error)))
            continue
        if command != "seeds":
            conn.send(("ok",))


def _buffer_views(buffers):
    """numpy views of the shared arrays ``(raw, dtype, shape)``."""
    return [np.frombuffer(raw, dtype=dtype).reshape(shape) for raw, dtype, shape in buffers]


class _ShardedLaneVectorEnv(gym.vector.VectorEnv):
    """The lanes of a :class:`_LaneSyncVectorEnv` in W shards (``env.workers``): W - 1 worker
    processes and this process.

    The L lanes are split into W contiguous shards (:func:`_shard_bounds`), each a
    :class:`_LaneSyncVectorEnv` of the same seeded lane factories; the first W - 1 each in its
    own process (forked, ``torch.set_num_threads(1)``), the last (the smallest) in this one,
    which steps it while the workers step theirs instead of waiting idle for them. So lane i is
    the same gymnasium env, seeded alike, on every W, and every step, reset, pause mask and
    reseed gives the arrays an in-process one gives. Actions, observations, rewards,
    terminations, truncations and the pause mask live in shared memory; a command goes to
    every worker at once, this process serves its own shard, then waits for the workers. A
    shard whose lanes are all paused is not stepped (its lanes show what a paused lane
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
        action = self.single_action_space  # (Discrete: int64 indices; Box: [n, A] floats)
        action_item = ((n,), np.int64) if isinstance(action, gym.spaces.Discrete) else (
            (n, *action.shape), action.dtype)
        specs = [((n, *space.shape), space.dtype), action_item, ((n,), np.float64),
                 ((n,), np.bool_), ((n,), np.bool_), ((n,), np.bool_)]
        self._buffers = [(context.RawArray("b", max(1, int(np.prod(shape)) *
                                                    np.dtype(dtype).itemsize)), dtype, shape)
                         for shape, dtype in specs]
        self._views = _buffer_views(self._buffers)
        (self._observations, self._actions, self._rewards, self._terminations,
         self._truncations, self._mask) = self._views
        self._conns, self._processes = [], []
        self._local = None  # (the last shard, stepped in this process)
        try:
            for lo, hi in self.bounds[:-1]:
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
            lo, hi = self.bounds[-1]
            self._local = _shard_env(factories[lo:hi], lo, hi, self._views)
            self._mask_sent.append(False)
            self._wait(range(len(self._conns)))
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

    def _run(self, messages: dict[int, tuple]) -> None:
        """``messages[w]`` to shard ``w`` for each shard given: the workers' sent first, then
        this process serves its own shard (the last) while they work, then waits for them (also
        when its own shard raised, so that no answer is left in a pipe)."""
        local = len(self._conns)
        for w, message in messages.items():
            if w != local:
                self._send(w, *message)
        failure = None
        if local in messages:
            lo, hi = self.bounds[local]
            command, *args = messages[local]
            try:
                _serve(self._local, command, args, self._views, lo, hi)
            except Exception as error:  # noqa: BLE001 (raised once the workers answered)
                failure = error
        self._wait([w for w in messages if w != local and messages[w][0] != "seeds"])
        if failure is not None:
            raise failure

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
        self._run({w: ("seeds", list(seeds[lo:hi])) for w, (lo, hi) in enumerate(self.bounds)})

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
        self._run({w: ("reset", seeds[w], reset_mask is not None)
                   for w, (lo, hi) in enumerate(self.bounds)
                   if reset_mask is None or reset_mask[lo:hi].any()})
        if self._step_mask is not None:  # (the shared mask held the reset mask: send it again)
            self.step_mask = self._step_mask
        observations = self._observations
        return (observations.copy() if self.copy else observations), {}

    def step(self, actions):
        if self.closed:
            raise RuntimeError("step on a closed vector env")
        self._actions[:] = actions
        mask = self._step_mask
        messages = {}
        for w, (lo, hi) in enumerate(self.bounds):
            if mask is not None and not self._shard_active[w]:
                self._rewards[lo:hi] = 0.0  # (what a paused lane returns)
                self._terminations[lo:hi] = False
                self._truncations[lo:hi] = False
                continue
            how = "keep" if self._mask_sent[w] else ("all" if mask is None else "mask")
            self._mask_sent[w] = True
            messages[w] = ("step", how)
        self._run(messages)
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
        if self._local is not None:
            self._local.close()

    def worker_pids(self) -> list[int]:
        return [process.pid for process in self._processes]


# --- the lanes' vector env, for the direct loops ----------------------------------------------
def lane_shape(env: EnvBase) -> tuple[int, int]:
    """``(K, N)`` of an env of batch size ``[K, N]``; ``ValueError`` for any other."""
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
