"""Issue 37, security: nothing a results folder holds runs code or writes outside it, and a refused
command changes nothing. One table per mechanism, each row a probe from the issue:

* the one safe env resolution (``rl/spaces.resolve_env_id``): an id read from a saved file is
  registered already and never imported (``this:CartPole-v1`` would print the Zen of Python);
* the one way to open a run folder's files (``run/files.py``): links and names leaving the
  folder refused (``stats.csv``, ``run.lock``, the atomic writers' temporary files and targets,
  ``.hydra``, distill's dataset field);
* the one acceptance step (``run/experiment._run``, ``run/checkpoint.read_checkpoint``): a
  refused command leaves every byte of the folder as it was, ``.hydra/`` included; the
  checkpoint's hash and its algorithm's state file are checked before the algorithm is built;
* the teacher's files hashed like the checkpoint (``rl/teacher.py``), checkpoint versions.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

import pytest
from conftest import GPDQN_RUN, ROOT, assert_one_line_error, run_script, train

REPORT = ROOT / "scripts" / "report.py"
REPLAY = ROOT / "scripts" / "replay_results.py"
ZEN = "Beautiful is better than ugly"


def snapshot(folder: Path) -> dict[str, bytes | str]:
    """Every entry below ``folder``: a file's bytes, a link's target, a folder's mark."""
    found: dict[str, bytes | str] = {}
    for path in sorted(folder.rglob("*")):
        name = str(path.relative_to(folder))
        if path.is_symlink():
            found[name] = f"-> {os.readlink(path)}"
        elif path.is_dir():
            found[name] = "<dir>"
        else:
            found[name] = path.read_bytes()
    return found


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    """A finished tiny GP-DQN run (scripts/train.py), to be copied by each test."""
    run_dir = tmp_path_factory.mktemp("security") / "run"
    train(run_dir, GPDQN_RUN)
    return run_dir


def copy_run(finished: Path, tmp_path: Path) -> Path:
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir, symlinks=True)
    return run_dir


# --- 1. the one safe env resolution ---
RESOLVE = {  # (id, from_file, refusal text or None)
    "a module:Id from a file": ("this:CartPole-v1", True, "names a module to import"),
    "an unregistered id from a file": ("NoSuchEnv-v0", True, "not a registered"),
    "an empty id": ("", True, "non-empty"),
    "not a string": (5, True, "non-empty"),
    "a registered id from a file": ("CartPole-v1", True, None),
    "a module:Id on the command line": ("this:CartPole-v1", False, None),
}


@pytest.mark.parametrize("case", list(RESOLVE))
def test_an_env_id_from_a_file_is_registered_and_never_imported(case, capsys):
    from gp_torchrl.rl.spaces import SpaceError, resolve_env_id

    env_id, from_file, refusal = RESOLVE[case]
    imported = "this" in sys.modules
    if refusal is None:
        assert resolve_env_id(env_id, from_file=from_file) == env_id
    else:
        with pytest.raises(SpaceError, match=refusal) as error:
            resolve_env_id(env_id, from_file=from_file)
        assert "\n" not in str(error.value)
    assert ("this" in sys.modules) == imported  # (resolving never imports)
    assert ZEN not in capsys.readouterr().out


@pytest.mark.parametrize("loader", ["policy_from_entry", "probe_env", "formula_latex"])
def test_the_loaders_refuse_a_module_id_from_a_file_without_importing_it(loader, capsys):
    from gp_torchrl.rl.env_config import probe_env
    from gp_torchrl.rl.policies import policy_from_entry
    from gp_torchrl.run.config import ConfigError
    from gp_torchrl.run.reporting import formula_latex

    entry = {"env": "this:CartPole-v1", "algo": "gpdqn", "trees": ["x0", "x1"]}
    if loader == "policy_from_entry":
        with pytest.raises(ValueError, match="module to import"):
            policy_from_entry(entry, entry["env"])
    elif loader == "probe_env":
        with pytest.raises(ConfigError, match="module to import"):
            probe_env(entry["env"], from_file=True)
    else:  # (the report infers the sizes from the entry instead)
        assert len(formula_latex(entry, entry["env"])) == 2
    assert "this" not in sys.modules or ZEN not in capsys.readouterr().out
    assert ZEN not in capsys.readouterr().out


