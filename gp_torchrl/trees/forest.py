"""Forest: a population of GP trees as one batched, differentiable torch program.

The trees are compiled into one level-wise program (:mod:`gp_torchrl.trees.program`: a value
buffer whose (height, primitive) groups are each one vectorised op). This module holds what runs
it: the autograd Functions, the ``torch.compile`` custom op, the self-describing state and the
:class:`Forest` module itself.

Backward is a hand-written reverse sweep over the same groups (``_ForestFunction``, on
:meth:`ForestProgram.backward <gp_torchrl.trees.program.ForestProgram.backward>`), which
accumulates gradients into a buffer ``G`` with ``index_add_``. Letting autograd differentiate
the gathers would allocate a zero tensor the size of the whole buffer for every gather.

Without gradients on the CPU, forward runs a compiled C++ interpreter of the same trees instead
(``gp_torchrl.native``: one call per forward, values kept in cache, same semantics); the torch
path above stays for gradients, other devices, and when the extension cannot be built.
"""

from __future__ import annotations

import copy
import itertools
import re
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from deap import gp
from torch import nn

from gp_torchrl import native as _native
from gp_torchrl.trees.primitives import DIV_EPS, EXP_MAX, LOG_EPS
from gp_torchrl.trees.program import (
    ARITIES,
    LEAF_CONST,
    LEAF_FIXED,
    LEAF_VAR,
    N_LEAF_KINDS,
    NATIVE_DTYPES,
    NATIVE_RAW,
    OPS,
    ForestProgram,
    check_individuals,
    compile_trees,
    layout,
    short_repr,
    terminal_kinds,
)

__all__ = ["Forest", "STATE_FORMAT"]


class _ForestFunction(torch.autograd.Function):
    """Forest forward with a hand-written reverse sweep (see ``ForestProgram.backward``)."""

    @staticmethod
    def forward(ctx, constants, inputs, program, per_individual, n_individuals):
        values, gathered = program.evaluate(constants, inputs, per_individual)
        ctx.save_for_backward(values, *gathered)
        ctx.program = program
        ctx.per_individual = per_individual
        ctx.inputs_shape = inputs.shape
        ctx.constants_shape = constants.shape
        return values.index_select(0, program.roots)  # [K * A, B]

    @staticmethod
    def backward(ctx, grad_roots):
        values, *gathered = ctx.saved_tensors
        program: ForestProgram = ctx.program
        need_constants, need_inputs = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        grads = program.backward(values, gathered, grad_roots.contiguous(), all_rows=need_inputs)
        grad_constants = grad_inputs = None
        if need_constants:
            grad_constants = _constant_gradients(program, grads, ctx.constants_shape)
        if need_inputs:
            grad_inputs = grads[program.input_rows]
            if not ctx.per_individual:  # shared inputs: sum over individuals
                grad_inputs = grad_inputs.view(program.n_individuals, *ctx.inputs_shape).sum(0)
        return grad_constants, grad_inputs, None, None, None


# held equal to _ForestFunction (the torch sweep) by tests/test_forest.py::
# test_compiled_gradients_equal_the_torch_sweep_bit_for_bit
class _CompiledForestFunction(torch.autograd.Function):
    """:class:`_ForestFunction` for gradients to the constants alone, in the compiled evaluator:
    the torch program's value buffer (``_native.evaluate_rows``) and its reverse sweep
    (``_native.sweep``, the kernels of ``program._BACKWARD``), with the roundings of the torch
    kernels, so outputs and gradients are the torch path's bit for bit (a test holds them equal)."""

    @staticmethod
    def forward(ctx, constants, observation, compiled):
        values = compiled.forward(constants.detach(), observation)
        ctx.save_for_backward(values)
        ctx.compiled = compiled
        ctx.constants_shape = constants.shape
        return values.index_select(0, compiled.program.roots)  # [K * A, B]

    @staticmethod
    def backward(ctx, grad_roots):
        (values,) = ctx.saved_tensors
        compiled = ctx.compiled
        grads = compiled.sweep(values, grad_roots.contiguous())
        return _constant_gradients(compiled.program, grads, ctx.constants_shape), None, None


