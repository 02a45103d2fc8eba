"""Issue 6, reliability and security (continued from ``test_reliability.py``): bad input to
``scripts/train.py`` and ``scripts/evaluate.py`` fails fast in one line, and no eval/exec/
unpickling anywhere in the package and scripts. (A file of its own so that the two halves run
on separate pytest-xdist workers.)"""

from __future__ import annotations

import ast
import builtins
import json
import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import EVALUATE, GPDQN_RUN, ROOT, assert_one_line_error, run_script, train

# --- 1. bad input ---------------------------------------------------------------------------------
# (overrides, expected): expected is the text the one "error:" line must hold, or ("hydra",
# text) for a config group option that does not exist (env=nosuchenv; algo=foo is the same),
# which Hydra itself refuses before any code of train.py runs: its own multi-line message
# naming the available options, exit status 1, no traceback
BAD_TRAIN_INPUT = {
    "unknown env name": (["env=nosuchenv"], "env=nosuchenv"),
    "unknown algorithm in a sweep": (["-m", "algo=gpdqn,nosuchalgo"], "algo=nosuchalgo"),
    "unknown Gymnasium id": (["env.id=NoSuchEnv-v0"], "NoSuchEnv-v0"),
    "continuous actions for GP-DQN": (["env.id=MountainCarContinuous-v0"],
                                      "algo=gpdqn needs discrete actions"),
    "an image observation": (["env.id=CarRacing-v3"], "CarRacing-v3"),
    "unknown algorithm": (["algo.name=foo"], "unknown algorithm 'foo'"),
    "mu=0": (["evolution.mu=0"], "evolution.mu"),
    "negative episodes": (["algo.train_episodes=-1"], "algo.train_episodes"),
    "budget below one generation": (["evolution.max_episodes=10"], "evolution.max_episodes"),
    "no frame budget": (["evolution.max_frames=0"], "evolution.max_frames"),
    "unknown primitive": (["algo.primitives=[add,foo]"], "foo"),
    "typo in an evolution key": (["+evolution.mutbp=0.5"], "mutbp"),
    "typo in a dqn key": (["+algo.dqn.eps_decay_frames=5"], "eps_decay_frames"),
    "cxpb + mutpb > 1": (["evolution.cxpb=0.5", "evolution.mutpb=0.6"], "cxpb"),
}


def run_table(base: Path, cases: dict, command) -> dict:
    """``command(folder, case)`` for every case, two at a time (each in its own empty folder):
    {case: (folder, completed process)}."""
    def one(item):
        index, case = item
        folder = base / f"case{index}"
        folder.mkdir()
        return case, (folder, command(folder, case))

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(one, enumerate(cases)))


@pytest.fixture(scope="module")
def train_table(tmp_path_factory):
    def command(folder, case):
        return train(folder / "run", [*GPDQN_RUN, *BAD_TRAIN_INPUT[case][0]], ok=False,
                     timeout=120)

    return run_table(tmp_path_factory.mktemp("bad_train_input"), BAD_TRAIN_INPUT, command)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BAD_TRAIN_INPUT))
def test_bad_input_to_train_fails_fast_in_one_line_and_leaves_no_run_folder(case, train_table):
    expected = BAD_TRAIN_INPUT[case][1]
    folder, done = train_table[case]
    assert_one_line_error(done, expected)
    assert not (folder / "run").exists()
    assert list(folder.iterdir()) == []  # nothing else written either


def test_a_config_group_choice_conf_does_not_have_is_one_line_naming_the_options():
    from gp_torchrl.run.config import ConfigError, check_group_choices

    conf = ROOT / "conf"
    for fine in (["env=lunar", "algo=distill", "+teacher=ppo", "seed=3"],
                 ["-m", "env=cartpole,mountaincar", "algo=treegp,lineargp"],
                 ["teacher=null", "env.id=NoSuchEnv-v0", "evolution.mu=4"],
                 ["hydra/launcher=submitit_local", "algo=choice(gpdqn,nope)"],
                 ["--config-dir", "/my/conf", "env=myenv"],  # (their folders may have more)
                 ["--config-dir=/my/conf", "env=myenv"], ["-cd", "/my/conf", "env=myenv"],
                 ["hydra.searchpath=[file:///my/conf]", "env=myenv"]):
        check_group_choices(fine, conf)  # (a key, Hydra's groups, sweep functions: Hydra's)
    for bad, message in ((["env=nope"], "env=nope: no such option (conf/env/ has acrobot, "
                                        "cartpole, gym, lunar, lunar_continuous, mountaincar, "
                                        "mountaincar_continuous, pendulum)"),
                         (["-m", "algo=gpdqn,treegpp"], "algo=treegpp: no such option"),
                         (["+teacher=pop"], "teacher=pop: no such option"),
                         (["target=hardd"], "target=hardd")):
        with pytest.raises(ConfigError, match=re.escape(message)):
            check_group_choices(bad, conf)


