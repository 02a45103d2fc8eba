"""``checkpoint.json``: strict JSON with a content hash, checked whole before any of it is used.

:func:`dumps` writes a checkpoint as strict JSON (a non-finite float becomes null) with
``"sha256"``: the SHA-256 of the canonical JSON of every other field (keys sorted, no spaces).
:func:`parse` reads one back (NaN/Infinity tokens, nesting deeper than :data:`MAX_DEPTH` and
non-JSON refused) and :func:`check_fields` checks every field's type, range and length against
the run's config and env; ``experiment.run`` then parses the population and verifies the hash,
all before anything in the run folder is modified. Every refusal is a
:class:`CheckpointError` naming the field. Version 1 checkpoints (written before the hash) are
read with the same checks, without the hash.
"""

from __future__ import annotations

import hashlib
import json
import math
import random
from typing import Any

import torch

from gp_torchrl.algorithms.algorithm import SEED_CALLS
from gp_torchrl.trees.export import finite_or_null

__all__ = ["CHECKPOINT_VERSION", "CheckpointError", "check_fields", "content_hash", "dumps",
           "parse", "verify_hash"]

CHECKPOINT_VERSION = 2
VERSIONS = (1, 2)  # 1: before the content hash
HASH_KEY = "sha256"
MAX_DEPTH = 32  # deeper JSON nesting than any checkpoint field has is refused
TOTALS = ("episodes", "frames", "diverged", "env_calls")
REQUIRED = ("version", "config", "generation", "wall_s", "totals", "random", "population")
OPTIONAL = ("totals_before", "algorithm", HASH_KEY)  # algorithm: its own state (distill)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used as it is (one line, naming the field)."""


def _canonical(fields: dict) -> bytes:
    return json.dumps(fields, sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=True).encode()


def content_hash(checkpoint: dict) -> str:
    """SHA-256 of the canonical JSON of every field but the hash itself."""
    return hashlib.sha256(_canonical({k: v for k, v in checkpoint.items()
                                      if k != HASH_KEY})).hexdigest()


def dumps(checkpoint: dict) -> str:
    """The text of ``checkpoint.json``: strict JSON, non-finite floats as null, with the hash."""
    fields = finite_or_null({k: v for k, v in checkpoint.items() if k != HASH_KEY})
    return json.dumps({**fields, HASH_KEY: content_hash(fields)}, allow_nan=False)


def _depth(value: Any, limit: int) -> int:
    """Nesting depth of ``value``, counted up to ``limit + 1`` at most (no recursion)."""
    stack, deepest = [(value, 1)], 0
    while stack:
        node, depth = stack.pop()
        if isinstance(node, dict | list):
            deepest = max(deepest, depth)
            if deepest > limit:
                return deepest
            stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict)
                                                  else node))
    return deepest


def _no_constant(token: str):
    raise CheckpointError(f"holds {token}, which is not JSON")


def parse(text: str) -> dict:
    """The JSON object of a checkpoint's text (CheckpointError for anything else)."""
    try:
        data = json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        raise CheckpointError(f"nested deeper than {MAX_DEPTH} levels") from None
    except json.JSONDecodeError as error:
        raise CheckpointError(f"malformed JSON ({error})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"must be a JSON object, got {type(data).__name__}")
    if _depth(data, MAX_DEPTH) > MAX_DEPTH:
        raise CheckpointError(f"nested deeper than {MAX_DEPTH} levels")
    return data


def verify_hash(data: dict) -> None:
    """The content hash of a version 2 checkpoint matches its fields (CheckpointError)."""
    if data["version"] == 1:
        return
    expected = content_hash(data)
    if data[HASH_KEY] != expected:
        raise CheckpointError(f"{HASH_KEY}: the content does not match its hash (the file was "
                              f"changed or corrupted after it was written)")


# --- the fields -----------------------------------------------------------------------------------
def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _int(value, name: str, low: int = 0, high: int | None = None) -> None:
    if not _is_int(value) or value < low or (high is not None and value > high):
        bound = f" in [{low}, {high}]" if high is not None else f" >= {low}"
        raise CheckpointError(f"{name} must be an integer{bound}, got {_short(value)}")


def _finite(value, name: str, low: float | None = None) -> None:
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not math.isfinite(value) or (low is not None and value < low)):
        bound = f" >= {low}" if low is not None else ""
        raise CheckpointError(f"{name} must be a finite number{bound}, got {_short(value)}")


def _list(value, name: str, length: int | None = None) -> None:
    if not isinstance(value, list):
        raise CheckpointError(f"{name} must be a list, got {type(value).__name__}")
    if length is not None and len(value) != length:
        raise CheckpointError(f"{name} must have {length} entries, got {len(value)}")


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _totals(value, name: str) -> None:
    if not isinstance(value, dict):
        raise CheckpointError(f"{name} must be an object, got {type(value).__name__}")
    missing, unknown = sorted(set(TOTALS) - set(value)), sorted(set(value) - set(TOTALS))
    if missing or unknown:
        raise CheckpointError(f"{name} must have exactly the keys {list(TOTALS)} (missing "
                              f"{missing}, unknown {[str(k)[:40] for k in unknown]})")
    for key in TOTALS:
        _int(value[key], f"{name}.{key}", high=SEED_CALLS if key == "env_calls" else None)


