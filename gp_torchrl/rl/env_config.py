"""The ``env`` node of a run, what an env id offers, and the seed layout of a run's env calls.

* :class:`EnvConfig`: ``env`` (conf/env/<name>.yaml): the Gymnasium id, the episode limit, the
  worker processes of the lanes.
* :func:`probe_env`: the observation features and actions of a Gymnasium id (one-line
  :class:`ConfigError` for what the algorithms cannot take).
* :data:`SEED_CALLS`: env calls per run seed. Training / assessment call ``c`` of a run of seed
  ``s`` reseeds its lanes from ``2 * s * SEED_CALLS + c``; best.json's final episodes from
  ``(2 * s + 1) * SEED_CALLS`` (``algorithms.algorithm.RunContext``; the teacher's run
  ``rl/teacher.py``; ``scripts/replay_results.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym

from gp_torchrl.run.config import ConfigError, Schema, key

__all__ = ["SEED_CALLS", "EnvConfig", "probe_env"]

SEED_CALLS = 10_000_000  # env calls per run seed: training call c uses 2 * seed * SEED_CALLS + c


@dataclass
class EnvConfig(Schema):
    """``env`` (conf/env/<name>.yaml)."""

    section: ClassVar[str] = "env"
    name: str = key("cartpole", "the conf/env name (run folders, reports)", "str")
    id: str = key("CartPole-v1", "Gymnasium id (a Discrete action space, a flat Box "
                  "observation)", "str")
    max_episode_steps: int | None = key(500, "steps after which an episode is truncated", "int",
                                        low=1, null=True)
    workers: int = key(1, "the lanes of every call in W contiguous shards stepped side by side: "
                       "W - 1 worker processes and the run's own (1: in-process); every W gives "
                       "the same outputs", "int",
                       low=1, high=1024)


def probe_env(env_id: str) -> tuple[int, int]:
    """(observation features, discrete actions) of a Gymnasium id, or a ConfigError.

    Every algorithm here picks among discrete actions (GP-DQN: argmax of the Q-trees; the
    baselines: a bool tree or argmax), so a continuous action space is refused."""
    try:
        env = gym.make(env_id)
    except Exception as error:  # gymnasium raises several kinds for unknown ids
        raise ConfigError(f"unknown environment {env_id!r}: {error}".splitlines()[0]) from None
    try:
        obs, act = env.observation_space, env.action_space
        if not isinstance(act, gym.spaces.Discrete):
            raise ConfigError(
                f"{env_id} has a {type(act).__name__} action space; gp_torchrl needs a Discrete "
                f"one"
            )
        if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
            raise ConfigError(f"{env_id} has the observation space {obs}; a flat Box is needed")
        return int(obs.shape[0]), int(act.n)
    finally:
        env.close()
