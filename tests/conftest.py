"""Shared test helpers: the repository paths, the tiny runs, and ``scripts/train.py`` (and the
other scripts) in a process of their own, as a user or a cluster job runs them
(:func:`run_script`: forked from ``tests/script_server.py``, which has their imports done).

Test files import these by name (``from conftest import ROOT, train``): pytest puts ``tests/`` on
``sys.path`` because it has no ``__init__.py``.

Markers: ``slow`` is an end-to-end run (``scripts/train.py`` or another script as a subprocess,
or ``gp_torchrl.run.experiment.run`` in-process) or a sweep over hundreds of random trees or
programs (tens of CPU seconds each). ``pytest -m "not slow"`` is the development loop; the plain
``pytest -q`` (CI) runs everything.
"""

from __future__ import annotations

import atexit
import csv
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "scripts" / "train.py"
EVALUATE = ROOT / "scripts" / "evaluate.py"

# tiny runs with enough generations (about 0.1 s each) that a poller can kill a run mid-way
GPDQN_RUN = [
    "evolution.mu=4", "evolution.lambda_=4", "evolution.generations=12",
    "algo.train_episodes=1", "algo.eval_episodes=1", "algo.lanes_per_individual=2",
    "env.max_episode_steps=40", "final_eval_episodes=3", "progress=false",
]
TREEGP_RUN = [
    "algo=treegp", "evolution.mu=6", "evolution.lambda_=6", "evolution.generations=12",
    "algo.reevaluation.simulation_budget=2", "algo.reevaluation.parallel_update=4",
    "algo.reevaluation.budget_schedule=[[1,3]]", "final_eval_episodes=3", "progress=false",
    "env.max_episode_steps=60",
]
LINEARGP_RUN = ["algo=lineargp", *TREEGP_RUN[1:]]
RUNS = {"gpdqn": GPDQN_RUN, "treegp": TREEGP_RUN, "lineargp": LINEARGP_RUN}
GENERATIONS = 12


class ScriptServer:
    """``tests/script_server.py``: a parent with the scripts' imports done, forking one process
    per run (its docstring). A pytest worker starts one on first use, and one more for each
    run started while all others are busy (tests that run two at a time from threads)."""

    _idle: list[ScriptServer] = []
    _lock = threading.Lock()

    def __init__(self):
        self.process = subprocess.Popen([sys.executable, str(ROOT / "tests" / "script_server.py")],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, bufsize=0,
                                        cwd=ROOT)
        self.pending = b""
        atexit.register(self.close)

    @classmethod
    def take(cls) -> ScriptServer:
        with cls._lock:
            while cls._idle:
                server = cls._idle.pop()
                if server.process.poll() is None:
                    return server
        return cls()

    def give_back(self) -> None:
        with self._lock:
            self._idle.append(self)

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.stdin.close()
            self.process.wait(timeout=30)

    def _reply(self, timeout: float | None) -> dict | None:
        """The next JSON line from the server, None after ``timeout`` seconds without one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while b"\n" not in self.pending:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([self.process.stdout], [], [], left)[0]:
                return None
            chunk = os.read(self.process.stdout.fileno(), 65536)
            if not chunk:
                raise RuntimeError("tests/script_server.py ended")
            self.pending += chunk
        line, self.pending = self.pending.split(b"\n", 1)
        return json.loads(line)

    def start(self, cmd: list[str], cwd: Path, env: dict | None, out: Path, err: Path) -> int:
        """Fork ``cmd`` (``python script args``), its stdout and stderr into ``out`` and
        ``err``; returns its pid. The server is this run's until its status is read."""
        request = {"script": cmd[1], "args": cmd[2:], "cwd": str(cwd),
                   "env": dict(os.environ if env is None else env),
                   "stdout": str(out), "stderr": str(err)}
        self.process.stdin.write((json.dumps(request) + "\n").encode())
        reply = self._reply(300)  # (a fork on a loaded machine can wait: a hang guard, not a check)
        if reply is None:
            raise RuntimeError("tests/script_server.py did not start the script in 300 s")
        return reply["pid"]

    def status(self, timeout: float | None) -> int | None:
        """The exit status of the run started last, None if it has not ended in ``timeout``."""
        reply = self._reply(timeout)
        return None if reply is None else reply["status"]


