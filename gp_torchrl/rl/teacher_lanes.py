"""The env lanes of a teacher's training (:mod:`gp_torchrl.rl.teacher_train`) and its greedy
measures: :class:`TeacherRun` (its seed stream and frame counts).

The training env of ``n`` lanes is one process's vectorised env (``env.workers`` = 1), or with
W > 1 a TorchRL ``ParallelEnv`` of W worker processes, each stepping one vectorised shard of
``n / W`` contiguous lanes (``n`` must be a multiple of W: the ``ParallelEnv`` stacks shards of
one batch size; :func:`check_shards`). Lane ``i`` gets the seed ``lane_seeds(seed, n)[i]`` on
every W and the ``ParallelEnv``'s ``[W, *shard]`` batch is reshaped to the one-process batch, so
the collector's batches, the policy's random draws and the teacher are the same on every W.
Greedy measures stay in this process.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torch import nn
from torchrl.envs import BatchSizeTransform, GymWrapper, ParallelEnv, TransformedEnv

from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.rl.assessment import assess
from gp_torchrl.rl.envs import lane_seeds, make_lanes, reseed, seed_lanes
from gp_torchrl.rl.teacher import TeacherError

MEASURE_LANES = 50


def check_shards(n_lanes: int, workers: int, what: str = "teacher.envs") -> None:
    """A one-line :class:`TeacherError` unless ``n_lanes`` split into ``workers`` equal shards."""
    if workers > 1 and n_lanes % workers:
        raise TeacherError(f"{what}={n_lanes} lanes do not split into env.workers={workers} "
                           f"equal shards (TorchRL's ParallelEnv stacks shards of one batch "
                           f"size): make {what} a multiple of env.workers, or env.workers=1")


class _SeedFirstReset(gym.Wrapper):
    """Uses ``seed`` for the first ``reset()`` that is called without one."""

    def __init__(self, env: gym.Env, seed: int):
        super().__init__(env)
        self._pending_seed: int | None = seed

    def reset(self, *, seed=None, options=None):
        seed, self._pending_seed = (self._pending_seed if seed is None else seed), None
        return self.env.reset(seed=seed, options=options)


def _box_vector(env_id: str, seeds: list[int], max_episode_steps: int | None) -> SyncVectorEnv:
    """A gymnasium ``SyncVectorEnv`` (autoreset ``DISABLED``) of one lane per seed."""
    def lane(seed: int):
        return lambda: _SeedFirstReset(gym.make(env_id, max_episode_steps=max_episode_steps),
                                       seed)

    return SyncVectorEnv([lane(s) for s in seeds], autoreset_mode=AutoresetMode.DISABLED)


class _Shard:
    """A picklable factory of the training env of the lanes seeded ``seeds`` (one process);
    with ``first`` (the index of its first lane among all): a :class:`_ShardEnv`."""

    def __init__(self, env_id: str, max_episode_steps: int | None, box: bool, seeds: list[int],
                 first: int | None = None):
        self.env_id, self.max_episode_steps, self.box = env_id, max_episode_steps, box
        self.seeds, self.first = seeds, first

    def __call__(self):
        if self.box:
            env = GymWrapper(_box_vector(self.env_id, self.seeds, self.max_episode_steps))
        else:
            env = make_lanes(self.env_id, 1, len(self.seeds), seed=0,
                             max_episode_steps=self.max_episode_steps)
            seed_lanes(env, self.seeds)
        return env if self.first is None else _ShardEnv(env, first=self.first)


class _ShardEnv(TransformedEnv):
    """One worker's shard: ``seed_shard(seeds)`` (called on the ``ParallelEnv``, which sends it
    to every worker) takes its own lanes' seeds of the list of all lanes."""

    def __init__(self, env, *, first: int):
        super().__init__(env, auto_unwrap=True)
        self.first = first

    def seed_shard(self, seeds: list[int]) -> None:
        seed_lanes(self, seeds[self.first:self.first + self.batch_size.numel()])


class _Reshape:
    """Data or specs reshaped to ``shape`` (a class: the env stays picklable)."""

    def __init__(self, shape: torch.Size):
        self.shape = shape

    def __call__(self, data):
        return data.reshape(self.shape)


class _SameBatch(BatchSizeTransform):
    """The ``ParallelEnv``'s ``[W, *shard]`` batch as the one-process env's (computed once);
    a reset's input (its ``"_reset"`` mask) reshaped back to ``[W, *shard]``."""

    enable_inv_on_reset = True

    def __init__(self, shape: torch.Size):
        super().__init__(reshape_fn=_Reshape(shape))
        self._shape = shape

    def transform_env_batch_size(self, batch_size: torch.Size) -> torch.Size:
        return self._shape


class _Shards(ParallelEnv):
    """``ParallelEnv`` that leaves torch's thread count as it found it (``ParallelEnv.close``
    raises it by the number of workers)."""

    def close(self, *args, **kwargs):
        threads = torch.get_num_threads()
        try:
            super().close(*args, **kwargs)
        finally:
            torch.set_num_threads(threads)


