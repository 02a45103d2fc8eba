"""The one schema of the run config: every key's type, bounds, default and one-line doc.

Each config node is a dataclass here (a subclass of :class:`Schema`); each key is one field made
by :func:`key` (its default, its doc, its kind and bounds) or :func:`group` (a nested node). The
YAML files under ``conf/`` hold the values; :func:`check_config` walks a composed config against
this schema before anything is written and refuses, with a :class:`ConfigError` of one line,

* a key that has no field (a typo would silently do nothing),
* a value of the wrong type, out of its bounds, or NaN/infinite where a number is asked for,
* the few combinations that cannot work (each schema's :meth:`Schema.check`),
* a device this machine does not have.

The same dataclasses are the settings objects the code uses (``DQNSettings`` in
``gpdqn.train_population``, ``ConstantSearchSettings``, ``ReevaluationSettings``...): one
definition per key. Built directly (``DQNSettings(lr=0.1)``) they check their values too.

An algorithm's keys are one dataclass registered with :func:`register_algorithm`: the fields of
its ``algo`` node, and in ``top_groups`` the top-level config groups only it reads (GP-DQN:
``buffer`` and ``target``). See docs/configuration.md.
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

__all__ = [
    "ALGORITHM_SCHEMAS",
    "ConfigError",
    "ConstantSearchSettings",
    "DQNSettings",
    "FinalSearchConfig",
    "ReevaluationSettings",
    "ReplaySettings",
    "RunConfig",
    "Schema",
    "TargetSettings",
    "check_config",
    "check_group_choices",
    "check_device",
    "from_node",
    "group",
    "key",
    "register_algorithm",
    "schema_rows",
]

SEED_LIMIT = 2**63  # seeds are 64-bit signed integers for torch and numpy


class ConfigError(ValueError):
    """A configuration that cannot work, reported before any work starts (one line)."""


# --- fields ---------------------------------------------------------------------------------------
KINDS = ("int", "float", "bool", "str", "names", "floats", "ints", "pairs")


def key(default: Any, doc: str, kind: str, *, low: float | None = None,
        high: float | None = None, low_open: bool = False, high_open: bool = False,
        choices: tuple | None = None, null: bool = False, length: int | None = None):
    """A config key: ``default``, a one-line ``doc``, its ``kind`` (int, float, bool, str; names:
    a name or a list of names; floats: a list of numbers; pairs: a list of ``[int, int]``) and
    bounds: ``low``/``high`` (closed unless ``*_open``), ``choices`` (str), ``null`` (None
    allowed), ``length`` (lists)."""
    assert kind in KINDS, kind
    meta = {"doc": doc, "kind": kind, "low": low, "high": high, "low_open": low_open,
            "high_open": high_open, "choices": choices, "null": null, "length": length}
    if isinstance(default, list):
        return field(default_factory=lambda: copy.deepcopy(default), metadata=meta)
    return field(default=default, metadata=meta)


def group(schema: type, doc: str, *, null: bool = False):
    """A nested config node of ``schema`` (its defaults by default; ``null``: may be None)."""
    return field(default_factory=schema, metadata={"doc": doc, "kind": "group",
                                                   "schema": schema, "null": null})


def _bounds(meta: dict) -> str:
    low, high = meta["low"], meta["high"]
    parts = []
    if low is not None:
        parts.append(f"{'>' if meta['low_open'] else '>='} {_number(low)}")
    if high is not None:
        parts.append(f"{'<' if meta['high_open'] else '<='} {_number(high)}")
    return " and ".join(parts)


def _number(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


def _number_ok(value: Any, meta: dict) -> bool:
    low, high = meta["low"], meta["high"]
    if low is not None and (value <= low if meta["low_open"] else value < low):
        return False
    return not (high is not None and (value >= high if meta["high_open"] else value > high))


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _expected(meta: dict) -> str:
    """What a key takes, in words (the error message's 'must be ...')."""
    kind, bounds = meta["kind"], _bounds(meta)
    text = {
        "int": "an integer", "float": "a finite number", "bool": "true or false",
        "str": "one of " + ", ".join(map(repr, meta["choices"])) if meta["choices"]
        else "a string",
        "names": "a name or a list of names", "floats": "a list of finite numbers",
        "ints": "a non-empty list of integers",
        "pairs": "a list of [generation, value] pairs of integers >= 0",
    }[kind]
    if bounds and kind in ("int", "float"):
        text += f" {bounds}"
    if meta["length"] is not None:
        text += f" of length {meta['length']}"
    if kind in ("floats", "ints") and bounds:
        text += f", each {bounds}"
    return text + (" or null" if meta["null"] else "")


def check_value(name: str, value: Any, meta: dict) -> None:
    """Check one value against its field's metadata (ConfigError naming ``name``)."""
    if value is None and meta["null"]:
        return
    kind = meta["kind"]
    if kind == "int":
        ok = _is_int(value) and _number_ok(value, meta)
    elif kind == "float":
        ok = _is_number(value) and math.isfinite(value) and _number_ok(value, meta)
    elif kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "str":
        ok = isinstance(value, str) and (meta["choices"] is None or value in meta["choices"])
    elif kind == "names":
        ok = (isinstance(value, str) and value != "") or (
            isinstance(value, list | tuple) and len(value) > 0
            and all(isinstance(v, str) and v for v in value))
    elif kind == "floats":
        ok = isinstance(value, list | tuple) and len(value) > 0 and all(
            _is_number(v) and math.isfinite(v) and _number_ok(v, meta) for v in value) and (
            meta["length"] is None or len(value) == meta["length"])
    elif kind == "ints":
        ok = isinstance(value, list | tuple) and len(value) > 0 and all(
            _is_int(v) and _number_ok(v, meta) for v in value)
    else:  # pairs
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, list | tuple) and len(v) == 2
            and all(_is_int(x) and x >= 0 for x in v) for v in value)
    if not ok:
        raise ConfigError(f"{name} must be {_expected(meta)}, got {value!r}")


