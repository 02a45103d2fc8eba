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

import copy
import dataclasses
import hashlib
import json
import math
import random
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.algorithms.algorithm import Algorithm
from gp_torchrl.algorithms.constant_search import ConstantSearchSettings
from gp_torchrl.rl.env_config import SEED_CALLS
from gp_torchrl.run.config import ConfigError
from gp_torchrl.run.files import UnsafePath, finite_or_null, folder_file, read_bytes

__all__ = ["CHECKPOINT_VERSION", "CheckpointError", "accept_checkpoint", "check_fields",
           "content_hash", "dumps", "parse", "random_states", "read_checkpoint", "run_config",
           "set_random_states", "verify_hash"]

CHECKPOINT_VERSION = 2
VERSIONS = (1, 2)  # 1: before the content hash
HASH_KEY = "sha256"
MAX_DEPTH = 32  # deeper JSON nesting than any checkpoint field has is refused
MAX_BYTES = 1 << 30  # a larger checkpoint.json is refused before it is read
# keys of an algorithm's state naming a file of the run folder, whose SHA-256 the state holds
# under "sha256" (distill's DAgger dataset, GP-DQN's injection learner)
STATE_FILES = ("dataset", "learner")
VERSION_2_FIELDS = ("algorithm", HASH_KEY)  # fields after version 1: none in a version 1 file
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


def check_state_files(data: dict, folder: Path) -> None:
    """The files an algorithm's state names (:data:`STATE_FILES`): plain names inside the run
    folder (no separator, not ``..``, not absolute), regular files (not links), of the SHA-256
    the state holds: checked before the algorithm is built (CheckpointError)."""
    state = data.get("algorithm")
    if not isinstance(state, dict):
        return
    for name in STATE_FILES:
        if name not in state:
            continue
        try:
            path = folder_file(folder, state[name])
            content = read_bytes(path)
        except UnsafePath as error:
            raise CheckpointError(f"algorithm.{name}: {error}") from None
        except FileNotFoundError:
            raise CheckpointError(f"algorithm.{name}: {state[name]} is missing") from None
        except OSError as error:
            raise CheckpointError(f"algorithm.{name}: {state[name]} cannot be read "
                                  f"({error.strerror})") from None
        if hashlib.sha256(content).hexdigest() != state.get("sha256"):
            raise CheckpointError(f"algorithm.{name}: {state[name]} does not match the "
                                  f"checkpoint (sha256 differs)")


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
    newer = [key for key in VERSION_2_FIELDS if key in data]
    if data["version"] == 1 and newer:  # (a version 2 file edited to skip its hash)
        raise CheckpointError(f"version 1 but it holds version 2 field(s) {newer}: a version "
                              f"1 checkpoint has none of {list(VERSION_2_FIELDS)}")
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


# --- compatibility: which checkpoint belongs to which config -------------------------------------
# keys that do not change what the generations compute: a finished run resumed with other values
# only redoes its final outputs (e.g. another final pick or more final episodes)
_NOT_GENERATIONS = ("progress", "resume", "final_eval_episodes", "logger", "algo.final_pick",
                    "algo.final_pick_share", "algo.final_pick_min_episodes", "final_prune",
                    "final_validation", "final_search",
                    "env.workers")  # (every W gives the same lanes: a run resumes on any W)


# the constant search's keys added after the search itself
_SEARCH_KEYS_ADDED_LATER = ("insert_rate", "shrink_rate", "mutants", "ties", "max_complexity",
                            "insert_grid", "scale_rate", "scale_grid", "max_episodes")


# keys added to the config after runs were made, each with the value under which the code
# computes what it computed before the key existed: a checkpoint written before the key (so
# without it) resumes under that value, and only under that value
_ADDED_LATER = {
    "algo.dqn.train_freq": 1,
    "evolution.distinct_objectives": False,
    # (before the whole search: the searches of older checkpoints lack these nine)
    "algo.constant_search.insert_rate": 0.0,
    "algo.constant_search.shrink_rate": 0.0,
    "algo.constant_search.mutants": 1,
    "algo.constant_search.ties": "accept",
    "algo.constant_search.max_complexity": None,
    "algo.constant_search.insert_grid": 0,
    "algo.constant_search.scale_rate": 0.0,
    "algo.constant_search.scale_grid": [0.5, 2.0, 4.0, 8.0],
    "algo.constant_search.max_episodes": None,
    # (composed from the schema's defaults since conf/ holds only what differs: keys the YAML of
    # some options left out before, at the values the code then used)
    "buffer.capacity": 20000,
    "buffer.warmup": 256,
    "target.interval": 200,
    "target.tau": 0.01,
    "algo.mutation.exclusive": False,
    "algo.mutation.modify_weights": [0.3, 0.3, 0.4],
    # (distill's keys after its first runs: results/cartpole_distill predates them)
    "algo.init": "halfandhalf",
    "algo.linear_terms": [1, 4],
    "algo.prescreen": 1,
    "algo.prescreen_states": 4096,
    "algo.term_mutation_rate": 0.0,
    "algo.constant_search": {key: value for key, value in  # top 0: off
                             dataclasses.asdict(ConstantSearchSettings()).items()
                             if key not in _SEARCH_KEYS_ADDED_LATER},
}


# the budgets: a run may resume under other values of these when they would have let it reach
# the checkpoint's generation (e.g. a finished run extended by more generations or frames): the
# generations it runs then are those of an uninterrupted run of the new budget
_BUDGETS = ("evolution.generations", "evolution.max_episodes", "evolution.max_frames")


def _without_nulls(node):
    """``node`` without its None-valued keys (an optional key added to the config later, left at
    None, does not make an older checkpoint another config's)."""
    if isinstance(node, dict):
        return {k: _without_nulls(v) for k, v in node.items() if v is not None}
    return node


