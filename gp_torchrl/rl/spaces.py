"""What an env's spaces are, decided in one place: flat observations, and a discrete or a
bounded flat Box action space.

* :func:`resolve_env_id`: the one safe env resolution. An id read from a saved file (a run's
  ``.hydra/config.yaml``, an entry's ``env``, a teacher's spec) must already be in Gymnasium's
  registry and never triggers an import: ``module:EnvId`` (Gymnasium's "import module, then
  make EnvId") is refused in one line. An id from the user's own command line may still name
  ``module:EnvId``, as Gymnasium intends.
* :func:`probe_spaces`: ``gym.make`` an id once and describe its spaces as :class:`EnvSpaces`,
  or refuse it with a one-line :class:`SpaceError` naming the id.
* :func:`check_spaces`: the same refusals for spaces already at hand (an env, or
  ``(observation_space, action_space)``).
* :func:`action_bounds`: validate the ``"action_bounds"`` of a saved entry
  (``[[low, ...], [high, ...]]``: finite numbers, ``low < high``, one pair per output).

Box actions (continuous control) follow GPRL (Videau et al. 2022): a policy gives one value per
action dimension, clipped to the bounds (:class:`gp_torchrl.rl.actors.ClipAction`).
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from gp_torchrl.bounds import action_bounds, one_line

__all__ = ["EnvSpaces", "SpaceError", "action_bounds", "check_spaces", "probe_spaces",
           "resolve_env_id"]

KINDS = ("discrete", "box")


class SpaceError(ValueError):
    """An env whose spaces gp_torchrl cannot use (or an unknown id); the message is one line."""


@dataclass(frozen=True)
class EnvSpaces:
    """An env's spaces as gp_torchrl uses them.

    Attributes:
        n_inputs: observation features (a flat Box observation).
        kind: ``"discrete"`` (a ``Discrete`` action space starting at 0) or ``"box"`` (a bounded
            1-D ``Box``).
        n_actions: the number of discrete actions, or the number of action dimensions.
        low, high: the Box's bounds (one float per dimension); None for discrete.
    """

    n_inputs: int
    kind: str
    n_actions: int
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if (self.kind == "box") != (self.low is not None and self.high is not None):
            raise ValueError("low and high are given for a box action space, and only then")

    @property
    def continuous(self) -> bool:
        """True for a Box action space."""
        return self.kind == "box"

    @property
    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """``(low, high)`` for a Box, None for discrete."""
        return None if self.low is None else (self.low, self.high)


def check_spaces(env_id: str, observation_space: gym.Space, action_space: gym.Space) -> EnvSpaces:
    """:class:`EnvSpaces` of these spaces, or :class:`SpaceError` (one line, naming
    ``env_id``): a non-flat observation space (Dict, Tuple, an image: anything but a 1-D Box),
    a Discrete action space not starting at 0, a Box action space that is not 1-D or not
    bounded (an infinite low or high), any other action space (MultiDiscrete, ...)."""
    obs, act = observation_space, action_space
    if not (isinstance(obs, gym.spaces.Box) and len(obs.shape) == 1):
        raise SpaceError(one_line(
            f"{env_id} has the observation space {obs}: only flat (1-D) Box observations are "
            f"supported"))
    n_inputs = int(obs.shape[0])
    if isinstance(act, gym.spaces.Discrete):
        if int(act.start) != 0:
            raise SpaceError(f"{env_id}: Discrete action space must start at 0, got {act}")
        return EnvSpaces(n_inputs, "discrete", int(act.n))
    if isinstance(act, gym.spaces.Box):
        if len(act.shape) != 1 or act.shape[0] < 1:
            raise SpaceError(one_line(
                f"{env_id} has the action space {act}: a Box action space must be flat (1-D)"))
        low, high = np.asarray(act.low, np.float64), np.asarray(act.high, np.float64)
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise SpaceError(one_line(
                f"{env_id} has the action space {act}: a Box action space must be bounded "
                f"(finite low and high)"))
        if not (low < high).all():
            raise SpaceError(one_line(
                f"{env_id} has the action space {act}: every low must be below its high"))
        return EnvSpaces(n_inputs, "box", int(act.shape[0]), tuple(low.tolist()),
                         tuple(high.tolist()))
    raise SpaceError(one_line(
        f"{env_id} has the action space {act}: only Discrete and bounded flat Box action "
        f"spaces are supported"))


def resolve_env_id(env_id: object, *, from_file: bool) -> str:
    """``env_id`` once it is safe to hand to ``gym.make``, else :class:`SpaceError` (one line).

    ``from_file``: the id was read from a saved file (anyone may have written it): it must be a
    key of ``gymnasium.registry`` already, and ``module:EnvId`` is refused, since Gymnasium
    would import ``module`` (running its code) to make it. Else (the user's own command line)
    any non-empty id passes: ``module:EnvId`` imports the module that registers the env."""
    if not isinstance(env_id, str) or not env_id.strip():
        raise SpaceError(f"an env id must be a non-empty string, got {str(env_id)[:80]!r}")
    if not from_file:
        return env_id
    shown = env_id if len(env_id) <= 80 else env_id[:77] + "..."
    if ":" in env_id:
        raise SpaceError(f"env id {shown!r} read from a saved file names a module to import "
                         f"(module:EnvId): refused, an id from a file never imports code; it "
                         f"must be a registered Gymnasium id")
    if env_id not in gym.registry:
        raise SpaceError(f"env id {shown!r} read from a saved file is not a registered "
                         f"Gymnasium id (an id from a file is never imported)")
    return env_id


def probe_spaces(env_id: str, *, max_episode_steps: int | None = None,
                 from_file: bool = False) -> EnvSpaces:
    """``gym.make(env_id)`` once (closed again) and :func:`check_spaces` on its spaces, the id
    first passed through :func:`resolve_env_id` (``from_file``: read from a saved file).

    :class:`SpaceError` (one line) for an id gymnasium does not know (the first line of
    gymnasium's error) or spaces gp_torchrl cannot use."""
    resolve_env_id(env_id, from_file=from_file)
    try:
        env = gym.make(env_id, max_episode_steps=max_episode_steps)
    except Exception as error:  # noqa: BLE001 (gymnasium raises several kinds for unknown ids)
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise SpaceError(f"unknown Gymnasium environment {env_id!r}: {first}") from None
    try:
        return check_spaces(env_id, env.observation_space, env.action_space)
    finally:
        env.close()