class ScriptProcess:
    """A script running in a process of its own, as :class:`subprocess.Popen` has it (``pid``,
    ``poll``, ``wait``, ``send_signal``, ``kill``, ``returncode``), its stdout and stderr in
    files (``stdout_text()``, ``stderr_text()``): forked by a :class:`ScriptServer`, or a fresh
    interpreter with ``GP_TORCHRL_TEST_SUBPROCESS=1``."""

    def __init__(self, script: Path, args, *, cwd: Path = ROOT, env: dict | None = None):
        self.args = [sys.executable, str(script), *map(str, args)]
        self._tmp = tempfile.TemporaryDirectory()
        self.stdout_path = Path(self._tmp.name) / "stdout"
        self.stderr_path = Path(self._tmp.name) / "stderr"
        self.returncode: int | None = None
        self._server: ScriptServer | None = None
        self._popen: subprocess.Popen | None = None
        if os.environ.get("GP_TORCHRL_TEST_SUBPROCESS") == "1":
            with self.stdout_path.open("w") as out, self.stderr_path.open("w") as err:
                self._popen = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=out,
                                               stderr=err, cwd=cwd, env=env)
            self.pid = self._popen.pid
        else:
            self._server = ScriptServer.take()
            self.pid = self._server.start(self.args, cwd, env, self.stdout_path,
                                          self.stderr_path)

    def wait(self, timeout: float | None = None) -> int:
        """The exit status; :class:`subprocess.TimeoutExpired` if it has not ended in
        ``timeout`` seconds (the process is left running)."""
        if self.returncode is None:
            if self._popen is not None:
                self.returncode = self._popen.wait(timeout)
            else:
                status = self._server.status(timeout)
                if status is None:
                    raise subprocess.TimeoutExpired(self.args, timeout)
                self.returncode = status
                self._server.give_back()
                self._server = None
        return self.returncode

    def poll(self) -> int | None:
        try:
            return self.wait(0)
        except subprocess.TimeoutExpired:
            return None

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:  # it ended since the poll
                pass

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def stdout_text(self) -> str:
        return self.stdout_path.read_text()

    def stderr_text(self) -> str:
        return self.stderr_path.read_text()

    def completed(self, timeout: float | None = None) -> subprocess.CompletedProcess:
        """Wait (SIGKILL after ``timeout`` seconds: :class:`subprocess.TimeoutExpired`) and
        return the completed process, its output as text."""
        try:
            self.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            self.wait(60)
            raise subprocess.TimeoutExpired(self.args, timeout, self.stdout_text(),
                                            self.stderr_text()) from None
        done = subprocess.CompletedProcess(self.args, self.returncode, self.stdout_text(),
                                           self.stderr_text())
        self._tmp.cleanup()
        return done


def run_script(script: Path, args, *, cwd: Path = ROOT, timeout: float = 120,
               env: dict | None = None) -> subprocess.CompletedProcess:
    """``python script args`` in ``cwd`` (``env``: its environment, else this one's), in a
    process of its own (:class:`ScriptProcess`), to its end. Returns the completed process
    (text stdout, stderr)."""
    return ScriptProcess(script, args, cwd=cwd, env=env).completed(timeout)


def start_train(run_dir: Path, overrides) -> ScriptProcess:
    """``scripts/train.py overrides`` into ``run_dir``, from its parent folder, started and
    left running (:class:`ScriptProcess`)."""
    return ScriptProcess(TRAIN, [*overrides, f"hydra.run.dir={run_dir}"], cwd=run_dir.parent)


def kill_when(proc: ScriptProcess, ready, what: str, timeout: float = 300) -> None:
    """SIGKILL ``proc`` as soon as ``ready()`` holds (polled); fails if it does not within
    ``timeout`` seconds or the process ended first (it must really be interrupted)."""
    deadline = time.monotonic() + timeout
    try:
        while proc.poll() is None:
            if ready():
                proc.send_signal(signal.SIGKILL)
                break
            assert time.monotonic() < deadline, f"no {what} in {timeout} s"
            time.sleep(0.002)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, f"the run ended before {what}"


def train(run_dir: Path, overrides, *, ok: bool = True, timeout: float = 300):
    """``scripts/train.py overrides`` into ``run_dir``, run from its parent folder
    (:func:`run_script`); with ``ok`` the run must succeed. Returns the completed process."""
    done = run_script(TRAIN, [*overrides, f"hydra.run.dir={run_dir}"], cwd=run_dir.parent,
                      timeout=timeout)
    if ok:
        assert done.returncode == 0, done.stderr[-3000:]
    return done


def stats_rows(run_dir: Path) -> list[dict]:
    with (run_dir / "stats.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def assert_one_line_error(done, *needles: str) -> str:
    """Exit status 2, exactly one ``error:`` line on stderr naming ``needles``, no traceback."""
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    assert done.returncode == 2, (done.returncode, done.stderr[-3000:])
    errors = [line for line in done.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, done.stderr[-3000:]
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]


def compose_cfg(overrides):
    """The Hydra config of ``conf/`` under ``overrides``, composed in-process."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))