def run_config(cfg: DictConfig | dict, *, budgets: bool = True) -> dict:
    """The part of a config that decides what the generations compute (without the budgets
    unless ``budgets``)."""
    config = copy.deepcopy(cfg) if isinstance(cfg, dict) else OmegaConf.to_container(
        cfg, resolve=True)
    for key in _NOT_GENERATIONS + (() if budgets else _BUDGETS):
        node, last = _parent(config, key)
        node.pop(last, None)
    algo = ALGORITHMS.get(config.get("algo", {}).get("name"))
    schema = None if algo is None else algo.schema
    for cls in ALGORITHMS.values():  # groups of other algorithms only (checkpoints of the
        for name in cls.schema.top_groups:  # baselines held buffer and target)
            if schema is not None and name not in schema.top_groups:
                config.pop(name, None)
    for key, neutral in _ADDED_LATER.items():
        node, last = _parent(config, key)
        if last in node and node[last] == neutral:
            del node[last]
    return _without_nulls(config)


def _parent(config: dict, key: str) -> tuple[dict, str]:
    """The dict that holds dotted ``key`` in ``config`` (an empty one where a part is missing),
    and the key's last part."""
    *path, last = key.split(".")
    node = config
    for part in path:
        node = node.get(part, {})
    return node, last


def random_states() -> dict:
    # (nothing here draws from numpy's global generator: gymnasium lanes have their own)
    version, state, gauss = random.getstate()
    return {"python": [version, list(state), gauss], "torch": torch.get_rng_state().tolist()}


def set_random_states(states: dict) -> None:
    version, state, gauss = states["python"]
    random.setstate((version, tuple(state), gauss))
    torch.set_rng_state(torch.tensor(states["torch"], dtype=torch.uint8))


def read_checkpoint(path: Path, cfg: DictConfig) -> dict | None:
    """The checkpoint in ``path``, its fields checked (gp_torchrl/run/checkpoint.py) and its run
    that of ``cfg`` within its budgets; None when there is none; else a ConfigError."""
    if not path.exists() and not path.is_symlink():
        return None
    algorithm = ALGORITHMS[cfg.algo.name]
    try:
        checkpoint = parse(read_bytes(path, limit=MAX_BYTES).decode("utf-8"))
        check_fields(checkpoint, mu=cfg.evolution.mu, state_keys=algorithm.state_keys,
                     state_required=algorithm.state_required)
        verify_hash(checkpoint)  # (before the algorithm is built: nothing written before it)
        check_state_files(checkpoint, path.parent)
    except (CheckpointError, UnicodeDecodeError, UnsafePath) as error:
        raise ConfigError(
            f"{path} is not a readable checkpoint ({error}); remove it or set resume=false"
        ) from None
    try:
        same = run_config(checkpoint["config"], budgets=False) == run_config(cfg,
                                                                               budgets=False)
    except (AttributeError, TypeError, KeyError):  # (a config field of another shape)
        same = False
    if not same:
        raise ConfigError(
            f"{path.parent} holds a run of another config; use another run folder "
            f"(hydra.run.dir=...) or resume=false to overwrite it"
        )
    past = past_budget(checkpoint, cfg)
    if past:
        raise ConfigError(
            f"{path.parent} holds a run past this config's budget ({past}); use another run "
            f"folder (hydra.run.dir=...) or resume=false to overwrite it"
        )
    return checkpoint


def accept_checkpoint(path: Path, checkpoint: dict, algorithm: Algorithm) -> list:
    """The population of a checkpoint :func:`read_checkpoint` read, parsed and fitted to
    ``algorithm``'s run, the algorithm's own state taken back, the content hash verified: all
    before anything of the run folder is touched (else a ConfigError)."""
    population = []
    for i, state in enumerate(checkpoint["population"]):
        try:  # parsed with the project's own parsers, never evaluated
            ind = algorithm.load(state)
            algorithm.check_loaded(ind)
        except (ValueError, KeyError, TypeError, IndexError) as error:
            raise ConfigError(
                f"{path} holds an unreadable population (population[{i}]: {error}); remove it "
                f"or set resume=false"
            ) from None
        population.append(ind)
    if checkpoint.get("algorithm") is not None:
        try:
            algorithm.restore_state(checkpoint["algorithm"], path.parent)
        except (ValueError, KeyError, TypeError, OSError) as error:
            raise ConfigError(f"{path} holds an unreadable algorithm state ({error}); remove "
                              f"it or set resume=false") from None
    try:
        verify_hash(checkpoint)
    except CheckpointError as error:
        raise ConfigError(f"{path} is not a readable checkpoint ({error}); remove it or set "
                          f"resume=false") from None
    return population


def past_budget(checkpoint: dict, cfg: DictConfig) -> str | None:
    """Why ``cfg``'s budgets would not have let a run start the checkpoint's generation (None
    when they would). Frames are checked on the totals before that generation (in checkpoints
    since ``max_frames``; else on the totals after it, which is stricter)."""
    evo, generation = cfg.evolution, checkpoint["generation"]
    totals = checkpoint["totals"]
    before = checkpoint.get("totals_before", totals)
    if generation > evo.generations:
        return f"generation {generation} > evolution.generations={evo.generations}"
    max_episodes, max_frames = evo.get("max_episodes"), evo.get("max_frames")
    if max_episodes is not None and totals["episodes"] > max_episodes:
        return f"{totals['episodes']} episodes > evolution.max_episodes={max_episodes}"
    if max_frames is not None and before["frames"] >= max_frames:
        return (f"{before['frames']} frames before generation {generation} >= "
                f"evolution.max_frames={max_frames}")
    return None
