"""TorchRL actors on top of a Forest: drop-in parts for any TorchRL script.

* :func:`make_q_actor`: ``in_keys`` -> ``action_value_key`` (a ``TensorDictModule`` around the
  Forest) followed by torchrl's ``QValueModule`` (``"action"``, ``"chosen_action_value"``), i.e.
  a ``QValueActor`` usable with ``DQNLoss``, ``EGreedyModule``, ``SoftUpdate``/``HardUpdate`` and
  collectors. The action encoding (one-hot or index) comes from the env's action spec.
* :func:`make_policy_actor`: a direct policy (Tree GP, Linear GP): argmax over the A outputs,
  or, for a single bool tree, action 1 where the tree is true; one-hot where the spec is; for a
  bounded Box action (continuous control, GPRL), the A outputs clipped to the bounds
  (:class:`ClipAction`).
* :func:`make_deterministic_actor`: the clipped outputs as a deterministic actor for a
  ``Bounded`` action spec (the actor of torchrl's TD3/DDPG scripts).
* :func:`episode_returns` (greedy or sampled test episodes of any TorchRL policy) and
  :class:`BestTest` (the constants of the best test kept in memory): for training scripts.
* :func:`make_logits_module` / :func:`make_probabilistic_actor`: tree outputs as the logits of a
  categorical policy, for ``ProbabilisticActor`` and PPO/A2C losses; for a ``Bounded`` action
  spec, the outputs as the mean of a Gaussian with a learned state-independent scale
  (:class:`GaussianHead`, as TorchRL's ppo_mujoco), its greedy action the clipped mean.

A ``Forest(..., single=True)`` is batch-first (``[*batch, n] -> [*batch, A]``), as an MLP. A
population Forest of K individuals reads ``[K, *batch, n]`` (individual k acts on env k of a
``SerialEnv(K)``/``ParallelEnv(K)``, or on lanes ``[k, :]``): see
:mod:`gp_torchrl.trees.population`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import numpy as np
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, QValueActor

from gp_torchrl.trees.forest import Forest

__all__ = [
    "ArgmaxAction",
    "BestTest",
    "ClipAction",
    "GaussianHead",
    "IndividualInputs",
    "OneHotAction",
    "action_count",
    "action_encoding",
    "episode_returns",
    "is_box_spec",
    "leaf_action_spec",
    "make_deterministic_actor",
    "make_logits_module",
    "make_policy_actor",
    "make_probabilistic_actor",
    "make_q_actor",
    "spec_bounds",
]

_ENCODINGS = ("one_hot", "categorical")


def leaf_action_spec(env=None, spec=None, action_key="action"):
    """The action's own spec from an env, a ``Composite`` or a leaf spec (or None)."""
    if env is not None:
        if spec is not None:
            raise ValueError("pass env= or spec=, not both")
        spec = env.full_action_spec
    if isinstance(spec, Composite):
        spec = spec[action_key]
    return spec


def is_box_spec(spec) -> bool:
    """True for a continuous ``Bounded`` action spec (a bounded Box: continuous control)."""
    return isinstance(spec, Bounded) and spec.dtype.is_floating_point


def action_encoding(spec) -> str:
    """``"one_hot"`` or ``"categorical"``: how an action spec encodes a discrete action;
    ``"box"`` for a continuous ``Bounded`` spec (float actions, one per dimension)."""
    from torchrl.data import Categorical, OneHot

    if isinstance(spec, OneHot):
        return "one_hot"
    if isinstance(spec, Categorical):
        return "categorical"
    if is_box_spec(spec):
        return "box"
    raise ValueError(
        f"a discrete action spec (OneHot or Categorical) or a continuous Bounded one is needed, "
        f"got {type(spec).__name__}"
    )


def action_count(spec) -> int:
    """The number of discrete actions of an action spec (its ``space.n``), or, for a
    continuous ``Bounded`` spec, its number of action dimensions (its last dim)."""
    if is_box_spec(spec):
        return int(spec.shape[-1]) if len(spec.shape) else 1
    return int(spec.space.n)