GOOD_ENTRY = {"env": "CartPole-v1", "algo": "gpdqn",
              "primitives": ["add", "sub", "mul", "div", "sin", "dif"],
              "trees": ["0.0", "add(x2, x3)"]}  # push right when the pole falls right
MARKER = "pwned"
BAD_SAVED_FILES = {
    "more inputs than the env": (["add(x5, 1.0)", "x1"], "x5"),
    "unknown token": (["add(x0, foo)", "x1"], "unknown token 'foo'"),
    "a power tower": (["9**9**9**9", "x1"], "tree 0"),
    "an import": (["x0", f"__import__('os').system('touch {MARKER}')"], "__import__"),
    "malformed JSON": ('{"env": "CartPole-v1", "trees": ["x0", ', "malformed JSON"),
}


def evaluate(path: Path, *args: str, timeout: float = 120):
    return run_script(EVALUATE, [path, *args], timeout=timeout, cwd=path.parent)


@pytest.fixture(scope="module")
def evaluate_table(tmp_path_factory):
    cases = {**BAD_SAVED_FILES, "good": (GOOD_ENTRY["trees"], None)}

    def command(folder, case):
        content = cases[case][0]
        path = folder / "best.json"
        path.write_text(content if isinstance(content, str)
                        else json.dumps({**GOOD_ENTRY, "trees": content}))
        return evaluate(path, "env=cartpole", "episodes=2")  # 9**9**9**9 would never end

    return run_table(tmp_path_factory.mktemp("saved_files"), cases, command)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BAD_SAVED_FILES))
def test_bad_saved_file_is_refused_in_one_line_without_being_evaluated(case, evaluate_table):
    folder, done = evaluate_table[case]  # (evaluate's timeout: a hang guard)
    assert not (folder / MARKER).exists()
    assert_one_line_error(done, BAD_SAVED_FILES[case][1])
    assert "episodes (seed" not in done.stdout  # refused before any episode ran