def parallel_lanes(env_id: str, max_episode_steps: int | None, box: bool, seeds: list[int],
                   workers: int) -> TransformedEnv:
    """A TorchRL ``ParallelEnv`` of ``workers`` forked processes, worker ``w`` stepping the
    lanes ``[w * n / W, (w + 1) * n / W)`` (seeded ``seeds[lane]``) as one vectorised env, its
    ``[W, *shard]`` batch reshaped to the one-process env's (``[n]`` Box, ``[1, n]`` Discrete):
    lane ``i`` of the batch is lane ``i`` of one process. ``env.base_env.seed_shard(seeds)``
    gives the lanes' next resets new seeds (:class:`_ShardEnv`)."""
    n = len(seeds)
    check_shards(n, workers)
    size = n // workers
    shards = [_Shard(env_id, max_episode_steps, box, seeds[w * size:(w + 1) * size], w * size)
              for w in range(workers)]
    env = _Shards(workers, shards, mp_start_method="fork", num_threads=torch.get_num_threads())
    return TransformedEnv(env, _SameBatch(torch.Size([n] if box else [1, n])))


class TeacherRun:
    """Env seeds and frame counts of one teacher's training (its own seed space)."""

    def __init__(self, env_id: str, max_episode_steps: int | None, seed: int, box: bool = False,
                 workers: int = 1):
        self.env_id, self.max_episode_steps, self.box = env_id, max_episode_steps, box
        self.seed, self.calls, self.workers = seed, 0, workers
        self.frames = self.episodes = 0
        self._parallel: TransformedEnv | None = None  # (W > 1: kept from segment to segment)

    def next_seed(self) -> int:
        self.calls += 1
        return self.seed + self.calls

    def state(self) -> dict:
        return {"calls": self.calls, "frames": self.frames, "episodes": self.episodes}

    def load(self, state: dict) -> None:
        self.calls, self.frames, self.episodes = state["calls"], state["frames"], state["episodes"]

    def lanes(self, n: int, seed: int | None):
        """The training env: ``n`` lanes, lane ``i`` seeded ``lane_seeds(seed, n)[i]`` (None:
        unseeded, for its specs). Discrete: :func:`~gp_torchrl.rl.envs.make_lanes` (``[1, n]``);
        Box: a ``GymWrapper`` around a ``SyncVectorEnv`` (``[n]``); hand it back to
        :meth:`release` when done. With ``workers`` W > 1 (and a seed): a TorchRL
        ``ParallelEnv`` of W such envs of ``n / W`` lanes each, the contiguous shards of the same
        lanes, reshaped to the same batch (:func:`parallel_lanes`); its worker processes are
        started once and kept for the next call (which reseeds the lanes: the collector's first
        reset starts them afresh, as a new env's would) until :meth:`close`."""
        if self.workers == 1 or seed is None:
            return _Shard(self.env_id, self.max_episode_steps, self.box,
                          lane_seeds(0 if seed is None else seed, n))()
        if self._parallel is not None and self._parallel.batch_size.numel() != n:
            self.close()
        if self._parallel is None:
            self._parallel = parallel_lanes(self.env_id, self.max_episode_steps, self.box,
                                            lane_seeds(seed, n), self.workers)
        else:
            self._parallel.base_env.seed_shard(lane_seeds(seed, n))
        return self._parallel

    def release(self, env) -> None:
        """Done with ``env`` of :meth:`lanes`: closed, unless it is the kept ``ParallelEnv``."""
        if env is not self._parallel:
            env.close()

    def close(self) -> None:
        """End the ``ParallelEnv``'s workers (if any)."""
        if self._parallel is not None:
            env, self._parallel = self._parallel, None
            env.close()

    def measure(self, network: nn.Module, episodes: int, *, observe=None) -> np.ndarray:
        """Greedy returns of ``network`` on ``episodes`` fresh episodes (counted)."""
        was_training = network.training
        network.eval()
        try:
            if self.box:
                returns, frames = self._box_returns(network, episodes)
            else:
                returns, frames = self._discrete_returns(network, episodes, observe)
        finally:
            network.train(was_training)
        self.frames += frames
        self.episodes += len(returns)
        return returns

    def _discrete_returns(self, network, episodes: int, observe):
        env = make_lanes(self.env_id, 1, min(episodes, MEASURE_LANES), seed=0,
                         max_episode_steps=self.max_episode_steps)
        reseed(env, self.next_seed())
        try:
            result = assess(env, make_policy_actor(network), episodes, observe=observe)
        finally:
            env.close()
        return result.returns[0].numpy(), result.frames

    @torch.no_grad()
    def _box_returns(self, network, episodes: int):
        """Box: rounds of at most 50 lanes of a gymnasium ``SyncVectorEnv``, one episode each
        (lane ``i`` of the measure seeded ``lane_seeds(seed, episodes)[i]``), all lanes stepped
        at once until the last is done; a lane's return counts its steps until it is done (then
        it restarts, as autoreset ``DISABLED`` wants, and is no longer counted)."""
        seeds = lane_seeds(self.next_seed(), episodes)
        returns, frames = [], 0
        for start in range(0, episodes, MEASURE_LANES):
            vec = _box_vector(self.env_id, seeds[start:start + MEASURE_LANES],
                              self.max_episode_steps)
            try:
                obs, _ = vec.reset()
                total = np.zeros(vec.num_envs)
                alive = np.ones(vec.num_envs, dtype=bool)
                while alive.any():
                    action = network(torch.as_tensor(obs, dtype=torch.float32)).numpy()
                    obs, reward, terminated, truncated, _ = vec.step(action)
                    total += np.where(alive, reward, 0.0)
                    frames += int(alive.sum())
                    done = terminated | truncated
                    alive &= ~done
                    if done.any() and alive.any():  # (a done lane restarts, no longer counted)
                        obs, _ = vec.reset(options={"reset_mask": done})
            finally:
                vec.close()
            returns.append(total)
        return np.concatenate(returns), frames
