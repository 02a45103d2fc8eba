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
    "a teacher setting with teacher=auto's defaults": (
        ["algo=distill", "env.id=Pendulum-v1", "teacher.lr=0.1"], "name the kind"),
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


# --- 3. issue 37: every entry point's bad input, one line ---
TRAIN_TEACHER = ROOT / "scripts" / "train_teacher.py"
REPORT = ROOT / "scripts" / "report.py"
REPLAY = ROOT / "scripts" / "replay_results.py"


def tree_of(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


# Hydra's grammar refuses these before any schema sees them (config.check_override_grammar,
# the parse step before Hydra's): (script, overrides, text of the error line)
GRAMMAR = {
    "an Arabic-Indic digit": (ROOT / "scripts" / "train.py", ["seed=٣"], "seed=٣"),
    "full-width letters": (ROOT / "scripts" / "train.py", ["logger=ｃｓｖ"], "logger=ｃｓｖ"),
    "a 5000-digit seed": (ROOT / "scripts" / "train.py", ["seed=" + "9" * 5000], "4300 digits"),
    "train_teacher.py: an Arabic-Indic digit": (TRAIN_TEACHER, ["teacher=ppo", "seed=٣",
                                                                "+out=t"], "seed=٣"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(GRAMMAR))
def test_an_override_hydras_grammar_refuses_is_one_line_and_no_folder(case, tmp_path):
    script, overrides, needle = GRAMMAR[case]
    done = run_script(script, [*GPDQN_RUN, *overrides], cwd=tmp_path)
    assert_one_line_error(done, needle, "Hydra's grammar")
    assert tree_of(tmp_path) == []  # (no outputs/ folder: refused before Hydra runs)


# train_teacher.py: its schema, and +out, checked before any training (teacher.py's schemas)
BAD_TEACHER_TRAINING = {
    "teacher.minibatch=0": (["teacher.minibatch=0"], "teacher.minibatch"),
    "teacher.lr=-1": (["teacher.lr=-1"], "teacher.lr"),
    "teacher.final_episodes=0": (["teacher.final_episodes=0"], "teacher.final_episodes"),
    "+out under a file": (["+out=afile/teacher"], "afile is a file"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BAD_TEACHER_TRAINING))
def test_bad_train_teacher_input_is_refused_before_training(case, tmp_path):
    overrides, needle = BAD_TEACHER_TRAINING[case]
    (tmp_path / "afile").write_text("a file\n")
    out = [] if any(o.startswith("+out") for o in overrides) else ["+out=teacher"]
    done = run_script(TRAIN_TEACHER, ["teacher=ppo", "progress=false", *out, *overrides],
                      cwd=tmp_path)
    assert_one_line_error(done, needle)
    assert not (tmp_path / "teacher").exists() and not (tmp_path / "afile" / "teacher").exists()


def _good_teacher(folder: Path) -> Path:
    from gp_torchrl.rl.teacher import Teacher, TeacherSpec, make_network, save_teacher

    spec = TeacherSpec(kind="dqn", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[8],
                       activation="tanh", return_mean=200.0, return_std=1.0, final_episodes=10)
    save_teacher(folder, Teacher(make_network(spec), spec))
    return folder


def _edit_json(**change):
    def edit(path: Path) -> None:
        raw = json.loads(path.read_text())
        raw.update(change)
        path.write_text(json.dumps(raw))
    return edit


# bad teacher.json files for teacher=file: (a change to the file, extra overrides, error text)
BAD_TEACHERS = {
    '"hidden": 5': (_edit_json(hidden=5), [], "sizes must be integers"),
    "binary bytes": (lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00"), [], "UTF-8"),
    "deep nesting": (lambda p: p.write_text("[" * 100_000 + "]" * 100_000), [], "nested deeper"),
    '"return_mean": "high" with a target_return': (
        _edit_json(return_mean="high"), ["teacher.target_return=100"], "return_mean"),
    "an empty weights_sha256": (_edit_json(weights_sha256=""), [], "weights_sha256"),
    "an edited return_mean": (_edit_json(return_mean=500.0), [], "does not match its sha256"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BAD_TEACHERS))
def test_a_bad_teacher_file_is_one_line_and_no_run_folder(case, tmp_path):
    change, overrides, needle = BAD_TEACHERS[case]
    teacher = _good_teacher(tmp_path / "teacher")
    change(teacher / "teacher.json")
    before = {p.name: p.read_bytes() for p in teacher.iterdir()}
    done = train(tmp_path / "run", ["algo=distill", "teacher=file", f"teacher.path={teacher}",
                                    "evolution.mu=4", "evolution.lambda_=4", "progress=false",
                                    *overrides], ok=False)
    assert_one_line_error(done, needle)
    assert not (tmp_path / "run").exists()  # (no half-written fresh run folder)
    assert {p.name: p.read_bytes() for p in teacher.iterdir()} == before


# a malformed .hydra/config.yaml beside a run's files: report.py and replay_results.py
BAD_RECORDS = {
    "bad YAML": ("seed: [0\nenv: {id: CartPole-v1\n", "malformed YAML"),
    "a !!python tag": ("seed: !!python/object/apply:os.system ['touch pwned']\n", "malformed YAML"),
    "seed: abc": ("seed: abc\nfinal_eval_episodes: 3\nenv: {id: CartPole-v1, name: null, "
                  "max_episode_steps: 40}\nalgo: {name: gpdqn}\n", "seed is 'abc'"),
    "binary bytes": (b"\xff\xfe\x00\x01", "not UTF-8"),
}


@pytest.mark.slow
@pytest.mark.parametrize("script", ["report", "replay_results"])
@pytest.mark.parametrize("case", list(BAD_RECORDS))
def test_a_malformed_run_config_is_one_line(case, script, tmp_path):
    text, needle = BAD_RECORDS[case]
    run_dir = tmp_path / "runs" / "run"
    (run_dir / ".hydra").mkdir(parents=True)
    config = run_dir / ".hydra" / "config.yaml"
    config.write_bytes(text if isinstance(text, bytes) else text.encode())
    (run_dir / "stats.csv").write_text("generation,episodes,best_return\n0,4,10.0\n")
    (run_dir / "best.json").write_text(json.dumps({**GOOD_ENTRY, "return_mean": 1.0,
                                                   "return_std": 0.0, "episodes": 3}))
    if script == "report":
        done = run_script(REPORT, [tmp_path / "runs", "--out", tmp_path / "report"], cwd=tmp_path)
    else:
        done = run_script(REPLAY, [run_dir], cwd=tmp_path)
    assert_one_line_error(done, needle, "config.yaml")
    assert not (tmp_path / "pwned").exists() and not (tmp_path / "report").exists()


def test_a_huge_tree_text_is_refused_before_any_regex_reads_it():
    import time

    from gp_torchrl.rl.policies import individual_from_entry, max_input_index, policy_from_entry
    from gp_torchrl.trees.export import MAX_TEXT_LENGTH

    huge = "add(" * 10 + "x0" * (5 * MAX_TEXT_LENGTH)
    entry = {**GOOD_ENTRY, "trees": [huge, "x1"]}
    start = time.perf_counter()
    for call in (lambda: policy_from_entry(entry, "CartPole-v1"),
                 lambda: individual_from_entry(entry, 4, 2), lambda: max_input_index([huge])):
        with pytest.raises(ValueError, match=f"{MAX_TEXT_LENGTH}"):
            call()
    assert time.perf_counter() - start < 1.0


@pytest.mark.slow
def test_a_210_mb_entries_file_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "best.json"
    with path.open("wb") as f:  # (a sparse file: 210 MB that take no room)
        f.truncate(210 * 1024 * 1024)
    done = evaluate(path)
    assert_one_line_error(done, "larger than")
