"""Policies from saved entries: a ``best.json`` / ``pareto.json`` entry back as a TorchRL actor.

An entry (docs/design.md, "Run outputs") has either ``trees`` (DEAP prefix strings, one per output;
GP-DQN and Tree GP) or ``program`` (Linear GP). Trees are parsed with
:func:`gp_torchrl.trees.export.individual_from_dict` (a tokenizer and a recursive-descent parser: no
``eval``), in the primitive set named by the entry's ``primitives`` field or, for entries written
before that field existed, the default set of its ``algo`` (:data:`DEFAULT_PRIMITIVES`).

The actor is the greedy policy: argmax over the outputs (the Q-values of GP-DQN, the policy outputs
of Tree GP), or, for one bool tree on a two-action env, action 1 where the tree is true.

A Box policy's entry (continuous control) carries ``"action_bounds": [[low, ...], [high, ...]]``
(one bound per output; absent for discrete): its actor writes the outputs clipped to those bounds
(:class:`gp_torchrl.rl.actors.ClipAction`); the env must have a bounded flat Box action space of
as many dimensions, and a discrete entry needs a discrete env.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from deap import gp
from tensordict.nn import TensorDictModuleBase

from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.rl.spaces import EnvSpaces, action_bounds, probe_spaces
from gp_torchrl.trees.export import MAX_TEXT_LENGTH, individual_from_dict
from gp_torchrl.trees.forest import Forest
from gp_torchrl.trees.primitives import PRIMITIVE_SETS, PRIMITIVES, make_pset

__all__ = [
    "DEFAULT_PRIMITIVES",
    "entry_primitives",
    "entry_pset",
    "individual_from_entry",
    "max_input_index",
    "policy_from_entry",
]

DEFAULT_PRIMITIVES: dict[str, str] = {"gpdqn": "gpdqn", "treegp": "small"}
"""Primitive set (a key of :data:`PRIMITIVE_SETS`) of entries without a ``primitives`` field,
by their ``algo``."""

# an input variable x<i> as a whole token (the parser's names are [A-Za-z_][A-Za-z0-9_]*)
_VARIABLE = re.compile(r"(?<![A-Za-z0-9_])x([0-9]+)(?![A-Za-z0-9_])")


def _check_entry(entry: Any) -> None:
    if not isinstance(entry, Mapping):
        raise ValueError(f"an entry must be a JSON object, got {type(entry).__name__}")


def entry_primitives(entry: Mapping[str, Any]) -> tuple[str, ...]:
    """The primitive names of a tree entry: its ``primitives`` field (a list of names or the
    name of a set), else the default set of its ``algo``. ValueError if neither is usable."""
    _check_entry(entry)
    primitives = entry.get("primitives")
    if primitives is None:
        algo = entry.get("algo")
        if algo not in DEFAULT_PRIMITIVES:
            raise ValueError(
                f"the entry has no 'primitives' field and its algo {algo!r} has no default "
                f"primitive set (known: {sorted(DEFAULT_PRIMITIVES)})"
            )
        return PRIMITIVE_SETS[DEFAULT_PRIMITIVES[algo]]
    if isinstance(primitives, str):
        if primitives not in PRIMITIVE_SETS:
            raise ValueError(
                f"unknown primitive set {primitives!r}; known sets: {sorted(PRIMITIVE_SETS)}"
            )
        return PRIMITIVE_SETS[primitives]
    if (
        not isinstance(primitives, Sequence)
        or not primitives
        or not all(isinstance(p, str) for p in primitives)
    ):
        raise ValueError(f"'primitives' must be a non-empty list of names, got {primitives!r:.60}")
    return tuple(primitives)


def max_input_index(trees: Sequence[str]) -> int:
    """The largest ``i`` of an input variable ``x<i>`` in the tree texts (-1: none)."""
    if any(len(text) > MAX_TEXT_LENGTH for text in trees):  # (no regex over a huge text)
        raise ValueError(f"a tree text longer than {MAX_TEXT_LENGTH} characters")
    indices = [int(m.group(1)) for text in trees for m in _VARIABLE.finditer(text)]
    return max(indices, default=-1)


def _tree_texts(entry: Mapping[str, Any]) -> list[str]:
    texts = entry.get("trees")
    if not isinstance(texts, list) or not texts or not all(isinstance(t, str) for t in texts):
        raise ValueError("an entry needs 'trees': a non-empty list of strings")
    for i, text in enumerate(texts):  # (before any regex or parser reads it)
        if len(text) > MAX_TEXT_LENGTH:
            raise ValueError(f"tree {i} has {len(text)} characters (at most {MAX_TEXT_LENGTH})")
    return texts


def entry_pset(entry: Mapping[str, Any], n_inputs: int, n_actions: int, *,
               continuous: bool = False) -> gp.PrimitiveSetTyped:
    """The primitive set the entry's trees are parsed in: ``make_pset(n_inputs, primitives)``,
    with ``output_type=bool`` for one tree on a two-action env (a bool policy tree), else float
    (always float for a Box action space, ``continuous``: one tree per dimension).
    """
    names = entry_primitives(entry)
    single_bool = not continuous and len(_tree_texts(entry)) == 1 and n_actions == 2
    return make_pset(n_inputs, names, output_type=bool if single_bool else float)


def individual_from_entry(
    entry: Mapping[str, Any], n_inputs: int, n_actions: int, *, env_id: str = "the env",
    continuous: bool = False,
) -> tuple[list[gp.PrimitiveTree], gp.PrimitiveSetTyped]:
    """``(individual, pset)`` of a tree entry for an env of ``n_inputs`` features and
    ``n_actions`` actions (``continuous``: a Box of ``n_actions`` dimensions, one float tree
    each).

    ValueError (one line, naming the entry's and the env's counts) if a tree reads an input the
    env does not have, or the number of trees fits neither ``n_actions`` outputs nor one bool tree
    for two actions; :class:`gp_torchrl.trees.export.TreeParseError` (a ValueError) for a bad tree.
    """
    _check_entry(entry)
    texts = _tree_texts(entry)
    highest = max_input_index(texts)
    if highest >= n_inputs:
        raise ValueError(
            f"the entry reads input x{highest} (at least {highest + 1} inputs) but {env_id} has "
            f"{n_inputs} observation features (x0..x{n_inputs - 1})"
        )
    single_bool = not continuous and len(texts) == 1 and n_actions == 2
    if not single_bool and len(texts) != n_actions:
        what = "action dimensions" if continuous else "actions"
        raise ValueError(
            f"the entry has {len(texts)} trees (outputs) but {env_id} has {n_actions} {what}"
        )
    if single_bool and not any(PRIMITIVES[n].ret is bool for n in entry_primitives(entry)
                               if n in PRIMITIVES):
        raise ValueError(
            f"the entry has 1 tree for {env_id}'s 2 actions (a bool policy tree), but its "
            f"primitives {list(entry_primitives(entry))} return no bool: one tree per action needed"
        )
    pset = entry_pset(entry, n_inputs, n_actions, continuous=continuous)
    return individual_from_dict(entry, pset, n_outputs=len(texts)), pset


def _lineargp_policy(entry, n_inputs: int, n_actions: int, env_id: str, device,
                     box: bool = False):
    """Linear GP entry (``program``) -> argmax actor (one thresholded register: action 1 where
    it is true), or, for a Box (``box``), the outputs of a continuous program clipped to the
    entry's ``"action_bounds"``.

    NOT IN THE TESTS YET: gp_torchrl.linear was being written when this was (only a manual
    smoke check was run against it); the lead tests it. API used: ``program_from_dict(entry) ->
    Program`` (``program.spec.n_inputs``, ``.n_outputs``) and ``ProgramBatch(programs,
    device=...)``, an ``nn.Module`` mapping ``[K, B, n]`` to ``[K, B, A]``.
    """
    try:
        from gp_torchrl.linear import ProgramBatch, program_from_dict
    except ImportError as error:
        raise ValueError(
            f"the entry holds a Linear GP 'program' but gp_torchrl.linear cannot be imported "
            f"({error})"
        ) from None
    program = program_from_dict(entry)  # ProgramParseError (a ValueError), nothing evaluated
    spec = getattr(program, "spec", None)
    have_inputs = getattr(spec, "n_inputs", None)
    have_outputs = getattr(spec, "n_outputs", None)
    if have_inputs != n_inputs:
        raise ValueError(
            f"the Linear GP program reads {have_inputs} inputs but {env_id} has {n_inputs} "
            f"observation features"
        )
    continuous = bool(getattr(spec, "continuous", False))
    if continuous != box:
        raise ValueError(
            "the Linear GP program is continuous but the entry has no 'action_bounds'"
            if continuous else
            "the entry has 'action_bounds' but its Linear GP program is not continuous"
        )
    if box:
        if have_outputs != n_actions:
            raise ValueError(f"the Linear GP program has {have_outputs} outputs but {env_id} "
                             f"has {n_actions} action dimensions")
        low, high = action_bounds(entry["action_bounds"], have_outputs)
        return make_policy_actor(ProgramBatch([program], device=device), action_low=low,
                                 action_high=high)
    if have_outputs != n_actions and not (have_outputs == 1 and n_actions == 2):
        raise ValueError(
            f"the Linear GP program has {have_outputs} outputs but {env_id} has {n_actions} "
            f"actions"
        )
    return make_policy_actor(ProgramBatch([program], device=device))


def _entry_kind(entry: Mapping[str, Any], spaces: EnvSpaces, env_id: str) -> bool:
    """True for a Box policy's entry (one with ``"action_bounds"``, whatever its value), checked
    against the env's kind of action space."""
    if "action_bounds" not in entry:
        if spaces.continuous:
            raise ValueError(
                f"the entry is a discrete policy (no 'action_bounds') but {env_id} has a Box "
                f"action space of {spaces.n_actions} dimensions"
            )
        return False
    if not spaces.continuous:
        raise ValueError(
            f"the entry is a Box policy ('action_bounds') but {env_id} has a Discrete action "
            f"space of {spaces.n_actions} actions"
        )
    return True