def spec_bounds(spec) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(low, high)`` of a continuous ``Bounded`` action spec, one float per action dimension
    (a batched spec, e.g. ``[K, N, A]`` lanes, must have the same bounds on every lane)."""
    if not is_box_spec(spec):
        raise ValueError(f"a continuous Bounded action spec is needed, got {type(spec).__name__}")
    n = action_count(spec)
    low, high = (bound.detach().reshape(-1, n).cpu().double() for bound in
                 (spec.space.low, spec.space.high))
    if not (bool((low == low[:1]).all()) and bool((high == high[:1]).all())):
        raise ValueError("the action spec's bounds differ between its batch entries")
    return tuple(low[0].tolist()), tuple(high[0].tolist())


def _encoding(env, spec, action_space, action_key, *, required: bool) -> tuple[str, object]:
    """(encoding, action spec or None) from env / spec / action_space; a clash is an error."""
    spec = leaf_action_spec(env, spec, action_key)
    if action_space is not None and action_space not in _ENCODINGS:
        raise ValueError(f"action_space must be one of {_ENCODINGS}, got {action_space!r}")
    if spec is None:
        if action_space is None:
            if required:
                raise ValueError(
                    "the action encoding is unknown: pass env= (or spec=, its action spec) so "
                    "that it is read from the spec, or action_space='one_hot'/'categorical'"
                )
            action_space = "categorical"
        return action_space, None
    encoding = action_encoding(spec)
    if encoding == "box":
        raise ValueError(
            "this actor picks among discrete actions, the action spec is a continuous Bounded "
            "one (a Box): use make_policy_actor or make_deterministic_actor"
        )
    if action_space is not None and action_space != encoding:
        raise ValueError(f"action_space={action_space!r} but the action spec is {encoding}")
    return encoding, spec


def _check_env(forest, env, observation_key) -> None:
    """The Forest's inputs and, for a population, the env's leading batch dim."""
    if env is None or not isinstance(forest, Forest):
        return
    obs_spec = env.observation_spec[observation_key]
    if obs_spec.shape[-1:] != (forest.n_inputs,):
        raise ValueError(
            f"the Forest reads {forest.n_inputs} inputs, the env's {observation_key!r} has "
            f"shape {tuple(obs_spec.shape)}"
        )
    if not forest.single and tuple(env.batch_size[:1]) != (forest.n_individuals,):
        raise ValueError(
            f"a population of {forest.n_individuals} individuals needs env batch size "
            f"[{forest.n_individuals}, ...] (env k for individual k), got "
            f"{list(env.batch_size)}; a single=True Forest takes any batch"
        )


def _check_outputs(forest, spec, n_outputs_of_bool_tree: int | None = None) -> None:
    if spec is None or not isinstance(forest, (Forest,)):
        return
    n = action_count(spec)
    outputs = forest.n_outputs
    if outputs != n and not (n_outputs_of_bool_tree and outputs == 1 and n == 2):
        raise ValueError(f"the Forest has {outputs} outputs, the action spec {n} actions")


class IndividualInputs(nn.Module):
    """A population :class:`Forest` read per individual: ``[K, *batch, n] -> [K, *batch, A]``
    always, ``[K, n]`` included (K envs of ``ParallelEnv(K)``, one observation each), where the
    bare Forest refuses a 2-D input as ambiguous. The Forest is ``self.forest``."""

    def __init__(self, forest: Forest):
        super().__init__()
        self.forest = forest

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.forest(observation, shared=False)

    def numpy_forward(self, rows: int):
        """The Forest's :meth:`~gp_torchrl.trees.forest.Forest.numpy_forward` (same layout)."""
        return self.forest.numpy_forward(rows)


def _reader(module: nn.Module) -> nn.Module:
    """A population Forest wrapped to read its input per individual; anything else as is."""
    if isinstance(module, Forest) and not module.single:
        return IndividualInputs(module)
    return module