def _set_env_id(run_dir: Path, env_id: str) -> None:
    config = run_dir / ".hydra" / "config.yaml"
    text = config.read_text()
    assert "id: CartPole-v1" in text
    config.write_text(text.replace("id: CartPole-v1", f"id: {env_id}"))


@pytest.mark.slow
@pytest.mark.parametrize("script", ["report", "replay_results"])
def test_a_module_id_in_a_saved_config_runs_no_code(script, finished, tmp_path):
    run_dir = copy_run(finished, tmp_path)
    _set_env_id(run_dir, "this:CartPole-v1")
    if script == "report":
        done = run_script(REPORT, [tmp_path, "--out", tmp_path / "report"], timeout=300)
        assert done.returncode == 0, done.stderr[-3000:]  # (the sizes inferred from the entry)
    else:
        done = run_script(REPLAY, [run_dir], timeout=300)
        assert_one_line_error(done, "module to import")
    assert ZEN not in done.stdout and ZEN not in done.stderr


# --- 2. the one way to open a run folder's files ---
@pytest.mark.parametrize("name", ["", ".", "..", "../x", "/etc/passwd", "a/b", "a\\b", "a\0b", 5,
                                  None])
def test_a_name_a_file_gives_must_stay_inside_the_folder(name, tmp_path):
    from gp_torchrl.run.files import UnsafePath, folder_file

    with pytest.raises(UnsafePath) as error:
        folder_file(tmp_path, name)
    assert "\n" not in str(error.value)
    assert folder_file(tmp_path, "dagger-3.pt") == tmp_path / "dagger-3.pt"


WRITERS = {  # how each writer of run/files.py meets a link: at the target, at its temporary file
    "atomic_write_bytes target": ("checkpoint.json", "checkpoint.json"),
    "atomic_write_bytes temporary file": ("checkpoint.json", ".checkpoint.json.tmp"),
    "save_individuals target": ("best.json", "best.json"),
    "open_text w": ("stats.csv", "stats.csv"),
    "open_text a": ("stats.csv", "stats.csv"),
    "open_fd O_CREAT (run.lock)": ("run.lock", "run.lock"),
}


@pytest.mark.parametrize("case", list(WRITERS))
def test_no_writer_follows_a_link_out_of_the_run_folder(case, tmp_path):
    from gp_torchrl.run import files

    folder, outside = tmp_path / "run", tmp_path / "outside.txt"
    folder.mkdir()
    outside.write_text("precious\n")
    target, link = WRITERS[case]
    (folder / link).symlink_to(outside)
    path = folder / target
    if case.startswith("atomic_write_bytes target"):
        with pytest.raises(files.UnsafePath):
            files.atomic_write_bytes(path, b"{}")
    elif case.startswith("atomic_write_bytes"):  # (the stale temporary link is removed)
        files.atomic_write_bytes(path, b"{}")
        assert path.read_bytes() == b"{}" and not path.is_symlink()
    elif case.startswith("save_individuals"):
        with pytest.raises(files.UnsafePath):
            files.save_individuals(path, {"trees": []})
    elif case.startswith("open_text"):
        with pytest.raises(files.UnsafePath):
            files.open_text(path, case[-1])
    else:
        with pytest.raises(files.UnsafePath):
            files.open_fd(path, os.O_RDWR | os.O_CREAT)
    assert outside.read_text() == "precious\n"
    assert not list(folder.glob(".*.tmp"))


