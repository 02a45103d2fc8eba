"""Issue 37, faults: a file system that refuses a write (``ENOSPC`` disk full, ``EROFS``
read-only, ``EACCES`` permission denied) ends ``scripts/train.py`` with one line, exit status 1,
no traceback: ``error: <what> (the run folder is intact; the same command resumes ...)``
(``run/files.os_fault``), and the folder is as the last complete generation left it, so the same
command resumes to the outputs of an uninterrupted run.

The faults are real ones where the machine allows: a small tmpfs (``mount -t tmpfs -o size=``)
that fills up, and one remounted read-only; a folder without write permission (``chmod``) when
not running as root (root writes through it). A row is skipped, naming why, where neither works.
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import subprocess
from pathlib import Path

import pytest
from conftest import GPDQN_RUN, train


@contextlib.contextmanager
def tmpfs(folder: Path, size: str):
    """A tmpfs of ``size`` mounted on ``folder`` (unmounted at the end); pytest.skip where this
    machine does not let this process mount one."""
    folder.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None:
        pytest.skip("no mount command on this machine")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip()[:100]})")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def remount(folder: Path, options: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{options}", str(folder)], check=True,
                   capture_output=True)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def assert_one_line_fault(done, *needles: str) -> str:
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    assert done.returncode == 1, (done.returncode, done.stderr[-3000:])
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, done.stderr[-3000:]
    assert "the run folder is intact; the same command resumes" in errors[0]
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("faults") / "run"
    train(run_dir, GPDQN_RUN)
    return run_dir


# --- the message: one table of the faults ---
FAULTS = {errno.ENOSPC: "the disk is full", errno.EROFS: "read-only",
          errno.EACCES: "permission denied"}


@pytest.mark.parametrize("code", list(FAULTS))
def test_each_os_fault_has_its_one_line(code):
    from gp_torchrl.run.files import os_fault

    message = os_fault(OSError(code, os.strerror(code), "/x/checkpoint.json"))
    assert FAULTS[code] in message and "/x/checkpoint.json" in message and "\n" not in message
    assert "the run folder is intact; the same command resumes" in message
    assert os_fault(OSError(errno.EIO, "I/O error")) is None  # (anything else: as it is)


# --- the real faults ---
@pytest.mark.slow
def test_a_full_disk_ends_in_one_line_and_the_same_command_resumes(finished, tmp_path):
    with tmpfs(tmp_path / "small", "60k") as disk:
        run_dir = disk / "run"
        done = train(run_dir, GPDQN_RUN, ok=False)
        assert_one_line_fault(done, "the disk is full")
        assert not list(run_dir.glob(".*.tmp"))  # (a temporary file is removed)
        remount(disk, "size=8m")
        train(run_dir, GPDQN_RUN)  # the same command, now with room
        for name in ("pareto.json", "best.json"):
            assert (run_dir / name).read_bytes() == (finished / name).read_bytes(), name


@pytest.mark.slow
def test_a_read_only_folder_ends_in_one_line_and_is_left_as_it_was(finished, tmp_path):
    with tmpfs(tmp_path / "ro", "8m") as disk:
        run_dir = disk / "run"
        shutil.copytree(finished, run_dir)
        remount(disk, "ro")
        before = snapshot(run_dir)
        # a larger budget: the run would go on from its checkpoint and write every file
        done = train(run_dir, [*GPDQN_RUN, "evolution.generations=14"], ok=False)
        assert_one_line_fault(done, "read-only")
        assert snapshot(run_dir) == before


@pytest.mark.slow
def test_a_folder_without_write_permission_ends_in_one_line(finished, tmp_path):
    if os.geteuid() == 0:
        pytest.skip("running as root: chmod does not stop root's writes (the read-only tmpfs "
                    "row holds the same promise)")
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir)
    before = snapshot(run_dir)
    run_dir.chmod(0o555)
    try:
        done = train(run_dir, [*GPDQN_RUN, "evolution.generations=14"], ok=False)
    finally:
        run_dir.chmod(0o755)
    assert_one_line_fault(done, "permission denied")
    assert snapshot(run_dir) == before