def _keys(in_keys) -> list:
    return [in_keys] if isinstance(in_keys, str) else list(in_keys)


def make_q_actor(
    forest: Forest,
    *,
    env=None,
    spec=None,
    action_space: str | None = None,
    in_keys: str | Sequence = ("observation",),
    action_value_key: str = "action_value",
    action_key: str = "action",
) -> QValueActor:
    """A ``QValueActor``: ``in_keys`` -> ``action_value_key`` ``[*batch, A]`` (a population:
    ``[K, *batch, A]``) -> ``action_key`` and ``"chosen_action_value"``.

    The action encoding is read from ``env``'s action spec (``env.full_action_spec``) or from
    ``spec`` (an action spec or a ``Composite`` holding ``action_key``); ``action_space``
    (``"one_hot"``/``"categorical"``) may name it instead, and must agree with a spec. With
    ``env``, the Forest's inputs and outputs are checked against its specs and a population
    Forest needs the env batch ``[K, ...]`` (env k for individual k).
    """
    in_keys = _keys(in_keys)
    encoding, action_spec = _encoding(env, spec, action_space, action_key, required=True)
    _check_env(forest, env, in_keys[0])
    _check_outputs(forest, action_spec)
    module = TensorDictModule(_reader(forest), in_keys=in_keys, out_keys=[action_value_key])
    # the env's Composite carries its batch size: QValueModule checks the action's shape
    # against it (a bare leaf spec of a batched env would read its batch dims as the action's)
    actor_spec = env.full_action_spec if env is not None else spec
    return QValueActor(
        module, spec=actor_spec, action_space=encoding if action_spec is None else None,
        action_value_key=action_value_key, action_key=action_key,
    )


class ArgmaxAction(nn.Module):
    """``[..., A]`` outputs -> ``[...]`` action index (int64).

    A > 1: argmax (ties go to the lowest index, as ``torch.argmax`` does).
    A == 1: one bool tree choosing between two actions: 1 where the output is true (non-zero).
    """

    def forward(self, outputs: torch.Tensor) -> torch.Tensor:
        if outputs.shape[-1] == 1:
            return (outputs[..., 0] != 0).long()
        return outputs.argmax(dim=-1)

    @staticmethod
    def numpy(outputs: np.ndarray) -> np.ndarray:
        """:meth:`forward` on a numpy array (the same action indices, NaN included: numpy's
        argmax, as torch's, takes the first NaN as the maximum)."""
        if outputs.shape[-1] == 1:
            return (outputs[..., 0] != 0).astype(np.int64)
        return outputs.argmax(axis=-1)


class OneHotAction(nn.Module):
    """:class:`ArgmaxAction`'s action as a one-hot ``[..., n_actions]`` (int64), for envs whose
    action spec is one-hot (``GymEnv``'s default)."""

    def __init__(self, n_actions: int):
        super().__init__()
        self.n_actions = int(n_actions)
        self.argmax = ArgmaxAction()

    def forward(self, outputs: torch.Tensor) -> torch.Tensor:
        return nn.functional.one_hot(self.argmax(outputs), self.n_actions)


