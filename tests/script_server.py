"""The repository's scripts (``scripts/train.py`` and the others) run for the tests without
paying the interpreter's start each time.

A pytest worker starts this once (``conftest.run_script``). It imports what the scripts import
(torch, tensordict, torchrl, Hydra, gp_torchrl: about 5 s of a 2-core machine's CPU per process)
and what a run would do before its first step (:func:`warm_up`: about 2 s more), and then, for
each request on stdin (one JSON line: ``script``, ``args``, ``cwd``, ``env``, ``stdout``,
``stderr``), forks a child that runs ``script args`` as ``__main__`` in ``cwd`` with that
environment, its stdout and stderr in those files, its stdin on ``/dev/null`` and
``sys.path[0]`` the script's folder. Each run is its own process, forked from this pristine
parent (nothing of one run reaches the next); its exit status is a real process's (``sys.exit``
codes, 1 and a traceback on an uncaught exception, ``-N`` when signal N ended it). The replies
on stdout are two JSON lines per request: ``{"pid": ...}`` when the child starts and
``{"status": ...}`` when it has ended.

``GP_TORCHRL_TEST_SUBPROCESS=1`` makes ``conftest.ScriptProcess`` start a fresh interpreter per run
instead (``subprocess.Popen``).
"""

from __future__ import annotations

import json
import os
import runpy
import sys
import traceback
from pathlib import Path

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def child(request: dict) -> None:
    """In the forked child: run the script as ``__main__``; leaves through ``SystemExit``."""
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    stdin = os.open(os.devnull, os.O_RDONLY)
    os.dup2(stdin, 0)
    for fd, path in ((1, request["stdout"]), (2, request["stderr"])):
        target = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(target, fd)
        os.close(target)
    sys.stdin = open(0, closefd=False)  # noqa: SIM115 (the process's own stdin, kept open)
    script = request["script"]
    sys.argv = [script, *request["args"]]
    sys.path[0] = str(Path(script).resolve().parent)  # as `python <script>` has it
    code: int | str | None = 0
    try:
        runpy.run_path(script, run_name="__main__")
    except SystemExit as done:
        code = done.code
    except BaseException:  # what the interpreter does with an uncaught exception
        traceback.print_exc()
        code = 1
    if isinstance(code, str):  # sys.exit("text"): the text on stderr, status 1
        print(code, file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    raise SystemExit(0 if code is None else code)  # the interpreter's own exit (atexit runs)


def warm_up() -> None:
    """What every run would otherwise do first, done once here: the modules imported lazily on
    a run's way (pandas, by tensordict's first module call; setuptools, by torch's extension
    loader; sympy's parts, by the exports; Hydra's plugins, by its plugin scan), the compiled
    evaluators loaded from torch's extension cache, Gymnasium's environments registered."""
    import contextlib

    import gymnasium.envs.classic_control  # noqa: F401
    import sympy.assumptions.wrapper  # noqa: F401
    import sympy.combinatorics  # noqa: F401
    import sympy.sets.setexpr  # noqa: F401
    import sympy.tensor.tensor  # noqa: F401
    import torch.utils.cpp_extension  # noqa: F401
    from hydra.core.plugins import Plugins

    from gp_torchrl import native

    with contextlib.suppress(ImportError):  # (pandas comes with the bench extra only: the
        import pandas  # noqa: F401         #  scripts run without it, and so do the tests)
    Plugins.instance()  # (imports every plugin: the launchers, sweepers, config sources)
    native.load()


def main() -> None:
    sys.path[0] = str(SCRIPTS)  # (not tests/)
    import hydra  # noqa: F401  (what the scripts import, imported once here)
    import torch  # noqa: F401
    import tqdm  # noqa: F401

    import gp_torchrl.run.experiment  # noqa: F401

    warm_up()

    replies = sys.stdout
    for line in sys.stdin:
        request = json.loads(line)
        pid = os.fork()
        if pid == 0:
            child(request)
        replies.write(json.dumps({"pid": pid}) + "\n")
        replies.flush()
        _, status = os.waitpid(pid, 0)
        replies.write(json.dumps({"status": os.waitstatus_to_exitcode(status)}) + "\n")
        replies.flush()


if __name__ == "__main__":
    main()
