"""The schema engine of the run config: typed, bounded, documented keys, and the checks.

A config node is a dataclass (a subclass of :class:`Schema`); each key is one field made by
:func:`key` (its default, its doc, its kind and bounds) or :func:`group` (a nested node). Each
node's dataclass lives beside the code that reads it (``DQNSettings`` in
``algorithms/dqn_training.py``, ``EnvConfig`` in ``rl/envs.py``, the top level ``RunConfig`` in
``run/experiment.py``...): one definition per key, and the same dataclass is the settings object
that code uses. Built directly (``DQNSettings(lr=0.1)``) they check their values too.

:func:`check_config` walks a composed config against a root schema and the algorithm registry
(``gp_torchrl.algorithms.ALGORITHMS``: each class names its ``schema`` and offers ``check_run``)
before anything is written, and refuses, with a :class:`ConfigError` of one line,

* a key that has no field (a typo would silently do nothing),
* a value of the wrong type, out of its bounds, or NaN/infinite where a number is asked for,
* the few combinations that cannot work (each schema's :meth:`Schema.check`, the algorithm's
  ``check_run`` across nodes),
* a device this machine does not have.

:func:`defaults` gives a schema's defaults as the base node that conf/'s YAML files override
(``gp_torchrl.run.hydra_conf`` stores them in Hydra's ConfigStore), so a default lives here once.

This module is a leaf: it imports nothing of ``gp_torchrl``, so every layer may import it
(tests/test_structure.py). See docs/configuration.md.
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
    "ConfigError",
    "Schema",
    "all_rows",
    "check_config",
    "check_device",
    "check_group_choices",
    "defaults",
    "from_node",
    "group",
    "key",
    "markdown_table",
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
    hint: ClassVar[str] = ""  # (added to an unknown key's message: what to do instead)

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
        hint = f"; {schema.hint}" if schema.hint else ""
        raise ConfigError(f"unknown key(s) {unknown} in {where or 'the top level'}; "
                          f"known: {sorted(known)}{hint}")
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


























# --- the checks -----------------------------------------------------------------------------------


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


def check_override_grammar(argv: Sequence[str]) -> None:
    """Every override of a command line (``key=value``, what Hydra's own argument parser
    leaves as overrides) parsed by Hydra's override grammar before Hydra runs: a value its
    grammar refuses (``seed=٣``, ``logger=ｃｓｖ``, a 5000-digit integer) is a ConfigError of
    one line instead of Hydra's multi-line message or a traceback. The flags (``-m``,
    ``--config-dir``, ...) are left to Hydra."""
    from hydra._internal.utils import get_args_parser
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        args, _ = get_args_parser().parse_known_args(list(argv))
    except SystemExit:  # (a flag Hydra's parser refuses: Hydra says so itself)
        return
    parser = OverridesParser.create()
    for override in args.overrides:
        try:
            parser.parse_override(override)
        except Exception as error:  # noqa: BLE001 (the grammar's exception, or int()'s limit)
            shown = override if len(override) <= 60 else override[:57] + "..."
            why = " ".join(str(error).split())[:160] or type(error).__name__
            raise ConfigError(f"{shown!r}: not an override Hydra's grammar reads ({why}); "
                              f"write key=value with ASCII digits and names") from None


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


def check_config(cfg: Any, root: type[Schema], algorithms: Mapping[str, Any]) -> dict:
    """The composed config ``cfg`` checked whole against the schema ``root`` (the top level)
    and the algorithm it names: {top-level name: its settings} (``algo`` and the algorithm's
    ``schema.top_groups`` included); ConfigError otherwise.

    ``algorithms``: the registry, {name: class with ``schema`` (the ``algo`` node's
    :class:`Schema`, whose ``top_groups`` ClassVar maps the top-level groups only it reads to
    their schemas, or to {kind: schema}) and ``check_run(values)`` (the checks across nodes)}."""
    from omegaconf import DictConfig, OmegaConf

    config = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    if not isinstance(config, dict) or not isinstance(config.get("algo"), dict):
        raise ConfigError("the config needs an algo node")
    name = config["algo"].get("name")
    if name not in algorithms:
        raise ConfigError(f"algo.name: unknown algorithm {name!r}; known: "
                          f"{sorted(algorithms)}")
    schema = algorithms[name].schema
    extra = {"algo": schema, **schema.top_groups}
    top = {k: v for k, v in config.items() if k not in extra}
    known = {f.name for f in fields(root)} | set(extra)
    unknown = sorted(set(config) - known)
    if unknown:
        raise ConfigError(f"unknown key(s) {unknown} in the top level (algo={name}); known: "
                          f"{sorted(known)}")
    run = from_node(root, top, "")
    values = {f.name: getattr(run, f.name) for f in fields(root)}
    for group_name, group_schema in extra.items():
        node = config.get(group_name)
        if isinstance(group_schema, dict):  # one schema per value of the node's kind
            kind = node.get("kind") if isinstance(node, dict) else None
            if kind not in group_schema:
                *first, last = group_schema
                raise ConfigError(f"algo={name} needs a {group_name}: {group_name}="
                                  f"{', '.join(first)} or {last} (got kind {kind!r})")
            group_schema = group_schema[kind]
        elif node is None:  # (an env with no option file of this group: its defaults)
            node = {}
        values[group_name] = from_node(group_schema, node, group_name)
    if "device" in values:
        check_device(values["device"])
    algorithms[name].check_run(values)
    return values


def defaults(schema: type[Schema]) -> dict:
    """Every key of ``schema`` at its default, nested groups as dicts (a group that may be null
    at its schema's defaults): the base node that conf/'s YAML files override."""
    node = {}
    for f in fields(schema):
        if f.metadata.get("kind") == "group":
            node[f.name] = defaults(f.metadata["schema"])
        else:
            node[f.name] = copy.deepcopy(f.default if f.default is not MISSING
                                         else f.default_factory())
    return node


def schema_rows(schema: type[Schema], prefix: str = "") -> dict[str, dict]:
    """Every key of ``schema`` and its groups, dotted: {key: metadata} (the docs' table; the
    tests that every composed key has a row)."""
    rows = {}
    for f in fields(schema):
        name = f"{prefix}{f.name}"
        if f.metadata.get("kind") == "group":
            rows.update(schema_rows(f.metadata["schema"], f"{name}."))
        else:
            default = f.default if f.default is not MISSING else f.default_factory()
            rows[name] = {**f.metadata, "default": default}
    return rows


def all_rows(root: type[Schema], algorithms: Mapping[str, Any]) -> dict[str, dict]:
    """:func:`schema_rows` of ``root``, with every algorithm's keys as ``algo@<name>.<key>`` and
    those of its top groups as ``<group>@<name>.<key>`` (``<group>@<name>:<kind>.<key>``)."""
    rows = schema_rows(root)
    for algo, cls in algorithms.items():
        rows.update(schema_rows(cls.schema, f"algo@{algo}."))
        for group_name, group_schema in cls.schema.top_groups.items():
            if isinstance(group_schema, dict):
                for kind, kind_schema in group_schema.items():
                    rows.update(schema_rows(kind_schema, f"{group_name}@{algo}:{kind}."))
            else:
                rows.update(schema_rows(group_schema, f"{group_name}@{algo}."))
    return rows


def markdown_table(rows: Mapping[str, dict]) -> str:
    """``rows`` (:func:`all_rows`) as a Markdown table (docs/configuration.md holds it; a test
    keeps it current)."""
    lines = ["| key | kind | default | bounds | doc |", "|---|---|---|---|---|"]
    for name, meta in rows.items():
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