_PYTHON_STATE = random.getstate()
_TORCH_STATE_BYTES = torch.get_rng_state().numel()


def _random(value) -> None:
    if not isinstance(value, dict) or set(value) != {"python", "torch"}:
        raise CheckpointError("random must be an object with exactly the keys python and torch")
    python = value["python"]
    _list(python, "random.python", 3)
    version, state, gauss = python
    _int(version, "random.python[0]", _PYTHON_STATE[0], _PYTHON_STATE[0])
    _list(state, "random.python[1]", len(_PYTHON_STATE[1]))
    if not all(_is_int(v) and 0 <= v < 2**32 for v in state[:-1]) or not (
            _is_int(state[-1]) and 0 <= state[-1] <= len(state) - 1):
        raise CheckpointError("random.python[1] must hold 32-bit words and a position")
    if gauss is not None:
        _finite(gauss, "random.python[2]")
    try:
        random.Random().setstate((version, tuple(state), gauss))
    except (TypeError, ValueError, OverflowError) as error:
        raise CheckpointError(f"random.python is not a state of random ({error})") from None
    torch_state = value["torch"]
    _list(torch_state, "random.torch", _TORCH_STATE_BYTES)
    if not all(_is_int(v) and 0 <= v <= 255 for v in torch_state):
        raise CheckpointError("random.torch must hold bytes (integers in [0, 255])")
    try:
        torch.Generator().set_state(torch.tensor(torch_state, dtype=torch.uint8))
    except RuntimeError as error:
        raise CheckpointError(f"random.torch is not a torch RNG state ({error})".splitlines()[0]
                              ) from None


def _individual(state, name: str, keys: tuple[str, ...], required: tuple[str, ...]) -> None:
    if not isinstance(state, dict):
        raise CheckpointError(f"{name} must be an object, got {type(state).__name__}")
    missing = sorted(set(required) - set(state))
    unknown = sorted(str(k)[:40] for k in set(state) - set(keys))
    if missing or unknown:
        raise CheckpointError(f"{name}: missing key(s) {missing}, unknown key(s) {unknown}")
    _list(state["fitness"], f"{name}.fitness", 2)
    for i, value in enumerate(state["fitness"]):
        _finite(value, f"{name}.fitness[{i}]")
    _list(state["returns"], f"{name}.returns")
    for i, value in enumerate(state["returns"]):
        if value is not None:  # (null: a non-finite return, kept as NaN)
            _finite(value, f"{name}.returns[{i}]")
    for key in ("trees", "phenotype"):
        if key in keys and state.get(key) is not None:
            _list(state[key], f"{name}.{key}")
            if not state[key] or not all(isinstance(t, str) for t in state[key]):
                raise CheckpointError(f"{name}.{key} must be a non-empty list of tree texts")


def check_fields(data: dict, *, mu: int, state_keys: tuple[str, ...],
                 state_required: tuple[str, ...]) -> None:
    """Every field of a parsed checkpoint: present, of its type, in range, of its length
    (``mu`` individuals with ``state_keys``, ``state_required`` among them); CheckpointError."""
    missing = [key for key in REQUIRED if key not in data]
    if missing:
        raise CheckpointError(f"missing field(s) {missing}")
    unknown = sorted(str(k)[:40] for k in set(data) - set(REQUIRED) - set(OPTIONAL))
    if unknown:
        raise CheckpointError(f"unknown field(s) {unknown}")
    if not _is_int(data["version"]) or data["version"] not in VERSIONS:
        raise CheckpointError(f"version {_short(data['version'])}, expected one of "
                              f"{list(VERSIONS)}")
    if data["version"] >= 2 and not (isinstance(data.get(HASH_KEY), str)
                                     and len(data[HASH_KEY]) == 64):
        raise CheckpointError(f"{HASH_KEY} must be the 64 hex digits of the content hash")
    if not isinstance(data["config"], dict):
        raise CheckpointError(f"config must be an object, got {type(data['config']).__name__}")
    _int(data["generation"], "generation")
    _finite(data["wall_s"], "wall_s", low=0)
    _totals(data["totals"], "totals")
    if "totals_before" in data:
        _totals(data["totals_before"], "totals_before")
        if any(data["totals_before"][k] > data["totals"][k] for k in TOTALS):
            raise CheckpointError("totals_before must not exceed totals")
    if "algorithm" in data and not isinstance(data["algorithm"], dict | None):
        raise CheckpointError(f"algorithm must be an object, got "
                              f"{type(data['algorithm']).__name__}")
    _random(data["random"])
    _list(data["population"], "population", mu)
    for i, state in enumerate(data["population"]):
        _individual(state, f"population[{i}]", state_keys, state_required)