class ClipAction(nn.Module):
    """``[..., A]`` outputs -> ``[..., A]`` actions clipped to ``[low, high]`` (one bound per
    action dimension): GPRL's continuous actions (Videau et al. 2022), the Box analogue of
    :class:`ArgmaxAction`.

    Huge and infinite outputs give the nearest bound; NaN gives ``high`` (``fmax(fmin(x, high),
    low)``: every action is within the bounds). Actions are in the bounds' dtype (float32, as a
    Box action spec's). ``low``/``high`` are buffers (they move with the module);
    :meth:`numpy` is the same clip on numpy arrays, for the direct assessment loop.
    """

    def __init__(self, low: Sequence[float], high: Sequence[float]):
        super().__init__()
        from gp_torchrl.rl.spaces import action_bounds

        low, high = action_bounds((low, high))
        self.bounds = (low, high)  # exact (float64) values
        self.register_buffer("low", torch.tensor(low, dtype=torch.float32))
        self.register_buffer("high", torch.tensor(high, dtype=torch.float32))
        if not bool(torch.isfinite(torch.cat([self.low, self.high])).all()):
            raise ValueError(f"action bounds beyond float32's range: {list(low)}, {list(high)}")
        self._low_np, self._high_np = self.low.numpy().copy(), self.high.numpy().copy()

    @property
    def n_actions(self) -> int:
        """The number of action dimensions."""
        return len(self.bounds[0])

    def extra_repr(self) -> str:
        return f"low={list(self.bounds[0])}, high={list(self.bounds[1])}"

    def forward(self, outputs: torch.Tensor) -> torch.Tensor:
        return torch.fmax(torch.fmin(outputs, self.high), self.low).to(self.low.dtype)

    def numpy(self, outputs: np.ndarray) -> np.ndarray:
        """:meth:`forward` on a numpy array (the same actions, bit for bit)."""
        clipped = np.fmax(np.fmin(outputs, self._high_np), self._low_np)
        return clipped.astype(self._low_np.dtype, copy=False)


def _box_bounds(env, spec, action_low, action_high, action_key):
    """``(low, high)`` of a Box policy (from ``action_low``/``action_high`` or a continuous
    ``Bounded`` action spec; both: they must agree), or None for a discrete one."""
    leaf = leaf_action_spec(env, spec, action_key)
    from_spec = spec_bounds(leaf) if is_box_spec(leaf) else None
    if (action_low is None) != (action_high is None):
        raise ValueError("pass both action_low and action_high, or neither")
    if action_low is None:
        return from_spec
    from gp_torchrl.rl.spaces import action_bounds

    given = action_bounds((action_low, action_high))
    if leaf is not None and from_spec is None:
        raise ValueError(f"action bounds were given but the action spec is "
                         f"{type(leaf).__name__}, not a continuous Bounded one")
    if from_spec is not None and from_spec != given:
        raise ValueError(f"action bounds {list(given[0])}, {list(given[1])} but the action "
                         f"spec has {list(from_spec[0])}, {list(from_spec[1])}")
    return given


def _check_box_outputs(module, n_actions: int) -> None:
    outputs = getattr(module, "n_outputs", None)
    if outputs is not None and outputs != n_actions:
        raise ValueError(f"the module has {outputs} outputs, the Box action space "
                         f"{n_actions} dimensions (one output per dimension)")


def make_policy_actor(
    forest: Forest | nn.Module,
    *,
    env=None,
    spec=None,
    action_space: str | None = None,
    in_key: str = "observation",
    out_key: str = "action",
    output_key: str = "policy_output",
    action_low: Sequence[float] | None = None,
    action_high: Sequence[float] | None = None,
) -> TensorDictSequential:
    """A direct-policy actor: ``in_key`` -> ``output_key`` (a Forest, or any population module
    mapping ``[K, *batch, n]`` to ``[K, *batch, A]`` such as Linear GP's ``ProgramBatch``) ->
    ``out_key``: the action index, or one-hot where ``env``'s (or ``spec``'s) action spec is
    (``action_space`` names the encoding without a spec; without any of the three: an index).

    For A == 1 the single output is read as a bool (action 1 where true), as Videau's Tree GP
    does for two actions.

    Box actions (continuous control): where the action spec is a continuous ``Bounded`` one, or
    ``action_low`` and ``action_high`` (one bound per dimension) are given, ``out_key`` is the
    A outputs clipped to the bounds (:class:`ClipAction`), ``[K, *batch, A]`` float32.
    """
    bounds = _box_bounds(env, spec, action_low, action_high, out_key)
    if bounds is not None:
        if action_space is not None:
            raise ValueError(f"action_space={action_space!r} is for discrete actions, the "
                             f"actions here are a Box")
        _check_env(forest, env, in_key)
        _check_box_outputs(forest, len(bounds[0]))
        choose = ClipAction(*bounds)
    else:
        encoding, action_spec = _encoding(env, spec, action_space, out_key, required=False)
        _check_env(forest, env, in_key)
        _check_outputs(forest, action_spec, n_outputs_of_bool_tree=True)
        if encoding == "one_hot":
            n_actions = action_count(action_spec) if action_spec is not None else max(
                2, forest.n_outputs)
            choose = OneHotAction(n_actions)
        else:
            choose = ArgmaxAction()
    return TensorDictSequential(
        TensorDictModule(_reader(forest), in_keys=[in_key], out_keys=[output_key]),
        TensorDictModule(choose, in_keys=[output_key], out_keys=[out_key]),
    )