# --- schemas --------------------------------------------------------------------------------------
@dataclass
class Schema:
    """A config node. ``section``: its dotted place in the config (for messages); fields made
    with :func:`key` and :func:`group`; :meth:`check`: the combinations that cannot work."""

    section: ClassVar[str] = ""

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.metadata.get("kind") == "group":
                if value is None and not f.metadata["null"]:
                    raise ConfigError(f"{self._name(f.name)} must be a config node, got None")
                continue
            check_value(self._name(f.name), value, f.metadata)
        self.check()

    def _name(self, name: str) -> str:
        return f"{self.section}.{name}" if self.section else name

    def check(self) -> None:
        """Combinations of this node's values that cannot work: raise ConfigError."""


def from_node(schema: type[Schema], node: Any, where: str | None = None) -> Schema:
    """``node`` (a dict or an OmegaConf node) checked against ``schema`` and built: unknown
    keys, wrong types and bounds refused (ConfigError); absent keys take their default."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    where = schema.section if where is None else where
    if isinstance(node, DictConfig | ListConfig):
        node = OmegaConf.to_container(node, resolve=True)
    if not isinstance(node, dict):
        raise ConfigError(f"{where or 'the config'} must be a config node, got {node!r}")
    known = {f.name: f for f in fields(schema)}
    unknown = sorted(set(node) - set(known))
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown} in {where or 'the top level'}; "
                          f"known: {sorted(known)}")
    values = {}
    for name, value in node.items():
        meta = known[name].metadata
        if meta.get("kind") == "group":
            full = f"{where}.{name}" if where else name
            values[name] = None if value is None and meta["null"] else from_node(
                meta["schema"], value, full)
        else:
            values[name] = value
    return schema(**values)


# --- the nodes ------------------------------------------------------------------------------------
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


@dataclass
class EvolutionConfig(Schema):
    """``evolution``: the population loop shared by every algorithm."""

    section: ClassVar[str] = "evolution"
    mu: int = key(20, "population size", "int", low=1)
    lambda_: int = key(20, "offspring per generation", "int", low=1)
    generations: int = key(10, "generations after the initial population", "int", low=0)
    max_episodes: int | None = key(None, "episode budget: stop before a generation would exceed "
                                   "it", "int", low=1, null=True)
    max_frames: int | None = key(None, "frame budget: no generation starts once frames reach "
                                 "it", "int", low=1, null=True)
    cxpb: float = key(0.3, "varOr crossover probability", "float", low=0, high=1)
    mutpb: float = key(0.6, "varOr mutation probability", "float", low=0, high=1)
    height_limit: int = key(8, "staticLimit on every tree's height (trees)", "int", low=1)
    complexity_limit: int | None = key(None, "staticLimit on an individual's complexity (trees; "
                                       "null: none)", "int", low=1, null=True)
    distinct_objectives: bool = key(False, "NSGA-II takes copies of one (return, complexity) "
                                    "only after every distinct one", "bool")
    init_min_depth: int = key(1, "genHalfAndHalf least depth of the initial trees", "int",
                              low=0)
    init_max_depth: int = key(3, "genHalfAndHalf greatest depth of the initial trees", "int",
                              low=0)

    def check(self) -> None:
        if self.cxpb + self.mutpb > 1:
            raise ConfigError(f"evolution.cxpb + mutpb must be at most 1, got {self.cxpb} + "
                              f"{self.mutpb}")
        if self.cxpb > 0 and self.mu < 2:
            raise ConfigError("crossover needs at least 2 parents: set evolution.mu >= 2 or "
                              "cxpb=0")
        if self.init_max_depth < self.init_min_depth:
            raise ConfigError("evolution.init_max_depth must be >= init_min_depth")


@dataclass
class FinalPruneConfig(Schema):
    """``final_prune``: best.json's pick made smaller (off at episodes 0)."""

    section: ClassVar[str] = "final_prune"
    episodes: int = key(0, "paired episodes per pruning step (0: off)", "int", low=0)
    max_steps: int = key(20, "pruning steps at most", "int", low=1)


