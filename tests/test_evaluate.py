"""scripts/evaluate.py: re-measuring saved individuals, a GIF of an episode, bad input."""

import importlib.util
import json
import os
import re
import sys

import imageio.v3 as iio
import pytest
from conftest import EVALUATE, ROOT
from conftest import run_script as run_any_script

from gp_torchrl.rl.policies import policy_from_entry

BEST = ROOT / "results" / "cartpole_gpdqn" / "seed0" / "best.json"
SCRIPT = EVALUATE


def load_script():
    spec = importlib.util.spec_from_file_location("evaluate_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (dataclasses look their module up there)
    spec.loader.exec_module(module)
    return module


evaluate = load_script()


def run_script(*args):
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    return run_any_script(SCRIPT, args, env=env)


def mean_of(stdout: str) -> float:
    match = re.search(r"episodes \(seed \d+\): mean (-?[0-9.]+)", stdout)
    assert match, stdout
    return float(match.group(1))


@pytest.mark.slow
def test_evaluate_committed_best_and_write_a_gif(tmp_path):
    gif = tmp_path / "cartpole.gif"  # (a missing folder is refused: test_guarantees.py)
    done = run_script(BEST, "episodes=3", "env=cartpole", f"video={gif}", "video_steps=20")
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    # that best.json balances the pole for the whole 500 steps (re-measured 500 +- 0 in the run)
    assert mean_of(done.stdout) == 500.0
    assert "3 episodes (seed 12345)" in done.stdout and "solved 3/3" in done.stdout
    assert gif.stat().st_size > 0
    frames = iio.imread(gif, index=None)
    assert frames.ndim == 4 and frames.shape[-1] == 3 and 2 <= frames.shape[0] <= 21
    assert frames.std() > 0  # not a blank picture
    assert "21 frames rendered, its first 20 steps" in done.stdout


@pytest.mark.slow
def test_a_box_policy_is_measured_and_rendered_with_clipped_actions(tmp_path, monkeypatch):
    # a committed MountainCarContinuous pick (Box(1) in [-1, 1]): its measure, and a GIF whose
    # every action the env takes is within the bounds
    best = ROOT / "results" / "mountaincar_continuous_treegp" / "seed0" / "best.json"
    taken = []
    real_step = evaluate.gym.Wrapper.step

    def step(self, action):
        taken.append(action)
        return real_step(self, action)

    monkeypatch.setattr(evaluate.gym.Wrapper, "step", step)
    gif = tmp_path / "mcc.gif"
    assert evaluate.main([str(best), "episodes=2", f"video={gif}", "video_steps=30"]) == 0
    assert gif.stat().st_size > 0 and len(taken) >= 30  # (the measure's steps, then the video's)
    assert all(a.shape == (1,) and -1.0 <= float(a[0]) <= 1.0 for a in taken)


def test_a_bool_policy_tree_and_the_primitives_field(capsys, tmp_path):
    # Tree GP style: one bool tree for CartPole's two actions (push right when the pole falls
    # right), its primitive set given by the entry's "primitives" field
    entry = {"env": "CartPole-v1", "algo": "treegp", "primitives": ["add", "gt"],
             "trees": ["gt(add(x2, x3), 0.0)"]}
    path = tmp_path / "pareto.json"
    path.write_text(json.dumps([entry, {**entry, "trees": ["gt(x0, 100.0)"]}]))
    assert evaluate.main([str(path), "episodes=2", "seed=3"]) == 0
    out = capsys.readouterr().out
    means = [float(m) for m in re.findall(r"\): mean (-?[0-9.]+)", out)]
    assert len(means) == 2 and means[0] > 100 > means[1]  # the second always pushes left
    assert "entry 0" in out and "entry 1" in out
    assert evaluate.main([str(path), "episodes=1", "index=1"]) == 0
    assert "entry 1" in capsys.readouterr().out


def test_policy_from_entry_writes_actions(tmp_path):
    import torch
    from tensordict import TensorDict

    actor = policy_from_entry(json.loads(BEST.read_text()), "CartPole-v1")
    td = actor(TensorDict({"observation": torch.zeros(1, 3, 4)}, batch_size=[1, 3]))
    assert td["action"].shape == (1, 3) and td["action"].dtype == torch.int64


BAD_ENTRY = {"env": "CartPole-v1", "algo": "gpdqn", "trees": ["x0", "x1"]}


def write(tmp_path, name, content):
    path = tmp_path / name
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


BAD_INPUT = {
    "missing file": (lambda d: [d / "nope.json"], "no such file"),
    "malformed JSON": (lambda d: [write(d, "a.json", '{"trees": [')], "malformed JSON"),
    "unknown token": (
        lambda d: [write(d, "a.json", {**BAD_ENTRY, "trees": ["foo(x0, x1)", "x1"]})],
        "unknown token 'foo'"),
    "primitive outside the set": (  # gpdqn's default set has no gt
        lambda d: [write(d, "a.json", {**BAD_ENTRY, "trees": ["gt(x0, x1)", "x1"]})],
        "unknown token 'gt'"),
    "eval bait": (
        lambda d: [write(d, "a.json", {**BAD_ENTRY, "trees": ["__import__('os')", "x1"]})],
        "unknown token '__import__'"),
    "input count mismatch": (
        lambda d: [write(d, "a.json", {**BAD_ENTRY, "trees": ["x5", "x1"]})],
        "reads input x5 .* CartPole-v1 has 4 observation features"),
    "output count mismatch": (lambda d: [BEST, "env=lunar"], "2 trees .* LunarLander-v3 has 4"),
    "unknown env": (lambda d: [BEST, "env=nowhere"], "unknown env 'nowhere'"),
    "unknown Gymnasium id": (lambda d: [BEST, "env=Nope-v9"], "unknown env 'Nope-v9'"),
    "continuous actions": (lambda d: [BEST, "env=Pendulum-v1"], "Pendulum-v1 .*action space"),
    "unknown argument": (lambda d: [BEST, "colour=red"], "unknown argument 'colour'"),
    "not key=value": (lambda d: [BEST, "episodes"], "expected key=value"),
    "bad episodes": (lambda d: [BEST, "episodes=zero"], "episodes must be an integer"),
    "no episodes": (lambda d: [BEST, "episodes=0"], "episodes must be >= 1"),
    "index out of range": (lambda d: [BEST, "index=1"], "index=1 .* holds 1 entry"),
    "bad video suffix": (lambda d: [BEST, "video=x.avi"], "video must end in .gif"),
    "no file": (lambda d: [], "usage"),
    "no env field": (lambda d: [write(d, "a.json", {"algo": "gpdqn", "trees": ["x0", "x1"]})],
                     "no 'env' field"),
    "not an entry": (lambda d: [write(d, "a.json", [1, 2])], "entry 0 is int"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_input_is_one_error_line_and_exit_2(case, tmp_path, capsys):
    make_args, message = BAD_INPUT[case]
    assert evaluate.main([str(a) for a in make_args(tmp_path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert re.search(message, lines[0]), lines[0]
    assert captured.out == ""


@pytest.mark.slow
def test_bad_input_from_the_command_line_has_no_traceback(tmp_path):
    done = run_script(write(tmp_path, "a.json", {**BAD_ENTRY, "trees": ["x9", "x1"]}))
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"error: {tmp_path / 'a.json'}: entry 0: the entry reads input x9 (at least 10 inputs) "
        f"but CartPole-v1 has 4 observation features (x0..x3)"
    ]
    assert done.stdout == ""
