"""The run folder's output files: written whole or not at all, strict JSON.

* :func:`atomic_write_bytes`: a temporary file beside the target, fsynced, renamed over it.
* :func:`save_individuals`: ``best.json`` / ``pareto.json`` entries (trees, register programs,
  teachers' records) as strict, indented JSON (:func:`finite_or_null`: NaN/inf as null).
* :func:`output_problem`: why a path cannot be written, asked before any work.

This module is a leaf: it imports nothing of ``gp_torchrl``, so the writers of every layer
(``rl/teacher.py``, ``algorithms/distill.py``, ``run/``) use it (tests/test_structure.py).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["atomic_write_bytes", "finite_or_null", "output_problem", "save_individuals"]


def finite_or_null(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, +-inf) replaced by None: what the project's
    JSON files hold instead (strict JSON, ``allow_nan=False``)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: finite_or_null(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_null(v) for v in value]
    return value


def _json_default(obj):
    """numpy and torch scalars/arrays (anything with ``tolist``) as plain JSON values."""
    if hasattr(obj, "tolist"):
        return finite_or_null(obj.tolist())
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path``, fsync it, then rename it over
    ``path``: a kill at any moment leaves either the old file or the new one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def output_problem(path: str | os.PathLike, *, folder: bool = False) -> str | None:
    """Why ``path`` cannot be written as a file (``folder``: made as a folder), or None: checked
    before any work, so that a run or a measurement does not end in an error at its end."""
    path = Path(path)
    if path.exists() and path.is_dir() != folder:
        return f"{path} is {'a file' if folder else 'a folder'}"
    if path.exists():
        return None if os.access(path, os.W_OK) else f"{path} is not writable"
    parent = path.parent
    while not parent.exists():  # (a folder output's missing parents are made)
        if not folder:
            return f"the folder {parent} does not exist"
        parent = parent.parent
    if not parent.is_dir():
        return f"{parent} is a file, not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"the folder {parent} is not writable"
    return None


def save_individuals(
    path: str | os.PathLike, entries: Mapping[str, Any] | Sequence[Mapping[str, Any]]
) -> None:
    """Write one entry (``best.json``) or a list of entries (``pareto.json``) as indented JSON
    (strict: a NaN or infinite value, e.g. the fitness of a diverged run, is written as null).

    The file is written atomically: to a temporary file in the same folder, then
    ``os.replace``d, so a reader never sees a half-written file.
    """
    if not isinstance(entries, Mapping):
        entries = list(entries)
        for i, entry in enumerate(entries):
            if not isinstance(entry, Mapping):
                raise TypeError(f"entry {i} is {type(entry).__name__}, not a dict")
    text = json.dumps(finite_or_null(entries), indent=2, default=_json_default,
                      allow_nan=False) + "\n"  # strict JSON: a non-finite value is null
    path = Path(path)
    # Not tempfile.mkstemp: its files are private (0600); "x" mode honours the umask.
    tmp = path.with_name(f".{path.name}.{os.urandom(4).hex()}.tmp")
    try:
        with open(tmp, "x", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
