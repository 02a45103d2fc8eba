"""scripts/replay_results.py: committed best.json files re-measured on their own final episodes
give exactly their saved figures, and a file whose figures were changed does not."""

import importlib.util
import json
import shutil

import pytest
from conftest import ROOT, run_script

SCRIPT = ROOT / "scripts" / "replay_results.py"
# one tree individual (GP-DQN, CartPole) and one register program (Linear GP, MountainCar, after
# the final validation)
REPLAYED = ["results/cartpole_gpdqn/seed0", "results/mountaincar_lineargp/seed0"]


def load_script():
    spec = importlib.util.spec_from_file_location("replay_results_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_committed_results_replay_and_a_changed_one_does_not(tmp_path):
    changed = tmp_path / "changed"
    shutil.copytree(ROOT / REPLAYED[0], changed)
    best = json.loads((changed / "best.json").read_text())
    best["return_std"] += 1e-9  # the last digits count
    (changed / "best.json").write_text(json.dumps(best))
    done = run_script(SCRIPT, [*REPLAYED, changed], timeout=600)
    assert done.returncode == 1, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert [line.split(": ")[1].split()[0] for line in lines[:3]] == ["ok", "ok", "MISMATCH"]
    assert lines[0].startswith(f"{REPLAYED[0]}/best.json: ok 493.7600 +- 34.8563 over 100")
    assert lines[-1].startswith("2 of 3 best.json replay")


def test_bad_input_is_one_line_before_any_episode(tmp_path, capsys):
    script = load_script()
    assert script.main([str(tmp_path / "nothing")]) == 2
    assert capsys.readouterr().err.startswith(f"error: {tmp_path / 'nothing'}: no such file")
    assert script.main([str(tmp_path)]) == 2
    assert "no best.json under" in capsys.readouterr().err
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "best.json").write_text('{"env": "CartPole-v1", "trees": ["x0", "x1"]}')
    assert script.main([str(tmp_path)]) == 2  # no .hydra/config.yaml beside it
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no .hydra/config.yaml beside it" in err