LINKS = {  # a finished run's folder with one of its files replaced by a link to a file outside
    "stats.csv": "stats.csv",
    "run.lock": "run.lock",
    "checkpoint.json": "checkpoint.json",
    ".hydra": ".hydra",
    "best.json": "best.json",
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(LINKS))
def test_a_linked_file_in_a_run_folder_is_refused_and_nothing_changes(case, finished, tmp_path):
    run_dir = copy_run(finished, tmp_path)
    outside = tmp_path / "outside"
    name = LINKS[case]
    if (run_dir / name).is_dir():
        shutil.move(run_dir / name, outside)
    elif (run_dir / name).exists():
        shutil.move(run_dir / name, outside)
    else:
        outside.write_text("12345\n")
    (run_dir / name).symlink_to(outside)
    before, before_outside = snapshot(run_dir), snapshot(tmp_path)
    # a larger budget: the run would go on and write every file
    done = train(run_dir, [*GPDQN_RUN, "evolution.generations=14"], ok=False)
    assert_one_line_error(done, "symbolic link", name)
    assert snapshot(run_dir) == before
    assert snapshot(tmp_path) == before_outside


@pytest.mark.slow
def test_env_name_cannot_put_the_run_folder_outside_outputs(tmp_path):
    work = tmp_path / "a" / "b" / "c"
    work.mkdir(parents=True)
    for name in ("../../../escaped", ""):
        done = run_script(ROOT / "scripts" / "train.py", [*GPDQN_RUN, f"env.name={name}"],
                          cwd=work)
        assert_one_line_error(done, "env.name")
        assert snapshot(tmp_path) == {"a": "<dir>", "a/b": "<dir>", "a/b/c": "<dir>"}, name


def test_the_overrides_folder_stays_inside_and_fits_a_file_name():
    from gp_torchrl.run.hydra_conf import inside

    assert inside("/a/../b/./c") == "a/_/b/_/c"
    # a command line of many overrides: each part at most 200 bytes, the same for the same
    # overrides (the command resumes), different for different ones
    long = ",".join(f"teacher.key{i}={i}" for i in range(40))
    made = inside(f"{long}/x")
    assert all(len(part.encode()) <= 200 for part in made.split("/"))
    assert made == inside(f"{long}/x") != inside(f"{long}1/x")
    assert made.endswith("/x") and made.startswith("teacher.key0=0,")


DATASETS = {  # distill's algorithm.dataset field in a checkpoint, re-hashed
    "absolute": "/etc/passwd",
    "parent": "../dagger-0.pt",
    "separator": "sub/dagger-0.pt",
    "not a string": 7,
}


@pytest.mark.parametrize("case", list(DATASETS))
def test_a_checkpoint_cannot_name_a_file_outside_the_folder(case, tmp_path):
    from gp_torchrl.algorithms.distill import Distill
    from gp_torchrl.run.checkpoint import CheckpointError, check_state_files

    state = {"dataset": DATASETS[case], "sha256": hashlib.sha256(b"").hexdigest()}
    with pytest.raises(CheckpointError, match="algorithm.dataset"):
        check_state_files({"algorithm": state}, tmp_path)
    with pytest.raises(ValueError, match="plain file name"):  # (distill's own check too)
        Distill.restore_state(None, state, tmp_path)


def test_a_linked_or_changed_dataset_file_is_refused(tmp_path):
    from gp_torchrl.run.checkpoint import CheckpointError, check_state_files

    (tmp_path / "data.pt").write_bytes(b"abc")
    state = {"dataset": "dagger-1.pt", "sha256": hashlib.sha256(b"abc").hexdigest()}
    (tmp_path / "dagger-1.pt").symlink_to(tmp_path / "data.pt")
    with pytest.raises(CheckpointError, match="symbolic link"):
        check_state_files({"algorithm": state}, tmp_path)
    (tmp_path / "dagger-1.pt").unlink()
    (tmp_path / "dagger-1.pt").write_bytes(b"abd")
    with pytest.raises(CheckpointError, match="sha256"):
        check_state_files({"algorithm": state}, tmp_path)
    (tmp_path / "dagger-1.pt").write_bytes(b"abc")
    check_state_files({"algorithm": state}, tmp_path)