def policy_from_entry(
    entry: Mapping[str, Any], env_id: str, device="cpu", *, from_file: bool = True
) -> TensorDictModuleBase:
    """The greedy TorchRL actor of a saved entry, for the Gymnasium env ``env_id``.

    Reads ``"observation"`` ``[K, N, n]`` (K = 1: one individual; ``[1, N, n]`` as
    :func:`gp_torchrl.rl.envs.make_lanes` gives with one individual) and writes ``"action"``
    ``[1, N]`` (plus the raw outputs under ``"policy_output"``); for a Box policy's entry (one
    with ``"action_bounds"``), ``"action"`` ``[1, N, A]``: the outputs clipped to the entry's
    bounds. ``n``, the number of actions (or action dimensions) and the kind of action space
    come from the env (:func:`gp_torchrl.rl.spaces.probe_spaces`). ``from_file`` (the default:
    an entry's env, or an id beside it in a saved file): the id must be registered already and
    is never imported (:func:`gp_torchrl.rl.spaces.resolve_env_id`).

    Raises ValueError (one line) for an unknown or unsuitable env, a malformed entry, an unknown
    token or primitive, bad ``"action_bounds"`` (not finite numbers, a low not below its high,
    not one pair per output), or an entry whose inputs, outputs or kind of actions do not fit
    the env.
    """
    _check_entry(entry)
    spaces = probe_spaces(env_id, from_file=from_file)
    n_inputs, n_actions = spaces.n_inputs, spaces.n_actions
    box = _entry_kind(entry, spaces, env_id)
    if "trees" not in entry and "program" in entry:
        return _lineargp_policy(entry, n_inputs, n_actions, env_id, device, box)
    individual, pset = individual_from_entry(entry, n_inputs, n_actions, env_id=env_id,
                                             continuous=box)
    forest = Forest([individual], pset, device=device)
    if not box:
        return make_policy_actor(forest)
    low, high = action_bounds(entry["action_bounds"], len(individual))
    return make_policy_actor(forest, action_low=low, action_high=high)