@dataclass
class FinalValidationConfig(Schema):
    """``final_validation``: best.json's pick checked against the next fittest."""

    section: ClassVar[str] = "final_validation"
    candidates: int = key(0, "the pick and the next fittest, this many in all (< 2: off)", "int",
                          low=0)
    episodes: int = key(100, "paired fresh episodes per candidate", "int", low=1)
    pool: str = key("fittest", "where the others come from: the fittest of the population, or "
                    "its first Pareto front (return and complexity), the fittest first", "str",
                    choices=("fittest", "front"))
    tolerance: float = key(0.0, "the pick: the least complex candidate whose mean is within this "
                           "of the highest mean (0: the highest mean)", "float", low=0)
    min_return: float | None = key(None, "or whose mean reaches this, if lower (e.g. the score "
                                   "that solves the task; null: off)", "float", null=True)


@dataclass
class ConstantSearchSettings(Schema):
    """``algo.constant_search``: the memetic search on the constants (off at ``top: 0``)."""

    section: ClassVar[str] = "algo.constant_search"
    top: int = key(0, "individuals searched per generation: the fittest with constants", "int",
                   low=0)
    steps: int = key(1, "(1+1) steps per generation for each of them", "int", low=1)
    episodes: int = key(50, "paired episodes per step, for the parent and each mutant", "int",
                        low=1)
    mutants: int = key(1, "mutants per place and step: the best is compared with the parent",
                       "int", low=1)
    rate: float = key(0.7, "probability that a constant changes in a step (one at least does)",
                      "float", low=0, high=1)
    log_sigma: float = key(0.5, "a change is c * exp(N(0, log_sigma)) or, as often, ...",
                           "float", low=0)
    sigma: float = key(0.1, "... c + N(0, sigma * (|c| + 0.1))", "float", low=0)
    mutation_rate: float = key(0.0, "share of mutants made by the algorithm's mutation",
                               "float", low=0, high=1)
    insert_rate: float = key(0.0, "of the others, share made by inserting a constant term",
                             "float", low=0, high=1)
    shrink_rate: float = key(0.0, "of the others, share made by shrinking", "float", low=0,
                             high=1)
    ties: str = key("accept", "a tie: accept, or only from a mutant not more complex (simpler)",
                    "str", choices=("accept", "simpler"))
    max_complexity: int | None = key(None, "no mutant grows past this complexity (or its "
                                     "parent's)", "int", low=1, null=True)
    insert_grid: int = key(0, "Linear GP: >= 2, an inserted constant takes this many grid "
                           "values at once (0: off)", "int", low=0)

    def check(self) -> None:
        if self.insert_grid == 1:
            raise ConfigError(f"{self.section}.insert_grid must be 0 (off) or an integer >= 2, "
                              "got 1")

    def episodes_at_most(self, pool: int) -> int:
        """Episodes of one generation's search over a pool of ``pool`` individuals, at most
        (fewer when fewer of the fittest have constants)."""
        per_mutant = max(1, self.insert_grid)  # an insertion stands for its whole grid
        return (1 + self.mutants * per_mutant) * min(self.top, pool) * self.episodes * self.steps


@dataclass
class FinalSearchConfig(ConstantSearchSettings):
    """``final_search``: the constant search once more, after evolution, on the final
    candidates only (off at ``top: 0``)."""

    section: ClassVar[str] = "final_search"
    top: int = key(0, "final candidates searched, the fittest first (0: off)", "int", low=0)
    steps: int = key(20, "paired steps for each of them", "int", low=1)


@dataclass
class ReevaluationSettings(Schema):
    """``algo.reevaluation`` (Tree GP, Linear GP): the re-assessment rounds of the fittest."""

    section: ClassVar[str] = "algo.reevaluation"
    simulation_budget: int = key(5, "rounds per generation at the start", "int", low=0)
    parallel_update: int = key(16, "individuals re-assessed per round", "int", low=1)
    exploration_c: float = key(0.0, "c of the UCB bonus (0 in all of Videau's configs)",
                               "float", low=0)
    budget_schedule: list = key([], "[[g, v], ...]: generation > g -> budget v", "pairs")

    def budget(self, generation: int) -> int:
        from gp_torchrl.algorithms.reevaluation import simulation_budget

        return simulation_budget(generation, self.simulation_budget, self.budget_schedule)