@pytest.mark.slow
def test_evaluate_measures_a_good_saved_file(evaluate_table):
    """The control of the table above: the same command on a good entry works."""
    _, done = evaluate_table["good"]
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 episodes (seed" in done.stdout


# --- 2. no eval / exec / unpickling ---------------------------------------------------------------
FORBIDDEN = {
    "builtins.eval", "builtins.exec", "builtins.compile", "builtins.__import__",
    "importlib.import_module",
    "pickle.load", "pickle.loads", "pickle.Unpickler", "_pickle.load", "_pickle.loads",
    "cPickle.load", "cPickle.loads", "dill.load", "dill.loads", "cloudpickle.load",
    "cloudpickle.loads", "marshal.load", "marshal.loads", "shelve.open", "joblib.load",
    "pandas.read_pickle",
    "deap.gp.compile", "deap.gp.compileADF",
}
# (file, what) -> why it is allowed. The package itself needs none.
ALLOWED = {
    # a speed baseline: DEAP's own compile of trees the benchmark generated, never loaded ones
    ("scripts/benchmarks/naive.py", "deap.gp.compile"),
}
SCANNED = sorted(
    [*ROOT.glob("gp_torchrl/**/*.py"), *ROOT.glob("scripts/**/*.py")], key=lambda p: str(p)
)


def unsafe_calls(source: str) -> list[tuple[int, str]]:
    """(line, what) of every use of eval/exec/compile/__import__, unpickling, torch.load
    without weights_only=True, deap's gp.compile and PrimitiveTree.from_string in ``source``."""
    tree = ast.parse(source)
    aliases = {}  # local name -> the dotted name it was imported as
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname:
                    aliases[alias.asname] = alias.name
                else:
                    aliases[alias.name.split(".")[0]] = alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                aliases[alias.asname or alias.name] = f"{node.module}.{alias.name}"

    def dotted(node) -> str | None:
        """``np.load`` -> ``numpy.load``, ``eval`` -> ``builtins.eval``; None: not a name."""
        parts = []
        while isinstance(node, ast.Attribute):
            parts.append(node.attr)
            node = node.value
        if not isinstance(node, ast.Name):
            return None
        root = aliases.get(node.id)
        if root is None:
            root = f"builtins.{node.id}" if hasattr(builtins, node.id) else node.id
        return ".".join([root, *reversed(parts)])

    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in ("from_string", "compileADF"):
            found.append((node.lineno, f"*.{node.attr}"))
        elif isinstance(node, ast.Name | ast.Attribute) and dotted(node) in FORBIDDEN:
            found.append((node.lineno, dotted(node)))  # called, or passed around to be called
        elif isinstance(node, ast.Call):
            name = dotted(node.func)
            given = {k.arg: k.value for k in node.keywords}
            if name in ("torch.load", "torch.serialization.load"):
                weights_only = given.get("weights_only")
                if not (isinstance(weights_only, ast.Constant) and weights_only.value is True):
                    found.append((node.lineno, name))
            elif name == "numpy.load" and "allow_pickle" in given:
                allow = given["allow_pickle"]
                if not (isinstance(allow, ast.Constant) and allow.value is False):
                    found.append((node.lineno, name))
            elif name == "builtins.getattr" and len(node.args) >= 2:
                attr = node.args[1]
                if isinstance(attr, ast.Constant) and attr.value in (
                    "eval", "exec", "compile", "__import__", "from_string", "load", "loads",
                    "compileADF", "import_module",
                ):
                    found.append((node.lineno, f"getattr(..., {ast.unparse(attr)})"))
    return sorted(set(found))




@pytest.mark.parametrize("source", [
    "eval('1')", "exec('x = 1')", "compile('1', 'f', 'eval')", "__import__('os')",
    "f = eval", "import builtins\nbuiltins.eval('1')", "import pickle\npickle.loads(b'')",
    "import pickle as p\np.load(f)", "from pickle import loads\nloads(b'')",
    "import torch\ntorch.load('m.pt')", "import torch\ntorch.load('m.pt', weights_only=False)",
    "from torch import load\nload('m.pt')",
    "import numpy as np\nnp.load('a.npy', allow_pickle=True)",
    "from deap import gp\ngp.compile(tree, pset)", "import deap.gp\ndeap.gp.compile(tree, pset)",
    "from deap.gp import compile as c\nc(tree, pset)", "from deap import gp\ngp.compileADF(t, p)",
    "from deap import gp\ngp.PrimitiveTree.from_string('x0', pset)",
    "tree.from_string(text, pset)", "getattr(__builtins__, 'eval')('1')",
    "import importlib\nimportlib.import_module(name)", "import marshal\nmarshal.loads(b'')",
])
def test_the_scanner_finds_every_unsafe_call(source):
    assert unsafe_calls(source), source


def test_the_scanner_lets_safe_look_alikes_pass():
    source = (
        "import re, json, torch\nimport numpy as np\nfrom deap import gp\n"
        "re.compile('x')\njson.loads('1')\ntorch.load('m.pt', weights_only=True)\n"
        "np.load('a.npy')\nnp.load('a.npy', allow_pickle=False)\ngp.PrimitiveTree([])\n"
        "def _compile(x):\n    return x\n_compile(1)\nmodel.eval()\n"
        "sympy.Piecewise(evaluate=False)\ngetattr(module, name)\n"
    )
    assert unsafe_calls(source) == []


def test_no_eval_exec_or_unpickling_in_the_package_and_scripts():
    assert any(p.parent.name == "gp_torchrl" for p in SCANNED) and len(SCANNED) > 10
    found = []
    for path in SCANNED:
        rel = path.relative_to(ROOT).as_posix()
        for line, what in unsafe_calls(path.read_text()):
            if (rel, what) not in ALLOWED:
                found.append(f"{rel}:{line}: {what}")
    assert found == []
