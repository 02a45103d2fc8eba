"""The run folder's output files: written whole or not at all, strict JSON.

* :func:`atomic_write_bytes`: a temporary file beside the target, fsynced, renamed over it.
* :func:`save_individuals`: ``best.json`` / ``pareto.json`` entries (trees, register programs,
  teachers' records) as strict, indented JSON (:func:`finite_or_null`: NaN/inf as null).
* :func:`output_problem`: why a path cannot be written, asked before any work.
* :func:`os_fault`: the one line a script prints for a fault of the file system (disk full,
  read-only, permission denied) while writing a run folder.
* :func:`folder_file`, :func:`open_fd`, :func:`open_text`, :func:`read_bytes`,
  :func:`links_in`: the one way to open a run folder's files. A name must be a plain file name
  (no separator, not ``..``, not absolute) and the file is opened with ``O_NOFOLLOW``: a
  symbolic link (to a file outside the folder, say) is refused, never followed
  (:class:`UnsafePath`, one line). Every writer below goes through them: the temporary file
  (created exclusively, never followed) and the target (a link there is refused).

This module is a leaf: it imports nothing of ``gp_torchrl``, so the writers of every layer
(``rl/teacher.py``, ``algorithms/distill.py``, ``run/``) use it (tests/test_structure.py).
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["UnsafePath", "atomic_write_bytes", "finite_or_null", "folder_file", "links_in",
           "open_fd", "open_text", "os_fault", "output_problem", "read_bytes",
           "save_individuals"]

OS_FAULTS = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is spent",
             errno.EROFS: "the file system is read-only", errno.EACCES: "permission denied",
             errno.EPERM: "operation not permitted"}


def os_fault(error: OSError) -> str | None:
    """The one-line message for a file system fault (:data:`OS_FAULTS`) met while writing a
    run folder, else None. Every file of a run folder is written whole or not at all (a
    temporary file renamed over it; stats.csv's rows past the checkpoint are dropped on
    resume), so the folder holds the last complete generation and the same command resumes."""
    what = OS_FAULTS.get(error.errno)
    if what is None:
        return None
    where = f" writing {error.filename}" if error.filename else " writing the run folder"
    return (f"{what}{where} (the run folder is intact; the same command resumes once there "
            f"is room or write access)")


class UnsafePath(ValueError):
    """A run folder's file that would be opened through a symbolic link or outside the folder
    (the message is one line)."""


def folder_file(folder: str | os.PathLike, name: object) -> Path:
    """``folder / name`` for a plain file name (a str, not empty, not ``.`` or ``..``, without
    a path separator or a NUL): nothing a saved file names can leave the folder."""
    if (not isinstance(name, str) or name in ("", ".", "..") or "/" in name or "\\" in name
            or "\0" in name or (os.altsep and os.altsep in name)):
        raise UnsafePath(f"{str(name)[:80]!r} is not a plain file name inside {folder} (no "
                         f"separator, not '..', not absolute)")
    return Path(folder) / name


def _refuse_link(path: Path) -> None:
    try:
        if stat.S_ISLNK(os.lstat(path).st_mode):
            raise UnsafePath(f"{path} is a symbolic link: refused (a run folder's files are "
                             f"never opened through a link)")
    except FileNotFoundError:
        pass


def open_fd(path: str | os.PathLike, flags: int, mode: int = 0o666) -> int:
    """``os.open(path, flags | O_NOFOLLOW)``: a symbolic link as the last part of ``path`` is
    :class:`UnsafePath`, never followed (other OS errors as they are)."""
    path = Path(path)
    try:
        return os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    except OSError as error:
        if error.errno == errno.ELOOP or (error.errno == errno.EEXIST and os.path.islink(path)):
            raise UnsafePath(f"{path} is a symbolic link: refused (a run folder's files are "
                             f"never opened through a link)") from None
        raise


_TEXT_FLAGS = {"r": os.O_RDONLY, "w": os.O_WRONLY | os.O_CREAT | os.O_TRUNC,
               "a": os.O_WRONLY | os.O_CREAT | os.O_APPEND}


def open_text(path: str | os.PathLike, mode: str = "r", **kwargs):
    """``open(path, mode)`` (``r``, ``w`` or ``a``, text) through :func:`open_fd`."""
    return os.fdopen(open_fd(path, _TEXT_FLAGS[mode]), mode, **kwargs)


def read_bytes(path: str | os.PathLike, limit: int | None = None) -> bytes:
    """The bytes of ``path`` through :func:`open_fd` (a link refused); ``limit``: a file larger
    than that many bytes is :class:`UnsafePath` (refused before it is read)."""
    fd = open_fd(path, os.O_RDONLY)
    with os.fdopen(fd, "rb") as f:
        if limit is not None and os.fstat(f.fileno()).st_size > limit:
            raise UnsafePath(f"{path} is larger than {limit} bytes: refused")
        return f.read()


def links_in(folder: str | os.PathLike, below: tuple[str, ...] = (".hydra",)) -> list[str]:
    """The symbolic links among ``folder``'s entries and those of its sub-folders ``below``
    (relative names): a run folder holding one is refused before anything is written."""
    folder, found = Path(folder), []
    for sub in ("", *below):
        where = folder / sub if sub else folder
        if sub and (where.is_symlink() or not where.is_dir()):
            continue
        try:
            entries = list(os.scandir(where))
        except FileNotFoundError:
            continue
        found += [os.path.join(sub, e.name) for e in entries if e.is_symlink()]
    return sorted(found)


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
    tmp.unlink(missing_ok=True)  # (one a killed writer left; a link is removed, not followed)
    _write_replace(path, tmp, data, fsync=True)


def _write_replace(path: Path, tmp: Path, data: bytes, *, fsync: bool) -> None:
    """``data`` into ``tmp`` (created exclusively, never through a link), renamed over
    ``path`` (a link there is refused first); ``tmp`` removed on any error."""
    _refuse_link(path)
    fd = open_fd(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
    # Not tempfile.mkstemp: its files are private (0600); os.open's 0o666 honours the umask.
    tmp = path.with_name(f".{path.name}.{os.urandom(4).hex()}.tmp")
    _write_replace(path, tmp, text.encode("utf-8"), fsync=False)
