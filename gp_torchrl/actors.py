"""TorchRL actors on top of a Forest: drop-in parts for any TorchRL script.

* :func:`make_q_actor`: ``"observation" -> "action_value"`` (a ``TensorDictModule`` around the
  Forest) followed by torchrl's ``QValueModule`` (``"action"``, ``"chosen_action_value"``), i.e.
  a ``QValueActor`` usable with ``DQNLoss``, ``EGreedyModule``, ``SoftUpdate``/``HardUpdate`` and
  collectors. With observations ``[K, B, n]`` everything is batched over the K individuals.
* :func:`make_policy_actor`: a direct policy (Tree GP, Linear GP): argmax over the A outputs,
  or, for a single bool tree, action 1 where the tree is true.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import QValueActor

from gp_torchrl.forest import Forest

__all__ = ["ArgmaxAction", "make_policy_actor", "make_q_actor"]


def make_q_actor(
    forest: Forest,
    *,
    action_space: str = "categorical",
    spec=None,
    in_key: str = "observation",
) -> QValueActor:
    """A ``QValueActor`` reading ``in_key`` ``[K, *batch, n]`` and writing ``"action_value"``
    ``[K, *batch, A]``, ``"action"`` and ``"chosen_action_value"``.

    ``action_space`` is torchrl's name (``"categorical"`` for an index, ``"one_hot"``); ``spec``
    (an action spec) may be given instead, as for ``QValueActor``.
    """
    module = TensorDictModule(forest, in_keys=[in_key], out_keys=["action_value"])
    if spec is not None:
        return QValueActor(module, spec=spec)
    return QValueActor(module, action_space=action_space)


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
        """:meth:`forward` on a numpy array (the same actions, NaN included: numpy's argmax,
        as torch's, takes the first NaN as the maximum)."""
        if outputs.shape[-1] == 1:
            return (outputs[..., 0] != 0).astype(np.int64)
        return outputs.argmax(axis=-1)


def make_policy_actor(
    forest: Forest | nn.Module,
    *,
    in_key: str = "observation",
    out_key: str = "action",
    output_key: str = "policy_output",
) -> TensorDictSequential:
    """A direct-policy actor: ``in_key`` -> ``output_key`` (a Forest, or any population module
    mapping ``[K, *batch, n]`` to ``[K, *batch, A]`` such as Linear GP's ``ProgramBatch``) ->
    ``out_key`` (action index).

    For A == 1 the single output is read as a bool (action 1 where true), as Videau's Tree GP
    does for two actions.
    """
    return TensorDictSequential(
        TensorDictModule(forest, in_keys=[in_key], out_keys=[output_key]),
        TensorDictModule(ArgmaxAction(), in_keys=[output_key], out_keys=[out_key]),
    )