@dataclass
class DQNSettings(Schema):
    """``algo.dqn`` (GP-DQN): the DQN hyperparameters shared by every individual."""

    section: ClassVar[str] = "algo.dqn"
    gamma: float = key(0.99, "discount", "float", low=0, high=1)
    lr: float = key(0.01, "Adam learning rate", "float", low=0, low_open=True)
    batch_size: int = key(64, "transitions per individual per update (replay buffers)", "int",
                          low=1)
    train_freq: int = key(1, "env steps (of all lanes) per collector batch", "int", low=1)
    updates_per_step: int = key(1, "gradient updates per collector batch", "int", low=1)
    loss: str = key("l2", "l2 (MSE) or smooth_l1 (Huber)", "str", choices=("l2", "smooth_l1"))
    grad_clip: float = key(10.0, "per-individual gradient-norm clipping", "float", low=0,
                           low_open=True)
    eps_start: float = key(1.0, "epsilon-greedy, per individual: linear from eps_start ...",
                           "float", low=0, high=1)
    eps_end: float = key(0.05, "... to eps_end ...", "float", low=0, high=1)
    eps_decay: float = key(0.5, "... over this fraction of its train_episodes", "float", low=0)


@dataclass
class ReplaySettings(Schema):
    """``buffer`` (GP-DQN; conf/buffer/): none (online), individual or shared replay."""

    section: ClassVar[str] = "buffer"
    mode: str = key("none", "none, individual (one per individual) or shared", "str",
                    choices=("none", "individual", "shared"))
    capacity: int = key(20000, "individual: transitions per individual; shared: in all", "int",
                        low=1)
    warmup: int = key(256, "transitions (per individual, or shared) before the first update",
                      "int", low=1)

    def check(self) -> None:
        if self.mode != "none" and self.warmup > self.capacity:
            raise ConfigError(f"buffer.warmup ({self.warmup}) must be at most buffer.capacity "
                              f"({self.capacity})")


@dataclass
class TargetSettings(Schema):
    """``target`` (GP-DQN; conf/target/): hard copies or soft (Polyak) updates."""

    section: ClassVar[str] = "target"
    mode: str = key("hard", "hard (copy every interval updates) or soft (Polyak tau)", "str",
                    choices=("hard", "soft"))
    interval: int = key(200, "hard: updates between copies", "int", low=1)
    tau: float = key(0.01, "soft: target = tau * online + (1 - tau) * target", "float", low=0,
                     low_open=True, high=1)


@dataclass
class LinearMutationConfig(Schema):
    """``algo.mutation`` (Linear GP): each tried independently per offspring."""

    section: ClassVar[str] = "algo.mutation"
    p_delete: float = key(0.6, "probability of deleting an instruction", "float", low=0, high=1)
    p_insert: float = key(0.3, "probability of inserting one", "float", low=0, high=1)
    p_swap: float = key(0.1, "probability of swapping two", "float", low=0, high=1)
    p_modify: float = key(0.5, "probability of changing a register, op or constant", "float",
                          low=0, high=1)
    modify_weights: list = key([0.3, 0.3, 0.4], "weights of register, op, constant changes",
                               "floats", low=0, length=3)
    constant_sigma: float = key(1.0, "a constant change: + N(0, constant_sigma)", "float", low=0)
    exclusive: bool = key(False, "one of the four per offspring instead of each", "bool")


# --- algorithms -----------------------------------------------------------------------------------
ALGORITHM_SCHEMAS: dict[str, type[Schema]] = {}


def register_algorithm(name: str):
    """Class decorator: ``cls`` is the schema of ``algo`` when ``algo.name == name``. Its
    ``top_groups`` ClassVar maps the top-level groups only this algorithm reads to their
    schemas; its ``check_run(values)`` (optional) the checks across nodes."""
    def register(cls):
        ALGORITHM_SCHEMAS[name] = cls
        return cls
    return register


