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

import re
from dataclasses import dataclass
from typing import ClassVar

from gp_torchrl.rl.spaces import EnvSpaces, SpaceError, probe_spaces
from gp_torchrl.run.config import ConfigError, Schema, key

__all__ = ["SEED_CALLS", "EnvConfig", "env_folder", "probe", "probe_env"]

SEED_CALLS = 10_000_000  # env calls per run seed: training call c uses 2 * seed * SEED_CALLS + c


_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def env_folder(name: str | None, env_id: str) -> str:
    """The env's part of a run folder's name: ``env.name``, or (null) the id made a file name
    (``my_package:MyEnv-v0`` -> ``my_package_MyEnv-v0``). Hydra names the run folder with it
    before any check runs: a name ``EnvConfig.check`` refuses (``../../escaped``) is made a
    file name too, so the folder Hydra makes stays inside ``outputs/`` (and is removed when the
    config is refused)."""
    if isinstance(name, str) and _NAME.fullmatch(name):
        return name
    text = re.sub(r"[^A-Za-z0-9_.-]", "_", str(name or env_id))[:64].lstrip(".")
    return text or "env"


@dataclass
class EnvConfig(Schema):
    """``env`` (conf/env/<name>.yaml; or any Gymnasium id alone: ``env.id=Pendulum-v1``)."""

    section: ClassVar[str] = "env"
    name: str | None = key(None, "the run folder's and the reports' name of the env (null: from "
                           "the id); letters, digits, _ . - only", "str", null=True)
    id: str = key("CartPole-v1", "Gymnasium id (`module:Id` imports module, which registers "
                  "it): a flat Box observation, Discrete or bounded Box actions", "str")
    max_episode_steps: int | None = key(None, "steps after which an episode is truncated (null: "
                                        "the id's own limit)", "int", low=1, null=True)
    workers: int = key(1, "the lanes of every call in W contiguous shards stepped side by side: "
                       "W - 1 worker processes and the run's own (1: in-process); every W gives "
                       "the same outputs", "int", low=1, high=1024)

    def check(self) -> None:
        if self.name is not None and not _NAME.fullmatch(self.name):
            raise ConfigError(f"env.name must be 1 to 64 letters, digits, '_', '.' or '-' (a "
                              f"folder name inside outputs/), got {self.name!r}")
        if not self.id.strip():
            raise ConfigError("env.id must name a Gymnasium environment, got ''")


def probe(env_id: str, *, from_file: bool = False) -> EnvSpaces:
    """What the Gymnasium id ``env_id`` offers (``rl.spaces.probe_spaces``: flat Box
    observations, Discrete or bounded flat Box actions), or a one-line ConfigError.
    ``from_file``: an id read from a saved file (``rl.spaces.resolve_env_id``: registered
    already, never imported)."""
    try:
        return probe_spaces(env_id, from_file=from_file)
    except SpaceError as error:
        raise ConfigError(str(error)) from None


def probe_env(env_id: str, *, from_file: bool = False) -> tuple[int, int]:
    """(observation features, discrete actions or action dimensions) of a Gymnasium id, or a
    one-line ConfigError (:func:`probe`)."""
    spaces = probe(env_id, from_file=from_file)
    return spaces.n_inputs, spaces.n_actions