def make_deterministic_actor(
    forest: Forest | nn.Module,
    env=None,
    spec=None,
    in_keys: str | Sequence = ("observation",),
    *,
    action_key: str = "action",
) -> TensorDictModule:
    """A deterministic actor for a continuous ``Bounded`` action spec (``env``'s, or ``spec``:
    the leaf spec or a ``Composite`` holding ``action_key``): ``in_keys`` -> ``action_key``, the
    module's A outputs clipped to the spec's bounds (:class:`ClipAction`), one module, usable
    as the actor of torchrl's TD3/DDPG scripts (``TD3Loss(actor_network=...)``, with
    ``AdditiveGaussianModule`` for exploration). A ``Forest(..., single=True)`` maps ``[*batch,
    n] -> [*batch, A]``; a population Forest ``[K, *batch, n] -> [K, *batch, A]``. Gradients
    reach the constants where an output is inside the bounds (a clip's gradient is 0 outside).
    """
    leaf = leaf_action_spec(env, spec, action_key)
    if not is_box_spec(leaf):
        raise ValueError(f"make_deterministic_actor needs a continuous Bounded action spec, got "
                         f"{type(leaf).__name__ if leaf is not None else 'none'}")
    in_keys = _keys(in_keys)
    low, high = spec_bounds(leaf)
    _check_env(forest, env, in_keys[0])
    _check_box_outputs(forest, len(low))
    return TensorDictModule(nn.Sequential(_reader(forest), ClipAction(low, high)),
                            in_keys=in_keys, out_keys=[action_key])


def make_logits_module(
    forest: Forest, *, in_keys: str | Sequence = ("observation",), out_key: str = "logits",
) -> TensorDictModule:
    """``in_keys`` -> ``out_key``: the A tree outputs as the logits of a categorical policy
    over A actions (``ProbabilisticActor(module, in_keys=["logits"], distribution_class=
    Categorical or OneHotCategorical)``; :func:`make_probabilistic_actor` does it from a spec).
    """
    return TensorDictModule(_reader(forest), in_keys=_keys(in_keys), out_keys=[out_key])


class GaussianHead(nn.Module):
    """A Forest's A outputs as the mean of a Gaussian policy over a Box of A dimensions, with a
    learned state-independent scale (TorchRL's ppo_mujoco head): ``observation`` ->
    ``(loc, scale)``, ``scale = exp(log_std) * (high - low) / 2``.

    ``log_std`` is a parameter, ``[K, A]`` for a population Forest (each individual its own)
    or ``[A]`` for a single one, starting at ``log(init_std)``: ``init_std`` is in half-ranges
    of the bounds. The actions sampled are not clipped (their log-probabilities are the
    Gaussian's); the env gets them clipped to the bounds, and the greedy action is the clipped
    mean, the formula's own action."""

    def __init__(self, forest: Forest, low: Sequence[float], high: Sequence[float],
                 init_std: float = 0.5):
        super().__init__()
        if not init_std > 0:
            raise ValueError(f"init_std must be positive, got {init_std}")
        self.forest, self.reader = forest, _reader(forest)
        half = (torch.tensor(high, dtype=torch.float64) - torch.tensor(low, dtype=torch.float64))
        self.register_buffer("half_range", (half / 2).to(torch.float32))
        shape = (forest.n_outputs,) if forest.single else (forest.n_individuals, forest.n_outputs)
        constants = forest.constants
        self.log_std = nn.Parameter(torch.full(shape, math.log(init_std), dtype=torch.float32,
                                               device=constants.device))

    def scale(self, loc_shape: torch.Size) -> torch.Tensor:
        """The scale broadcast to ``loc_shape`` (``[K, *batch, A]``, or ``[*batch, A]``)."""
        std = self.log_std.exp() * self.half_range
        if not self.forest.single:
            std = std.reshape(std.shape[0], *[1] * (len(loc_shape) - 2), std.shape[-1])
        return std.expand(loc_shape)

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.reader(observation)
        return loc, self.scale(loc.shape)