# --- 3. the one acceptance step: a refused command changes nothing ---
def _rehash(path: Path, change) -> None:
    from gp_torchrl.run.checkpoint import content_hash

    data = json.loads(path.read_text())
    change(data)
    data["sha256"] = content_hash(data)
    path.write_text(json.dumps(data))


REFUSED = {  # (how the folder is changed first, the overrides, the refusal's text)
    "another config": (None, ["algo.dqn.gamma=0.9"], "another config"),
    "another population size": (None, ["evolution.mu=6"], "population must have 6"),
    "a flipped checkpoint digit": ("flip", [], "does not match its hash"),
    "a checkpoint downgraded to version 1": ("downgrade", [], "version 2 field"),
    "a checkpoint past the budget": (None, ["evolution.generations=3"], "past this config"),
    "a bad stats.csv on resume": ("stats", ["evolution.generations=14"], "stats file"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(REFUSED))
def test_a_refused_command_leaves_every_byte_of_the_folder_as_it_was(case, finished, tmp_path):
    run_dir = copy_run(finished, tmp_path)
    change, overrides, needle = REFUSED[case]
    checkpoint = run_dir / "checkpoint.json"
    if change == "flip":
        text = checkpoint.read_text()
        index = text.index('"generation": ') + len('"generation": ')
        checkpoint.write_text(text[:index] + "1" + text[index:])
    elif change == "downgrade":
        data = json.loads(checkpoint.read_text())
        data["version"] = 1
        checkpoint.write_text(json.dumps(data))
    elif change == "stats":
        (run_dir / "stats.csv").write_bytes(b"\xff\xfe garbage")
    before = snapshot(run_dir)
    done = train(run_dir, [*GPDQN_RUN, *overrides], ok=False)
    assert_one_line_error(done, needle)
    assert snapshot(run_dir) == before  # .hydra/config.yaml and overrides.yaml included
    if not overrides:
        return
    # report.py and replay_results.py still read the run as it was
    replay = run_script(REPLAY, [run_dir], timeout=300)
    if change is None:
        assert replay.returncode == 0 and "1 of 1" in replay.stdout, replay.stdout


@pytest.mark.slow
def test_an_accepted_command_writes_its_record(finished, tmp_path):
    run_dir = copy_run(finished, tmp_path)
    done = train(run_dir, [*GPDQN_RUN, "final_eval_episodes=4"])
    assert done.returncode == 0
    assert "final_eval_episodes: 4" in (run_dir / ".hydra" / "config.yaml").read_text()
    assert "final_eval_episodes=4" in (run_dir / ".hydra" / "overrides.yaml").read_text()
    assert (run_dir / ".hydra" / "hydra.yaml").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("case", ["a flipped digit", "a changed state file"])
def test_the_checkpoint_is_checked_before_the_algorithm_is_built(case, finished, tmp_path,
                                                                  monkeypatch):
    """A checkpoint with a bad hash, or whose algorithm state file differs from its hash, is
    refused before ``ALGORITHMS[name](cfg, ctx)`` runs (and so before distill's
    ``prepare`` trains or saves its teacher): nothing of the folder is written."""
    from conftest import compose_cfg

    from gp_torchrl.run import experiment

    run_dir = copy_run(finished, tmp_path)
    path = run_dir / "checkpoint.json"
    if case == "a flipped digit":
        text = path.read_text()
        index = text.index('"generation": ') + len('"generation": ')
        path.write_text(text[:index] + "1" + text[index:])
    else:
        (run_dir / "state.pt").write_bytes(b"changed")
        _rehash(path, lambda data: data.update(
            algorithm={"dataset": "state.pt", "sha256": hashlib.sha256(b"old").hexdigest()}))
    built = []
    real = experiment.ALGORITHMS["gpdqn"]
    monkeypatch.setitem(experiment.ALGORITHMS, "gpdqn",
                        type("Recorded", (real,), {"__init__": lambda self, *a: built.append(a)}))
    before = snapshot(run_dir)
    with pytest.raises(experiment.ConfigError, match="not a readable checkpoint"):
        experiment.run(compose_cfg(GPDQN_RUN), run_dir)
    assert not built and snapshot(run_dir) == before


# --- 4. teachers hashed like the checkpoint ---
def _saved_teacher(tmp_path: Path) -> Path:
    from gp_torchrl.rl.teacher import Teacher, TeacherSpec, make_network, save_teacher

    spec = TeacherSpec(kind="dqn", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[8],
                       activation="tanh", frames=1000, episodes=10, return_mean=200.0,
                       return_std=1.0, final_episodes=10)
    save_teacher(tmp_path, Teacher(make_network(spec), spec))
    return tmp_path


TEACHER_EDITS = {  # (a change to a saved teacher.json, the refusal's text)
    "an empty weights_sha256": ({"weights_sha256": ""}, "weights_sha256"),
    "an edited return_mean": ({"return_mean": 500.0}, "does not match its sha256"),
    "edited frames": ({"frames": 1}, "does not match its sha256"),
    "a version 2 file edited to version 1": ({"version": 1}, "version 1 but not version 1"),
    "version 1 without the hash but a Box field": ({"version": 1, "sha256": None, "box": False},
                                                   "version 1 but not version 1"),
    "no hash": ({"sha256": None}, "does not match its sha256"),
}


@pytest.mark.parametrize("case", list(TEACHER_EDITS))
def test_an_edited_teacher_is_refused_in_one_line(case, tmp_path):
    from gp_torchrl.rl.teacher import TeacherError, load_teacher

    folder = _saved_teacher(tmp_path)
    raw = json.loads((folder / "teacher.json").read_text())
    assert raw["version"] == 2 and len(raw["sha256"]) == 64 and len(raw["weights_sha256"]) == 64
    change, needle = TEACHER_EDITS[case]
    for key, value in change.items():
        if value is None:
            raw.pop(key)
        else:
            raw[key] = value
    (folder / "teacher.json").write_text(json.dumps(raw))
    with pytest.raises(TeacherError, match=needle) as error:
        load_teacher(folder)
    assert "\n" not in str(error.value)


def test_flipped_weights_are_refused_and_an_intact_teacher_loads(tmp_path):
    from gp_torchrl.rl.teacher import TeacherError, load_teacher

    folder = _saved_teacher(tmp_path)
    assert load_teacher(folder).spec.return_mean == 200.0
    data = bytearray((folder / "teacher.pt").read_bytes())
    data[len(data) // 2] ^= 1
    (folder / "teacher.pt").write_bytes(bytes(data))
    with pytest.raises(TeacherError, match="sha256 differs"):
        load_teacher(folder)


def test_the_committed_version_1_teachers_still_load():
    from gp_torchrl.rl.teacher import load_teacher

    # the result rows' teachers, and two from before the hash that left results/ with their rows
    # (tests/data/teachers/: the shared LunarLander and MountainCar teachers)
    folders = sorted([*(ROOT / "results").glob("*_distill/*/teacher.json"),
                      *(ROOT / "tests" / "data" / "teachers").glob("*/teacher.json")])
    versions = {path: json.loads(path.read_text())["version"] for path in folders}
    # the teachers committed before the hash (version 1) and since (version 2) all load
    assert 1 in versions.values() and set(versions.values()) <= {1, 2}
    for path in folders:
        load_teacher(path)


def test_a_teacher_file_reached_through_a_link_is_refused(tmp_path):
    from gp_torchrl.rl.teacher import TeacherError, load_teacher

    folder = _saved_teacher(tmp_path / "real")
    linked = tmp_path / "linked"
    linked.mkdir()
    shutil.copy(folder / "teacher.json", linked)
    (linked / "teacher.pt").symlink_to(folder / "teacher.pt")
    with pytest.raises(TeacherError, match="symbolic link"):
        load_teacher(linked)