@dataclass
class _TreeAlgo(Schema):
    section: ClassVar[str] = "algo"
    top_groups: ClassVar[dict] = {}
    name: str = key("treegp", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("small", "a primitive set's name or a list of primitives", "names")
    constant_range: list = key([-1.0, 1.0], "initial constants ~ U(low, high)", "floats",
                               length=2)
    constant_mutation_rate: float = key(0.2, "share of mutations that perturb constants",
                                        "float", low=0, high=1)
    constant_sigma: float = key(0.1, "Gaussian constant mutation's sigma", "float", low=0)
    constant_search: ConstantSearchSettings = group(ConstantSearchSettings, "the memetic "
                                                    "search on the constants")

    def check(self) -> None:
        low, high = self.constant_range
        if not low < high:
            raise ConfigError(f"algo.constant_range must be [low, high] with low < high, got "
                              f"{list(self.constant_range)}")
        from gp_torchrl.trees.primitives import resolve_names

        try:
            resolve_names(self.primitives if isinstance(self.primitives, str)
                          else list(self.primitives))
        except ValueError as error:
            raise ConfigError(f"algo.primitives: {error}") from None
        if self.constant_search.insert_grid:
            raise ConfigError("algo.constant_search.insert_grid is Linear GP's (its inserted "
                              "constant registers); trees have none: set it to 0")


@register_algorithm("gpdqn")
@dataclass
class GPDQNConfig(_TreeAlgo):
    """``algo`` of GP-DQN (conf/algo/gpdqn.yaml)."""

    top_groups: ClassVar[dict] = {"buffer": ReplaySettings, "target": TargetSettings}
    name: str = key("gpdqn", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("gpdqn", "a primitive set's name or a list of primitives", "names")
    train_episodes: int = key(10, "M: DQN episodes per new individual", "int", low=1)
    eval_episodes: int = key(5, "E: greedy episodes that measure fitness", "int", low=1)
    lanes_per_individual: int = key(4, "N: env lanes each individual runs in parallel", "int",
                                    low=1)
    lane_pool: int | None = key(None, "L: lanes shared by all individuals in training (CPU); "
                                "null: N bound to each", "int", low=1, null=True)
    train_survivors: bool = key(False, "also keep training the survivors each generation",
                                "bool")
    reassess_episodes: int | None = key(None, "more greedy episodes per survivor each "
                                        "generation", "int", low=0, null=True)
    lamarckian: bool = key(True, "write trained constants back into the trees", "bool")
    constant_relative: bool = key(True, "constant mutation c + N(0, sigma |c|), else "
                                  "c + N(0, sigma)", "bool")
    dqn: DQNSettings = group(DQNSettings, "the DQN hyperparameters")

    def check(self) -> None:
        super().check()
        if self.reassess_episodes and self.train_survivors:
            raise ConfigError("algo.reassess_episodes needs train_survivors=false (trained "
                              "survivors are assessed afresh every generation)")

    @staticmethod
    def check_run(values: dict) -> None:
        if values["algo"].lane_pool is not None and values["device"] != "cpu":
            raise ConfigError("algo.lane_pool runs on the CPU only (device=cpu)")


@dataclass
class _Baseline(Schema):
    """The keys of the two baselines (Videau et al. 2022)."""

    final_pick: str = key("videau", "best.json: videau (least complex among the most "
                          "re-assessed) or best", "str", choices=("videau", "best"))
    final_pick_share: float = key(0.8, "videau: this share of the most episodes at least",
                                  "float", low=0, low_open=True, high=1)
    final_pick_min_episodes: int = key(10, "best: among those with this many episodes",
                                       "int", low=1)
    reevaluation: ReevaluationSettings = group(ReevaluationSettings, "re-assessment rounds")


@register_algorithm("treegp")
@dataclass
class TreeGPConfig(_Baseline, _TreeAlgo):
    """``algo`` of Tree GP (conf/algo/treegp.yaml)."""

    constant_range: list = key([-20.0, 20.0], "initial constants ~ U(low, high)", "floats",
                               length=2)
    node_replacement_rate: float = key(0.4, "node replacement share, else subtree mutation",
                                       "float", low=0, high=1)


@register_algorithm("lineargp")
@dataclass
class LinearGPConfig(_Baseline):
    """``algo`` of Linear GP (conf/algo/lineargp.yaml)."""

    section: ClassVar[str] = "algo"
    top_groups: ClassVar[dict] = {}
    name: str = key("lineargp", "the algorithm (conf/algo/<name>.yaml)", "str")
    operators: Any = key("small", "an op set's name (small, extended, all) or a list", "names")
    calculation_registers: int = key(4, "registers r0.. (the first n_actions are the outputs)",
                                     "int", low=1)
    constants: list = key([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0],
                          "read-only constant registers", "floats")
    init_min_length: int = key(2, "least instructions of an initial program", "int", low=1)
    init_max_length: int = key(5, "most instructions of an initial program", "int", low=1)
    max_length: int = key(128, "most instructions of any program", "int", low=1)
    tournament_size: int = key(5, "survivors: tournaments of this size", "int", low=1)
    mutation: LinearMutationConfig = group(LinearMutationConfig, "Videau's mutation")
    constant_search: ConstantSearchSettings = group(ConstantSearchSettings, "the memetic "
                                                    "search on the constants")

    def check(self) -> None:
        if not self.init_min_length <= self.init_max_length <= self.max_length:
            raise ConfigError("need algo.init_min_length <= init_max_length <= max_length")
        from gp_torchrl.linear import make_spec

        try:  # the spec checks the op set, the registers and the constants
            make_spec(2, 2, ops=self.operators if isinstance(self.operators, str)
                      else tuple(self.operators), n_calc=self.calculation_registers,
                      constants=tuple(self.constants), max_length=self.max_length)
        except (TypeError, ValueError) as error:
            raise ConfigError(f"algo: {error}".splitlines()[0]) from None

    @staticmethod
    def check_run(values: dict) -> None:
        if values["evolution"].cxpb != 0:
            raise ConfigError("Linear GP is mutation only: set evolution.cxpb=0")
        if values["evolution"].complexity_limit is not None:
            raise ConfigError("evolution.complexity_limit is the trees' (Linear GP bounds its "
                              "programs by algo.max_length): set it to null")
        if values["evolution"].distinct_objectives:
            raise ConfigError("evolution.distinct_objectives is for NSGA-II (gpdqn, treegp); "
                              "Linear GP chooses its survivors by tournaments")


FIT_LOSSES = ("ce", "kl", "advantage")
DISTILL_INITS = ("halfandhalf", "linear")
FIT_WEIGHTS = ("none", "gap")


@dataclass
class FitSettings(Schema):
    """``algo.fit`` (distill): how constants are fitted to the teacher."""

    section: ClassVar[str] = "algo.fit"
    loss: str = key("ce", "ce (teacher's greedy action), kl (its softmax), advantage "
                    "(regression)", "str", choices=FIT_LOSSES)
    weight: str = key("none", "none, or gap: states weighted by the teacher's max - min output",
                      "str", choices=FIT_WEIGHTS)
    temperature: float = key(1.0, "kl: the teacher's outputs / temperature before the softmax",
                             "float", low=0, low_open=True)
    steps: int = key(100, "Adam steps per fit", "int", low=0)
    batch_size: int = key(512, "states per step (one batch shared by all individuals)", "int",
                          low=1)
    lr: float = key(0.05, "Adam learning rate", "float", low=0, low_open=True)
    grad_clip: float = key(10.0, "per-individual gradient-norm clipping", "float", low=0,
                           low_open=True)


@dataclass
class DaggerSettings(Schema):
    """``algo.dagger`` (distill): the DAgger dataset."""

    section: ClassVar[str] = "algo.dagger"
    teacher_episodes: int = key(20, "greedy teacher episodes that start the dataset", "int",
                                low=0)
    capacity: int = key(200_000, "states kept (the oldest overwritten first)", "int", low=1)
    states_per_generation: int = key(20_000, "at most this many visited states join per "
                                     "generation", "int", low=1)


class _TeacherGroups(Mapping):
    """``{"teacher": {kind: schema}}``: the teacher schemas live beside the code that reads them
    (:data:`gp_torchrl.rl.teacher.TEACHER_SCHEMAS`), imported when first asked for, so that this
    module imports nothing of gp_torchrl when it loads."""

    def _groups(self) -> dict:
        from gp_torchrl.rl.teacher import TEACHER_SCHEMAS

        return {"teacher": TEACHER_SCHEMAS}

    def __getitem__(self, name: str):
        return self._groups()[name]

    def __iter__(self):
        return iter(("teacher",))

    def __len__(self) -> int:
        return 1


@register_algorithm("distill")
@dataclass
class DistillConfig(_TreeAlgo):
    """``algo`` of distillation (conf/algo/distill.yaml); its teacher: ``teacher``, one schema
    per ``teacher.kind``."""

    top_groups: ClassVar[dict] = _TeacherGroups()
    name: str = key("distill", "the algorithm (conf/algo/<name>.yaml)", "str")
    primitives: Any = key("gpdqn", "a primitive set's name or a list of primitives", "names")
    eval_episodes: int = key(10, "greedy episodes that measure a new individual", "int", low=1)
    reassess_episodes: int | None = key(5, "more greedy episodes per survivor each generation",
                                        "int", low=0, null=True)
    lanes_per_individual: int = key(4, "env lanes each individual runs in parallel", "int",
                                    low=1)
    train_survivors: bool = key(False, "survivors fitted and assessed afresh every generation",
                                "bool")
    lamarckian: bool = key(True, "fitted constants written back into the trees", "bool")
    constant_relative: bool = key(True, "constant mutation c + N(0, sigma |c|), else "
                                  "c + N(0, sigma)", "bool")
    init: str = key("halfandhalf", "initial trees: halfandhalf (evolution.init_*_depth) or "
                    "linear (sums of c * x_i + c)", "str", choices=DISTILL_INITS)
    linear_terms: list = key([1, 4], "init linear: least and most inputs per tree", "ints",
                             low=0, length=2)
    term_mutation_rate: float = key(0.0, "share of the other mutations that add, drop or "
                                    "change a linear term", "float", low=0, high=1)
    prescreen: int = key(1, "individuals fitted per one assessed: those agreeing most with "
                         "the teacher are assessed (1: off)", "int", low=1)
    prescreen_states: int = key(4096, "dataset states the prescreen's agreement is measured on",
                                "int", low=1)
    fit: FitSettings = group(FitSettings, "the fit to the teacher")
    dagger: DaggerSettings = group(DaggerSettings, "the DAgger dataset")

    def check(self) -> None:
        super().check()
        if self.prescreen > 1 and not self.lamarckian:
            raise ConfigError("algo.prescreen > 1 keeps the prescreen's fit in the trees: it "
                              "needs algo.lamarckian=true")
        least, most = self.linear_terms
        if least > most:
            raise ConfigError(f"algo.linear_terms must be [least, most] with least <= most, "
                              f"got {list(self.linear_terms)}")
        from gp_torchrl.trees.primitives import resolve_names

        if self.init == "linear" and not {"add", "mul"} <= set(resolve_names(
                self.primitives if isinstance(self.primitives, str) else list(self.primitives))):
            raise ConfigError("algo.init=linear needs the primitives add and mul")

    @staticmethod
    def check_run(values: dict) -> None:
        algo, evo = values["algo"], values["evolution"]
        if algo.init == "linear":
            from gp_torchrl.trees.evolution import linear_height

            height = linear_height(algo.linear_terms[1])
            if height > evo.height_limit:
                raise ConfigError(f"algo.linear_terms: trees of {algo.linear_terms[1]} inputs "
                                  f"are {height} high, over evolution.height_limit="
                                  f"{evo.height_limit}")
        teacher = values["teacher"]
        if teacher.kind != "file" and algo.init != "linear":
            return
        from gp_torchrl.rl.teacher import TeacherError, load_teacher
        from gp_torchrl.run.experiment import probe_env

        try:
            n_inputs, n_actions = probe_env(values["env"].id)
        except ConfigError:
            return  # (the env's own error comes next)
        if algo.init == "linear" and algo.linear_terms[1] > n_inputs:
            raise ConfigError(f"algo.linear_terms: at most {n_inputs} inputs in "
                              f"{values['env'].id}, got {list(algo.linear_terms)}")
        if teacher.kind != "file":
            return
        try:
            load_teacher(teacher.path, env_id=values["env"].id, n_inputs=n_inputs,
                         n_actions=n_actions)
        except TeacherError as error:
            raise ConfigError(f"teacher.path: {error}") from None


# --- the whole config -----------------------------------------------------------------------------
@dataclass
class RunConfig(Schema):
    """The top level (conf/config.yaml). ``algo`` is checked against the schema registered for
    its name, and the top-level groups it names in ``top_groups`` (e.g. buffer, target)."""

    seed: int = key(0, "seed of random, torch and the env lanes", "int", low=0,
                    high=SEED_LIMIT, high_open=True)
    device: str = key("cpu", "torch device of the trees: cpu, cuda or cuda:N (a GPU that this "
                      "machine has)", "str")
    final_eval_episodes: int = key(100, "best.json re-measured on this many fresh episodes",
                                   "int", low=0)
    threads: int = key(1, "torch.set_num_threads", "int", low=1)
    progress: bool = key(True, "a progress bar per run", "bool")
    logger: str | None = key("csv", "torchrl logger: csv, tensorboard, wandb or '' (none)",
                             "str", choices=("csv", "tensorboard", "wandb", ""), null=True)
    resume: bool = key(True, "go on from checkpoint.json of the same config", "bool")
    env: EnvConfig = group(EnvConfig, "the environment (conf/env/)")
    evolution: EvolutionConfig = group(EvolutionConfig, "the population loop")
    final_prune: FinalPruneConfig | None = group(FinalPruneConfig, "best.json's pick pruned",
                                                 null=True)
    final_validation: FinalValidationConfig | None = group(
        FinalValidationConfig, "best.json's pick validated", null=True)
    final_search: FinalSearchConfig | None = group(
        FinalSearchConfig, "the final candidates' constants searched", null=True)


def check_device(device: str) -> None:
    """``device`` is cpu, or cuda[:N] of a GPU this machine has (ConfigError)."""
    import torch

    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device must be cpu, cuda or cuda:N, got {device!r}") from None
    if parsed.type == "cpu":
        return
    if parsed.type != "cuda":
        raise ConfigError(f"device must be cpu, cuda or cuda:N, got {device!r}")
    if not torch.cuda.is_available():
        raise ConfigError(f"device={device}: this machine has no CUDA GPU that torch can use")
    if parsed.index is not None and parsed.index >= torch.cuda.device_count():
        raise ConfigError(f"device={device}: this machine has {torch.cuda.device_count()} "
                          f"CUDA GPU(s)")


_OTHER_CONFIG_FOLDERS = ("--config-dir", "-cd", "--config-path", "-cp", "hydra.searchpath",
                         "+hydra.searchpath", "++hydra.searchpath")
_GROUP_OVERRIDE = re.compile(r"^[+~]{0,2}(?P<group>[A-Za-z_][\w/]*)=(?P<value>[\w.,-]*)$")


def check_group_choices(overrides: Sequence[str], conf_dir: str | Path) -> None:
    """The command line's config group choices (``env=lunar``, ``+teacher=ppo``, a sweep's
    ``algo=treegp,lineargp``) name files that ``conf_dir`` has: ConfigError of one line for one
    that does not (``env=nope``), before Hydra composes anything. Overrides of keys, of Hydra's
    own groups (``hydra/launcher=...``) and sweep functions (``choice(...)``) are left to
    Hydra, and so is the whole line when it adds config folders of its own (``--config-dir``,
    ``-cd``, ``--config-path``, ``-cp``, ``hydra.searchpath=...``): their groups may have more
    options."""
    if any(arg.split("=")[0] in _OTHER_CONFIG_FOLDERS for arg in overrides):
        return
    conf_dir = Path(conf_dir)
    for override in overrides:
        match = _GROUP_OVERRIDE.match(override)
        if match is None or match["group"].split("/")[0] in ("hydra", "tuned"):
            continue
        folder = conf_dir / match["group"]
        if not folder.is_dir():
            continue  # a key, not a group
        options = sorted(path.stem for path in folder.glob("*.yaml"))
        for choice in match["value"].split(","):
            if choice not in options and choice != "null":
                raise ConfigError(f"{match['group']}={choice}: no such option (conf/"
                                  f"{match['group']}/ has {', '.join(options)})")


def check_config(cfg: Any) -> dict:
    """The composed config ``cfg`` checked whole against the schema: {top-level name: its
    settings} (``algo`` and the algorithm's ``top_groups`` included); ConfigError otherwise."""
    from omegaconf import DictConfig, OmegaConf

    config = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    if not isinstance(config, dict) or not isinstance(config.get("algo"), dict):
        raise ConfigError("the config needs an algo node")
    name = config["algo"].get("name")
    if name not in ALGORITHM_SCHEMAS:
        raise ConfigError(f"algo.name: unknown algorithm {name!r}; known: "
                          f"{sorted(ALGORITHM_SCHEMAS)}")
    schema = ALGORITHM_SCHEMAS[name]
    extra = {"algo": schema, **schema.top_groups}
    top = {k: v for k, v in config.items() if k not in extra}
    known = {f.name for f in fields(RunConfig)} | set(extra)
    unknown = sorted(set(config) - known)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown} in the top level (algo={name}); known: "
                          f"{sorted(known)}")
    run = from_node(RunConfig, top, "")
    values = {f.name: getattr(run, f.name) for f in fields(RunConfig)}
    for group_name, group_schema in extra.items():
        node = config.get(group_name)
        if isinstance(group_schema, dict):  # one schema per value of the node's kind
            kind = node.get("kind") if isinstance(node, dict) else None
            if kind not in group_schema:
                *first, last = group_schema
                raise ConfigError(f"algo={name} needs a {group_name}: {group_name}="
                                  f"{', '.join(first)} or {last} (got kind {kind!r})")
            group_schema = group_schema[kind]
        elif node is None:
            raise ConfigError(f"algo={name} needs the config group {group_name}")
        values[group_name] = from_node(group_schema, node, group_name)
    check_device(values["device"])
    check_run = getattr(schema, "check_run", None)
    if check_run is not None:
        check_run(values)
    return values