def _constant_gradients(program: ForestProgram, grads: torch.Tensor, shape) -> torch.Tensor:
    """``[K, C_max]`` gradients of the constants from a sweep's ``grads [n_nodes, B]``."""
    grad_constants = grads.new_zeros(shape)
    grad_constants.view(-1).index_add_(0, program.const_src, grads[: program.n_const].sum(dim=1))
    return grad_constants


@dataclass
class _Compiled:
    """What :class:`_CompiledForestFunction` calls: the forward and the sweep, bound."""

    forward: object
    sweep: object
    program: ForestProgram


# --- torch.compile: the Forest as a custom op --------------------------------------------------
# Dynamo cannot trace the compiled evaluator (a ctypes call) nor the torch program's Python
# bookkeeping; under torch.compile the forward is one opaque op instead, which runs the eager
# code (so outputs and gradients are eager's). Ops take no Python objects: a Forest is found by
# its handle, an int64 scalar *tensor* holding its id in a weak registry. A tensor is an input
# of the graph, not a constant baked into it, so one compiled graph serves every Forest of one
# layout (K, A, n_inputs: what the guards and the fake implementation read): a population, a
# target copy, a deepcopy, other trees; an int id would be a constant and recompile for each.
_FORESTS: weakref.WeakValueDictionary[int, Forest] = weakref.WeakValueDictionary()
_FOREST_IDS = itertools.count()


def _forest_of(handle: torch.Tensor) -> Forest:
    return _FORESTS[int(handle)]


@torch.library.custom_op("gp_torchrl::forest", mutates_args=())
def _forest_op(
    constants: torch.Tensor, observation: torch.Tensor, handle: torch.Tensor, n_outputs: int,
    per_individual: bool, grad_path: bool,
) -> torch.Tensor:
    """``[K, B, A]`` outputs of the forest of ``handle`` (:meth:`Forest._eager_outputs`)."""
    forest = _forest_of(handle)
    with torch.no_grad():
        return forest._eager_outputs(constants, observation, per_individual, grad_path).contiguous()


@_forest_op.register_fake
def _forest_op_fake(constants, observation, handle, n_outputs, per_individual, grad_path):
    return constants.new_empty((constants.shape[0], observation.shape[-2], n_outputs))