def make_probabilistic_actor(
    forest: Forest,
    *,
    env=None,
    spec=None,
    in_keys: str | Sequence = ("observation",),
    action_key: str = "action",
    return_log_prob: bool = True,
    init_std: float = 0.5,
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` sampling the action from the tree outputs as logits: torchrl's
    ``OneHotCategorical`` for a one-hot action spec, ``Categorical`` for an index (read from
    ``env``'s or ``spec``'s action spec), with ``sample_log_prob`` for PPO/A2C losses.

    For a continuous ``Bounded`` action spec (a Box): the outputs are the mean of torchrl's
    ``IndependentNormal`` with :class:`GaussianHead`'s learned scale (``init_std`` half-ranges
    at first; its ``log_std`` is among the actor's parameters, for the optimizer)."""
    from torchrl.modules import IndependentNormal, OneHotCategorical

    leaf = leaf_action_spec(env, spec, action_key)
    if is_box_spec(leaf):
        in_keys = _keys(in_keys)
        _check_env(forest, env, in_keys[0])
        _check_box_outputs(forest, leaf.shape[-1])
        low, high = spec_bounds(leaf)
        head = TensorDictModule(GaussianHead(forest, low, high, init_std), in_keys=in_keys,
                                out_keys=["loc", "scale"])
        return ProbabilisticActor(head, in_keys=["loc", "scale"], out_keys=[action_key],
                                  spec=leaf, distribution_class=IndependentNormal,
                                  return_log_prob=return_log_prob)
    encoding, action_spec = _encoding(env, spec, None, action_key, required=True)
    in_keys = _keys(in_keys)
    _check_env(forest, env, in_keys[0])
    _check_outputs(forest, action_spec)
    distribution = OneHotCategorical if encoding == "one_hot" else torch.distributions.Categorical
    return ProbabilisticActor(
        make_logits_module(forest, in_keys=in_keys), in_keys=["logits"], out_keys=[action_key],
        spec=action_spec, distribution_class=distribution, return_log_prob=return_log_prob,
    )


def episode_returns(policy, env, episodes: int, *, greedy: bool = True) -> list[float]:
    """Returns of ``episodes`` episodes of a TorchRL ``policy`` on ``env``, one after another.
    ``greedy``: ``ExplorationType.DETERMINISTIC`` (a probabilistic actor takes its mode, an
    ``EGreedyModule`` is skipped); else ``RANDOM``, the policy's own sampled actions. ``env``
    needs a ``RewardSum`` transform."""
    mode = ExplorationType.DETERMINISTIC if greedy else ExplorationType.RANDOM
    returns = []
    with set_exploration_type(mode), torch.no_grad():
        for _ in range(episodes):
            rollout = env.rollout(100_000, policy, break_when_any_done=True)
            returns.append(float(rollout["next", "episode_reward"][-1]))
    return returns


class BestTest:
    """A best checkpoint in memory: :meth:`offer` a greedy test's score, and the module's
    ``state_dict`` is copied when it beats every earlier one; :meth:`restore` loads it back."""

    def __init__(self, module: nn.Module):
        self.module, self.score, self.state = module, -math.inf, None

    def offer(self, score: float) -> bool:
        if score <= self.score:
            return False
        self.score = score
        self.state = copy.deepcopy(self.module.state_dict())
        return True

    def restore(self) -> bool:
        if self.state is None:
            return False
        self.module.load_state_dict(self.state)
        return True