def schema_rows(schema: type[Schema] = RunConfig, prefix: str = "") -> dict[str, dict]:
    """Every key of ``schema`` and its groups, dotted: {key: metadata} (the docs' table; the
    tests that every composed key has a row). Default RunConfig: with every algorithm's keys
    as ``algo@<name>.<key>`` and their top groups."""
    rows = {}
    for f in fields(schema):
        name = f"{prefix}{f.name}"
        if f.metadata.get("kind") == "group":
            rows.update(schema_rows(f.metadata["schema"], f"{name}."))
        else:
            default = f.default if f.default is not MISSING else f.default_factory()
            rows[name] = {**f.metadata, "default": default}
    if schema is RunConfig and not prefix:
        for algo, algo_schema in ALGORITHM_SCHEMAS.items():
            rows.update(schema_rows(algo_schema, f"algo@{algo}."))
            for group_name, group_schema in algo_schema.top_groups.items():
                if isinstance(group_schema, dict):
                    for kind, kind_schema in group_schema.items():
                        rows.update(schema_rows(kind_schema, f"{group_name}@{algo}:{kind}."))
                else:
                    rows.update(schema_rows(group_schema, f"{group_name}@{algo}."))
    return rows


def markdown_table() -> str:
    """The schema as a Markdown table (docs/configuration.md holds it; a test keeps it current)."""
    lines = ["| key | kind | default | bounds | doc |", "|---|---|---|---|---|"]
    for name, meta in schema_rows().items():
        bounds = _bounds(meta) if meta["kind"] in ("int", "float", "floats", "ints") else ""
        if meta["choices"]:
            bounds = ", ".join(map(str, meta["choices"]))
        if meta["length"] is not None:
            bounds = f"{bounds}, length {meta['length']}".lstrip(", ")
        if meta["null"]:
            bounds = f"{bounds}, or null".lstrip(", ")
        default = meta["default"]
        lines.append(f"| `{name}` | {meta['kind']} | `{default!r}` | {bounds} | {meta['doc']} |")
    return "\n".join(lines)
