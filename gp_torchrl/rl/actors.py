"""TorchRL actors on top of a Forest: drop-in parts for any TorchRL script.

* :func:`make_q_actor`: ``in_keys`` -> ``action_value_key`` (a ``TensorDictModule`` around the
  Forest) followed by torchrl's ``QValueModule`` (``"action"``, ``"chosen_action_value"``), i.e.
  a ``QValueActor`` usable with ``DQNLoss``, ``EGreedyModule``, ``SoftUpdate``/``HardUpdate`` and
  collectors. The action encoding (one-hot or index) comes from the env's action spec.
* :func:`make_policy_actor`: a direct policy (Tree GP, Linear GP): argmax over the A outputs,
  or, for a single bool tree, action 1 where the tree is true; one-hot where the spec is.
* :func:`make_logits_module` / :func:`make_probabilistic_actor`: tree outputs as the logits of a
  categorical policy, for ``ProbabilisticActor`` and PPO/A2C losses.

A ``Forest(..., single=True)`` is batch-first (``[*batch, n] -> [*batch, A]``), as an MLP. A
population Forest of K individuals reads ``[K, *batch, n]`` (individual k acts on env k of a
``SerialEnv(K)``/``ParallelEnv(K)``, or on lanes ``[k, :]``): see
:mod:`gp_torchrl.trees.population`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Composite
from torchrl.modules import ProbabilisticActor, QValueActor

from gp_torchrl.trees.forest import Forest

__all__ = [
    "ArgmaxAction",
    "IndividualInputs",
    "OneHotAction",
    "action_count",
    "action_encoding",
    "leaf_action_spec",
    "make_logits_module",
    "make_policy_actor",
    "make_probabilistic_actor",
    "make_q_actor",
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


def action_encoding(spec) -> str:
    """``"one_hot"`` or ``"categorical"``: how an action spec encodes a discrete action."""
    from torchrl.data import Categorical, OneHot

    if isinstance(spec, OneHot):
        return "one_hot"
    if isinstance(spec, Categorical):
        return "categorical"
    raise ValueError(
        f"a discrete action spec (OneHot or Categorical) is needed, got {type(spec).__name__}"
    )


def action_count(spec) -> int:
    """The number of discrete actions of an action spec (its ``space.n``)."""
    return int(spec.space.n)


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


def make_policy_actor(
    forest: Forest | nn.Module,
    *,
    env=None,
    spec=None,
    action_space: str | None = None,
    in_key: str = "observation",
    out_key: str = "action",
    output_key: str = "policy_output",
) -> TensorDictSequential:
    """A direct-policy actor: ``in_key`` -> ``output_key`` (a Forest, or any population module
    mapping ``[K, *batch, n]`` to ``[K, *batch, A]`` such as Linear GP's ``ProgramBatch``) ->
    ``out_key``: the action index, or one-hot where ``env``'s (or ``spec``'s) action spec is
    (``action_space`` names the encoding without a spec; without any of the three: an index).

    For A == 1 the single output is read as a bool (action 1 where true), as Videau's Tree GP
    does for two actions.
    """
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


def make_logits_module(
    forest: Forest, *, in_keys: str | Sequence = ("observation",), out_key: str = "logits",
) -> TensorDictModule:
    """``in_keys`` -> ``out_key``: the A tree outputs as the logits of a categorical policy
    over A actions (``ProbabilisticActor(module, in_keys=["logits"], distribution_class=
    Categorical or OneHotCategorical)``; :func:`make_probabilistic_actor` does it from a spec).
    """
    return TensorDictModule(_reader(forest), in_keys=_keys(in_keys), out_keys=[out_key])


def make_probabilistic_actor(
    forest: Forest,
    *,
    env=None,
    spec=None,
    in_keys: str | Sequence = ("observation",),
    action_key: str = "action",
    return_log_prob: bool = True,
) -> ProbabilisticActor:
    """A ``ProbabilisticActor`` sampling the action from the tree outputs as logits: torchrl's
    ``OneHotCategorical`` for a one-hot action spec, ``Categorical`` for an index (read from
    ``env``'s or ``spec``'s action spec), with ``sample_log_prob`` for PPO/A2C losses."""
    from torchrl.modules import OneHotCategorical

    encoding, action_spec = _encoding(env, spec, None, action_key, required=True)
    in_keys = _keys(in_keys)
    _check_env(forest, env, in_keys[0])
    _check_outputs(forest, action_spec)
    distribution = OneHotCategorical if encoding == "one_hot" else torch.distributions.Categorical
    return ProbabilisticActor(
        make_logits_module(forest, in_keys=in_keys), in_keys=["logits"], out_keys=[action_key],
        spec=action_spec, distribution_class=distribution, return_log_prob=return_log_prob,
    )