@torch.library.custom_op("gp_torchrl::forest_backward", mutates_args=())
def _forest_backward_op(
    grad_out: torch.Tensor, constants: torch.Tensor, observation: torch.Tensor,
    handle: torch.Tensor, per_individual: bool, need_observation: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradients to the constants and the observations (zeros unless ``need_observation``) of
    ``(grad_out * outputs).sum()``: the torch program's reverse sweep (which the compiled
    evaluator's equals bit for bit)."""
    program: ForestProgram = _forest_of(handle)._program
    k, n_inputs = program.n_individuals, program.n_inputs
    if per_individual:
        inputs = observation.transpose(1, 2).reshape(k * n_inputs, -1)
    else:
        inputs = observation.t().contiguous()
    grad_roots = grad_out.transpose(1, 2).reshape(-1, grad_out.shape[1])  # [K * A, B]
    with torch.no_grad():
        values, gathered = program.evaluate(constants, inputs, per_individual)
        grads = program.backward(values, gathered, grad_roots.contiguous(), need_observation)
        grad_constants = _constant_gradients(program, grads, constants.shape)
        if not need_observation:
            return grad_constants, torch.zeros_like(observation)
        grad_inputs = grads[program.input_rows]  # [K * n, B]
        if per_individual:
            grad_observation = grad_inputs.view(k, n_inputs, -1).transpose(1, 2)
        else:
            grad_observation = grad_inputs.view(k, n_inputs, -1).sum(0).t()
        return grad_constants, grad_observation.contiguous()


@_forest_backward_op.register_fake
def _forest_backward_op_fake(grad_out, constants, observation, handle, per_individual,
                             need_observation):
    return torch.empty_like(constants), torch.empty_like(observation)


def _forest_op_setup(ctx, inputs, output):
    constants, observation, handle, _, per_individual, _ = inputs
    ctx.save_for_backward(constants, observation, handle)
    ctx.per_individual = per_individual


def _forest_op_backward(ctx, grad_out):
    constants, observation, handle = ctx.saved_tensors
    need_constants, need_observation = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
    grad_constants, grad_observation = torch.ops.gp_torchrl.forest_backward(
        grad_out, constants, observation, handle, ctx.per_individual, need_observation
    )
    return (grad_constants if need_constants else None,
            grad_observation if need_observation else None, None, None, None, None)


_forest_op.register_autograd(_forest_op_backward, setup_context=_forest_op_setup)


# --- self-describing state ----------------------------------------------------------------------
STATE_FORMAT = "gp_torchrl.Forest/1"
"""The ``format`` of a Forest's extra state (``state_dict()["_extra_state"]``)."""
_CONSTANT_TOKEN = "c"  # a trainable constant in the state's tree strings (values: "constants")
_CONSTANT_RE = re.compile(r"\bc\b")


def _tree_structure(tree, kinds) -> str:
    """DEAP prefix string of ``tree`` with every trainable constant written as ``c``."""
    out: list[str] = []
    stack: list[list] = []  # [node, argument strings]
    for node in tree:
        stack.append([node, []])
        while len(stack[-1][1]) == stack[-1][0].arity:
            node, args = stack.pop()
            if node.arity:
                text = f"{node.name}({', '.join(args)})"
            elif kinds.get(node.name, (None,))[0] == LEAF_CONST:
                text = _CONSTANT_TOKEN
            else:
                text = node.name
            if not stack:
                out.append(text)
                break
            stack[-1][1].append(text)
    return out[0]


def _pset_description(pset) -> dict:
    names = getattr(pset, "gp_torchrl_primitives", None)
    if names is None:  # a set not made by make_pset: its primitives' names, in order
        names = [p.name for prims in pset.primitives.values() for p in prims]
    return {
        "n_inputs": len(pset.arguments),
        "primitives": list(names),
        "output_type": "bool" if pset.ret is bool else "float",
    }


def _state_error(message: str) -> ValueError:
    return ValueError(f"Forest state: {message}")


class Forest(nn.Module):
    """A population of K individuals x A GP trees as one batched, differentiable module.

    Args:
        individuals: K individuals, each a sequence of A ``deap.gp.PrimitiveTree`` (one tree
            per output, e.g. per action's Q-value).
        pset: the DEAP primitive set the trees were built from (``gp_torchrl.make_pset``).
        device: where the constants and the compiled program live.
        dtype: floating dtype of the constants and the computation (float32 by default).
        single: one individual, batch-first: ``[*batch, n_inputs] -> [*batch, A]`` (the
            drop-in for an MLP in a TorchRL script); K must be 1.

    Attributes:
        constants: ``nn.Parameter [K, C_max]``, every trainable constant (row k holds
            individual k's constants in prefix order over its trees; the rest is padding, which
            gets zero gradient).
        n_constants: ``[K]`` number of constants of each individual.

    Without gradients (grad mode off, or neither the constants nor the observations require
    grad) on the CPU, forward runs the compiled evaluator of ``gp_torchrl.native`` (see
    ``native``); otherwise, or where it cannot be built, the torch program: without gradients
    ``chunk_elements // n_nodes`` observation columns at a time (a cache-sized value buffer), with
    gradients the whole batch at once.

    Forward (see :meth:`forward`): a population maps ``[K, *batch, n_inputs]`` (each
    individual its own observations) to ``[K, *batch, A]``; ``shared=True`` gives the same
    ``[*batch, n_inputs]`` to every individual. ``single=True`` (K = 1) is batch-first, as any
    TorchRL network: ``[*batch, n_inputs] -> [*batch, A]``, unbatched ``[n_inputs]`` included.
    Bool-valued trees output 0.0 / 1.0.

    The module state (``state_dict``) holds the constants and, as extra state, the trees
    (prefix strings, constants as ``c``) and the primitive set's description: loading it into a
    Forest of other trees is refused, and :meth:`from_state_dict` rebuilds the Forest from it
    alone (``torch.load(weights_only=True)`` reads it: plain lists, strings and numbers).

    Under ``torch.compile`` (``fullgraph=True`` included) forward calls the custom op
    ``torch.ops.gp_torchrl.forest`` (a fake implementation gives its shapes; its backward is
    the op ``gp_torchrl::forest_backward``), which runs the eager code: outputs and gradients
    are eager's.
    """

    chunk_elements: int = 1 << 21
    """Size (in elements) of the value buffer of one column chunk in no-grad torch evaluation."""

    native: bool = True
    """Use the compiled CPU evaluator for no-grad forwards (when it builds, and unless the
    environment variable ``GP_TORCHRL_NATIVE`` is 0). CUDA uses the torch path."""

    native_grad: bool = True
    """With ``native``: a forward that needs gradients to the constants alone (observations
    without grad) and its backward run in the compiled evaluator too (the same outputs and
    gradients as the torch program's, bit for bit); gradients to the observations, and
    ``native_grad = False``, run the torch program and its hand-written sweep."""

    native_chunk: int = 256
    """Observation rows per chunk of the compiled evaluator."""

    def __init__(
        self,
        individuals: Sequence[Sequence[gp.PrimitiveTree]],
        pset,
        *,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
        single: bool = False,
    ):
        super().__init__()
        if not dtype.is_floating_point:
            raise ValueError(f"dtype must be a floating dtype, got {dtype}")
        self.individuals = list(individuals)
        self.n_outputs = check_individuals(self.individuals)
        if single and len(self.individuals) != 1:
            raise ValueError(
                f"single=True is a Forest of one individual, got {len(self.individuals)}"
            )
        self.single = bool(single)
        self.n_inputs = len(pset.arguments)
        self.pset = pset
        raw = compile_trees(self.individuals, pset)
        self.n_constants = [len(v) for v in raw["const_values"]]
        c_max = max(1, max(self.n_constants))
        init = np.zeros((len(self.individuals), c_max), dtype=np.float64)
        for k, values in enumerate(raw["const_values"]):
            init[k, : len(values)] = values
        self.constants = nn.Parameter(torch.as_tensor(init, dtype=dtype, device=device))
        self._program = layout(
            raw, len(self.individuals), self.n_inputs, c_max, dtype, self.constants.device
        )
        self._n_tree_nodes = len(raw["key"])
        self._const_positions = raw["const_positions"]
        self._native_raw = {name: raw[name] for name in NATIVE_RAW}
        self._constants_shape = self.constants.shape
        self._native_program: _native.NativeProgram | None = None  # built at first use
        self._register()

    def _register(self) -> None:
        """Give this Forest its own handle for the ``torch.compile`` custom op: its id in an
        int64 scalar tensor (a graph input, so Forests of one layout share a compiled graph;
        a plain attribute, not a buffer: never in the state, never moved by ``.to()``)."""
        op_id = next(_FOREST_IDS)
        self._op_handle = torch.tensor(op_id, dtype=torch.int64)
        _FORESTS[op_id] = self

    def __setstate__(self, state):  # copy.deepcopy: the copy gets an id of its own
        super().__setstate__(state)
        self._register()

    # --- self-describing state -----------------------------------------------------------------
    def tree_strings(self) -> list[list[str]]:
        """Each individual's trees as prefix strings with trainable constants as ``c``."""
        kinds = terminal_kinds(self.pset)
        return [[_tree_structure(tree, kinds) for tree in ind] for ind in self.individuals]

    def get_extra_state(self) -> dict:
        """The trees and the primitive set, in plain lists and strings (see :class:`Forest`)."""
        return {
            "format": STATE_FORMAT,
            "single": self.single,
            "dtype": str(self.constants.dtype).removeprefix("torch."),
            "pset": _pset_description(self.pset),
            "trees": self.tree_strings(),
        }

    def _check_state(self, state) -> None:
        if not isinstance(state, Mapping) or state.get("format") != STATE_FORMAT:
            raise _state_error(f"not a {STATE_FORMAT} state: {short_repr(state)}")
        theirs, ours = state.get("pset"), _pset_description(self.pset)
        if theirs != ours:
            raise _state_error(
                f"the state's primitive set {short_repr(theirs)} is not this Forest's "
                f"{short_repr(ours)}"
            )
        trees, mine = state.get("trees"), self.tree_strings()
        if not isinstance(trees, list) or len(trees) != len(mine):
            n = len(trees) if isinstance(trees, list) else "no"
            raise _state_error(f"the state holds {n} individuals, this Forest {len(mine)}")
        for k, (their_ind, my_ind) in enumerate(zip(trees, mine, strict=True)):
            if their_ind != my_ind:
                raise _state_error(
                    f"refused: it is of other trees (individual {k}: {short_repr(their_ind)} in "
                    f"the state, {short_repr(my_ind)} here); Forest.from_state_dict rebuilds its "
                    "Forest"
                )

    def set_extra_state(self, state) -> None:
        self._check_state(state)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # check the trees before any constant is copied: a refused state changes nothing
        key = prefix + "_extra_state"
        if key in state_dict:
            self._check_state(state_dict[key])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @classmethod
    def from_state_dict(
        cls, state_dict: Mapping[str, object], *, prefix: str = "",
        device: torch.device | str | None = None,
    ) -> Forest:
        """The Forest whose ``state_dict()`` this is (keys under ``prefix``), rebuilt from it
        alone: the primitive set from its description (``make_pset``), the trees parsed by
        :func:`gp_torchrl.parse_tree` (nothing evaluated), the constants loaded and written
        back into the trees."""
        from gp_torchrl.trees.export import parse_tree
        from gp_torchrl.trees.primitives import make_pset

        state = state_dict.get(prefix + "_extra_state")
        constants = state_dict.get(prefix + "constants")
        if not isinstance(state, Mapping) or state.get("format") != STATE_FORMAT:
            raise _state_error(f"no {STATE_FORMAT} extra state under {prefix + '_extra_state'!r}")
        if not isinstance(constants, torch.Tensor):
            raise _state_error(f"no constants tensor under {prefix + 'constants'!r}")
        try:
            desc, trees = state["pset"], state["trees"]
            pset = make_pset(int(desc["n_inputs"]), list(desc["primitives"]),
                             output_type=bool if desc["output_type"] == "bool" else float)
            individuals = [[parse_tree(_CONSTANT_RE.sub("0.0", text), pset) for text in ind]
                           for ind in trees]
        except (KeyError, TypeError, ValueError) as e:
            raise _state_error(f"cannot rebuild the trees: {e}") from None
        forest = cls(individuals, pset, device=device, dtype=constants.dtype,
                     single=bool(state.get("single", False)))
        forest.load_state_dict({k[len(prefix):]: v for k, v in state_dict.items()
                                if k.startswith(prefix) and k[len(prefix):] in (
                                    "constants", "_extra_state")})
        forest.write_back()
        return forest

    @property
    def n_individuals(self) -> int:
        return len(self.individuals)

    @property
    def n_nodes(self) -> int:
        """Total number of nodes over all K x A trees."""
        return self._n_tree_nodes

    def _apply(self, fn, recurse=True):
        super()._apply(fn, recurse)
        self._program = self._program.apply(fn)
        return self

    def extra_repr(self) -> str:
        return (
            f"individuals={self.n_individuals}, outputs={self.n_outputs}, "
            f"inputs={self.n_inputs}, nodes={self.n_nodes}, "
            f"constants={sum(self.n_constants)}"
        )

    def forward(self, observation: torch.Tensor, *, shared: bool | None = None) -> torch.Tensor:
        """Outputs of every tree.

        * ``single=True``: ``[*batch, n_inputs] -> [*batch, A]`` (``[n_inputs] -> [A]``).
        * a population, ``shared`` False or left out: ``[K, *batch, n_inputs]`` (individual k
          reads ``observation[k]``) ``-> [K, *batch, A]``;
        * ``shared=True``: ``[*batch, n_inputs]`` given to every individual ``-> [K, *batch, A]``.

        A 2-D ``[X, n_inputs]`` given to a population without ``shared`` is an error: it reads
        as K individuals of one observation each or as X observations shared by all, and a
        batch size can equal K (``ParallelEnv(K)``). Say which: ``shared=False`` or ``True``.
        """
        n_individuals, n_inputs = self.n_individuals, self.n_inputs
        if observation.dim() == 0 or observation.shape[-1] != n_inputs:
            raise ValueError(
                f"observations must end with {n_inputs} features, got shape "
                f"{tuple(observation.shape)}"
            )
        if self.single:
            if shared is not None:
                raise ValueError("a single=True Forest reads [*batch, n_inputs]: no shared=")
            batch = observation.shape[:-1]
            out = self._outputs(observation.reshape(1, -1, n_inputs), True)
            return out.reshape(*batch, self.n_outputs)
        if shared is None:
            if observation.dim() == 2 and observation.shape[0] != n_individuals:
                raise ValueError(
                    f"observations of shape {tuple(observation.shape)} for a Forest of "
                    f"{n_individuals} individuals: pass shared=True to give [B, {n_inputs}] to "
                    "every individual (never inferred; a single-individual Forest: single=True, "
                    "batch-first)"
                )
            if observation.dim() == 2:
                raise ValueError(
                    f"observations of shape {tuple(observation.shape)} for a Forest of "
                    f"{n_individuals} individuals could be read two ways: pass shared=False "
                    f"for [K, {n_inputs}] (one observation per individual) or shared=True for "
                    f"[B, {n_inputs}] given to every individual (a single-individual Forest: "
                    "single=True, batch-first)"
                )
            shared = False
        if shared:
            batch = observation.shape[:-1]
            out = self._outputs(observation.reshape(-1, n_inputs), False)
        else:
            if observation.dim() < 2 or observation.shape[0] != n_individuals:
                raise ValueError(
                    f"observations of shape {tuple(observation.shape)}: the leading dim must be "
                    f"the {n_individuals} individuals ([K, *batch, {n_inputs}]; shared=True "
                    f"gives [*batch, {n_inputs}] to every individual, single=True makes a "
                    "batch-first Forest of one individual)"
                )
            batch = observation.shape[1:-1]
            out = self._outputs(observation.reshape(n_individuals, -1, n_inputs), True)
        return out.reshape(n_individuals, *batch, self.n_outputs)

    def _outputs(self, observation: torch.Tensor, per_individual: bool) -> torch.Tensor:
        """``[K, B, n]`` (``per_individual``) or ``[B, n]`` observations -> ``[K, B, A]``."""
        constants = self.constants
        if observation.dtype != constants.dtype or observation.device != constants.device:
            # (env lanes live on the CPU: a CUDA Forest takes their observations as they come)
            observation = observation.to(device=constants.device, dtype=constants.dtype)
        needs_grad = torch.is_grad_enabled() and (
            constants.requires_grad or observation.requires_grad
        )
        if torch.compiler.is_compiling():
            return torch.ops.gp_torchrl.forest(
                constants, observation, self._op_handle, self.n_outputs, per_individual,
                needs_grad,
            )
        return self._eager_outputs(constants, observation, per_individual, needs_grad)

    def _eager_outputs(self, constants, observation, per_individual: bool, needs_grad: bool):
        """:meth:`_outputs` outside ``torch.compile`` (the compiled evaluator or the torch
        program; with ``needs_grad`` their autograd functions)."""
        n_individuals, n_inputs = self.n_individuals, self.n_inputs
        module = None if needs_grad else self._native_module(constants)
        # gradients to the constants alone: the compiled forward and sweep, where they may run
        compiled = None
        if needs_grad and not observation.requires_grad:
            compiled = self._compiled_grad(constants)
        if module is not None:
            return self._native_forward(module, constants, observation, per_individual)
        elif compiled is not None:
            roots = _CompiledForestFunction.apply(constants, observation.contiguous(), compiled)
            out = roots.view(n_individuals, self.n_outputs, -1).transpose(1, 2)  # [K, B, A]
        else:
            if per_individual:
                inputs = observation.transpose(1, 2).reshape(n_individuals * n_inputs, -1)
            else:
                inputs = observation.t().contiguous()
            if needs_grad:
                roots = _ForestFunction.apply(
                    constants, inputs, self._program, per_individual, n_individuals
                )  # [K * A, B]
                out = roots.view(n_individuals, self.n_outputs, -1).transpose(1, 2)
            else:
                chunk = max(16, self.chunk_elements // max(1, self._program.n_nodes))
                roots = self._program.evaluate_roots(constants, inputs, per_individual, chunk)
                out = roots.view(-1, n_individuals, self.n_outputs).transpose(0, 1)  # [K, B, A]
        return out

    def _native_module(self, constants: torch.Tensor):
        """The compiled evaluator's module when it may run this forward, else None."""
        if (
            not self.native
            or not constants.is_cpu
            or constants.dtype not in NATIVE_DTYPES
            or constants.shape != self._constants_shape  # e.g. functional_call: torch decides
            or not _native.enabled()
        ):
            return None
        return _native.load()

    def _compiled_grad(self, constants: torch.Tensor) -> _Compiled | None:
        """The compiled forward and sweep for gradients to the constants alone, or None where
        they may not run (see :attr:`native_grad`)."""
        module = self._native_module(constants) if self.native_grad else None
        if module is None:
            return None
        native = self._native_program_for(constants)
        program = self._program
        n_nodes, rows = program.n_nodes, program.input_rows

        def forward(constants: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
            return _native.evaluate_rows(module, native, constants.contiguous(), observation,
                                         observation.dim() == 3, n_nodes, rows.start)

        def sweep(values: torch.Tensor, grad_roots: torch.Tensor) -> torch.Tensor:
            return _native.sweep(module, native, values, grad_roots, program.n_const, rows.stop)

        return _Compiled(forward, sweep, program)

    def _native_program_for(self, constants: torch.Tensor) -> _native.NativeProgram:
        if self._native_program is None:
            self._native_program = _native.build_program(
                self._native_raw, OPS, ARITIES, constants.shape[1],
                (LEAF_CONST, LEAF_FIXED, LEAF_VAR), N_LEAF_KINDS, self._program.node_rows,
                self._program.node_place,
            )
        return self._native_program

    # held equal to Forest.forward by tests/test_forest.py::
    # test_numpy_forward_gives_forwards_outputs
    def numpy_forward(self, rows: int):
        """The compiled evaluator bound to this forest's current constants, as a function of
        numpy observations ``[K * rows, n_inputs]`` (row ``k * rows + j``: individual k's row
        j) returning ``[K, rows, A]`` numpy outputs, the values :meth:`forward` gives; or None
        where :meth:`forward` would not run the compiled evaluator (a CUDA forest, a dtype it
        does not take, the evaluator unavailable).

        For narrow calls in a loop (an assessment's steps): no tensors are made per call. The
        output array is reused by the next call, and the constants are the ones at binding
        time (no autograd)."""
        constants = self.constants.detach()
        module = self._native_module(constants)
        if module is None:
            return None
        program = self._native_program_for(constants)
        constants = constants.contiguous()
        dtype = np.float64 if constants.dtype is torch.float64 else np.float32
        out = np.empty((self.n_individuals, rows, self.n_outputs), dtype=dtype)
        shape = (self.n_individuals * rows, self.n_inputs)
        fixed = (constants.dtype is torch.float64, program.code_ptr, program.tree_start_ptr,
                 program.n_trees, self.n_outputs, program.n_slots, self.n_inputs, rows,
                 max(1, int(self.native_chunk)), constants.data_ptr(), program.literals_ptr)
        eps = (DIV_EPS, LOG_EPS, EXP_MAX)
        out_ptr, obs_ptr = out.ctypes.data, _native.DataPointer()

        def forward(observation: np.ndarray) -> np.ndarray:
            observation = np.ascontiguousarray(observation, dtype=dtype)
            if observation.shape != shape:
                raise ValueError(f"expected observations of shape {shape}, got "
                                 f"{observation.shape}")
            module.evaluate(*fixed, obs_ptr(observation), True, out_ptr, *eps)
            return out

        forward.constants = constants  # (kept alive with the function)
        return forward

    # held equal to the torch program (ForestProgram.evaluate) by tests/test_forest.py::
    # test_native_matches_torch_path
    def _native_forward(self, module, constants, observation, per_individual) -> torch.Tensor:
        """``[K, B, A]`` from the compiled evaluator (no autograd)."""
        program = self._native_program_for(constants)
        if not observation.is_cpu:  # the torch path would copy it over as well
            observation = observation.cpu()
        observation = observation.contiguous()
        out = constants.new_empty((self.n_individuals, observation.shape[-2], self.n_outputs))
        _native.evaluate(
            module, program, constants.contiguous(), observation, out, per_individual,
            self.native_chunk,
        )
        return out

    @torch.no_grad()
    def write_back(self) -> list:
        """Write the current constants into the DEAP trees (Lamarckian inheritance).

        Replaces each constant node of ``self.individuals`` in place with a copy carrying the
        trained value (as a Python float, so a re-compiled Forest reproduces the outputs
        exactly). Returns the individuals.
        """
        values = self.constants.detach().cpu().to(torch.float64).tolist()
        for individual, positions, row in zip(
            self.individuals, self._const_positions, values, strict=True
        ):
            for (a, pos), value in zip(positions, row[: len(positions)], strict=True):
                tree = individual[a]
                node = copy.copy(tree[pos])
                node.value = value
                tree[pos] = node
        return self.individuals
