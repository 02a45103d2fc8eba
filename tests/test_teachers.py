"""The teachers of algo=distill (gp_torchrl.rl.teacher, gp_torchrl.rl.teacher_train,
scripts/train_teacher.py): Box teachers (PPO, SAC) and their spec, the progress callback,
checkpoints that resume a stopped training to the same teacher, the script's checks.

The trainings here are tiny (a few hundred frames): the plumbing is under test, not the return.
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from pathlib import Path

import pytest
import torch
from conftest import ROOT, ScriptProcess, assert_one_line_error, run_script
from omegaconf import OmegaConf
from torchrl.modules import TanhNormal

import gp_torchrl.rl.teacher_train as teacher_train
from gp_torchrl.rl.teacher import (
    Teacher,
    TeacherError,
    TeacherSpec,
    env_spaces,
    load_teacher,
    make_network,
    save_teacher,
    spec_json,
)
from gp_torchrl.rl.teacher_train import (
    ATTEMPT_STRIDE,
    ATTEMPTS_JSON,
    read_attempts,
    train_teacher,
    train_to_target,
)
from gp_torchrl.run.config import ConfigError

SCRIPT = ROOT / "scripts" / "train_teacher.py"
ENVS = {"dqn": ("CartPole-v1", 60), "ppo": ("CartPole-v1", 60), "sac": ("Pendulum-v1", 50),
        "ppo_box": ("Pendulum-v1", 50)}
# a few hundred frames, a measure (and a checkpoint) every 2 collector batches
TINY = {
    "dqn": {"envs": 2, "steps": 10, "max_frames": 200, "eval_every": 2, "eval_episodes": 2,
            "final_episodes": 3, "learning_starts": 20, "batch_size": 16, "hidden": [16],
            "buffer_size": 500, "target_interval": 5, "eps_frames": 100},
    "ppo": {"envs": 2, "steps": 16, "max_frames": 192, "eval_every": 2, "eval_episodes": 2,
            "final_episodes": 3, "minibatch": 16, "epochs": 1, "hidden": [16]},
    "sac": {"envs": 2, "steps": 10, "max_frames": 200, "eval_every": 2, "eval_episodes": 2,
            "final_episodes": 3, "learning_starts": 40, "batch_size": 16, "hidden": [16],
            "buffer_size": 500, "updates": 2, "ou_sigma": 0.5, "ou_frames": 100},
}
TINY["ppo_box"] = TINY["ppo"]


def tiny(kind: str, **more):
    base = "ppo" if kind == "ppo_box" else kind
    from conftest import compose_cfg

    settings = compose_cfg(["algo=distill", f"teacher={base}"]).teacher  # (the schema's base)
    settings = OmegaConf.create(OmegaConf.to_container(settings))  # (not struct: bad keys too)
    return OmegaConf.merge(settings, TINY[kind], more)


def train(kind: str, *, settings=None, **kwargs) -> Teacher:
    env_id, steps = ENVS[kind]
    spaces = env_spaces(env_id)
    torch.manual_seed(0)
    return train_teacher(tiny(kind) if settings is None else settings, env_id, steps,
                         spaces.n_inputs, spaces.n_actions, 7, **kwargs)


def box_spec(kind: str = "sac") -> TeacherSpec:
    return TeacherSpec(kind=kind, env_id="Pendulum-v1", n_inputs=3, n_actions=1, hidden=[8],
                       activation="relu", box=True, action_low=[-2.0], action_high=[2.0])


# --- Box teachers ---------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["sac", "ppo"])
def test_a_box_teachers_action_is_the_clipped_tanh_of_its_mean_and_round_trips(kind, tmp_path):
    torch.manual_seed(0)
    spec = box_spec(kind)
    teacher = Teacher(make_network(spec), spec)
    with torch.no_grad():  # its last layer scaled up: some actions saturate at the bounds
        teacher.network.body[-1].weight.mul_(30.0)
    obs = torch.randn(500, 3)
    action = teacher.action(obs)
    assert action.shape == (500, 1) and torch.equal(action, teacher.outputs(obs))
    assert action.min() >= -2.0 and action.max() <= 2.0
    assert (action.abs() > 1.999).any() and (action.abs() < 1.5).any()
    with torch.no_grad():
        loc, scale = teacher.network.distribution_params(obs)
        expected = TanhNormal(loc, scale, low=-2.0, high=2.0).deterministic_sample
    torch.testing.assert_close(action, expected.clamp(-2.0, 2.0))
    policy = teacher.policy()
    from tensordict import TensorDict

    td = policy(TensorDict({"observation": obs}, batch_size=[500]))
    assert torch.equal(td["action"], action)
    save_teacher(tmp_path, teacher)
    loaded = load_teacher(tmp_path, env_id="Pendulum-v1", n_inputs=3, n_actions=1)
    assert loaded.spec == teacher.spec and loaded.spec.box
    assert torch.equal(loaded.action(obs), action)
    if kind == "sac":
        a = torch.rand(500, 1) * 4 - 2
        both = torch.cat([obs, a], -1)
        with torch.no_grad():
            q = torch.minimum(teacher.network.critics[0](both), teacher.network.critics[1](both))
        assert torch.equal(loaded.q_value(obs, a), q[:, 0])
        assert not torch.equal(teacher.network.critics[0](both), teacher.network.critics[1](both))
    else:
        with pytest.raises(TeacherError, match="no Q-values"):
            loaded.q_value(obs, action)


@pytest.mark.parametrize(("field", "value", "needle"), [
    ("box", "yes", "box"),
    ("action_low", [-2.0, -2.0], "action_low"),
    ("action_low", [2.0], "action_low"),
    ("action_high", [float("nan")], "not JSON"),  # (NaN is not JSON)
    ("action_high", None, "action_low"),
    ("kind", "a2c", "kind"),
    ("hidden", 8, "sizes"),
])
def test_bad_box_fields_are_refused_in_one_line(field, value, needle, tmp_path):
    spec = box_spec()
    save_teacher(tmp_path, Teacher(make_network(spec), spec))
    raw = json.loads((tmp_path / "teacher.json").read_text())
    raw[field] = value
    text = json.dumps(raw).replace("NaN", "nan")
    (tmp_path / "teacher.json").write_text(text)
    with pytest.raises(TeacherError, match=needle) as error:
        load_teacher(tmp_path)
    assert "\n" not in str(error.value)


def test_a_sac_teacher_needs_a_box_and_a_discrete_teacher_has_no_bounds(tmp_path):
    spec = TeacherSpec(kind="dqn", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[8],
                       activation="relu")
    save_teacher(tmp_path, Teacher(make_network(spec), spec))
    raw = json.loads((tmp_path / "teacher.json").read_text())
    assert "box" not in raw  # (a Discrete teacher's JSON is as it was before Box teachers)
    for change, needle in (({"kind": "sac"}, "needs a Box"),
                           ({"action_low": [0.0], "action_high": [1.0]}, "action_low")):
        (tmp_path / "teacher.json").write_text(json.dumps({**raw, **change}))
        with pytest.raises(TeacherError, match=needle):
            load_teacher(tmp_path)


def test_every_saved_teacher_under_results_loads_unchanged():
    """Every result row's own teacher, and the shared teachers of the rows they replaced
    (tests/data/teachers/), load and write back their teacher.json byte for byte."""
    folders = sorted([path.parent for path in (ROOT / "results").glob("*_distill/*/teacher.json")]
                     + list((ROOT / "tests" / "data" / "teachers").glob("*")))
    assert len(folders) > 2, "no saved teachers under results/"
    kinds = set()
    for folder in folders:
        text = (folder / "teacher.json").read_bytes()
        teacher = load_teacher(folder)
        kinds.add((teacher.spec.kind, teacher.spec.box))
        assert spec_json(teacher.spec) == text, folder  # (read and written as they were)
        obs = torch.zeros(2, teacher.spec.n_inputs)
        if not teacher.spec.box:
            assert teacher.outputs(obs).shape == (2, teacher.spec.n_actions)
        assert teacher.action(obs).shape[0] == 2
    assert {("dqn", False), ("ppo", False), ("ppo", True), ("sac", True)} <= kinds


def test_a_teacher_loads_from_its_folder_its_json_or_its_weights_file():
    """``teacher.path`` may name the folder, its teacher.json or its teacher.pt: the same
    teacher (a path to the weights is not read as a spec)."""
    folder = ROOT / "results" / "cartpole_distill" / "seed0"
    obs = torch.linspace(-0.1, 0.1, 12).reshape(3, 4)
    want = load_teacher(folder).outputs(obs)
    for path in (folder / "teacher.json", folder / "teacher.pt"):
        assert torch.equal(load_teacher(path).outputs(obs), want), path


@pytest.mark.parametrize("kind", ["sac", "ppo_box"])
def test_a_box_teacher_trains_on_pendulum_deterministically(kind, tmp_path):
    teacher = train(kind)
    spec = teacher.spec
    assert spec.box and spec.action_low == [-2.0] and spec.action_high == [2.0]
    assert spec.kind == kind.split("_")[0] and spec.final_episodes == 3
    # the training's frames (sac 10 batches of 20, ppo 6 of 32), a measure of 2 episodes
    # every 2 batches and the final 3 episodes, 50 steps each (Pendulum never ends sooner)
    assert spec.frames == (200 + (5 * 2 + 3) * 50 if kind == "sac" else 192 + (3 * 2 + 3) * 50)
    assert spec.return_mean is not None and spec.return_mean < 0
    save_teacher(tmp_path, teacher)
    loaded = load_teacher(tmp_path, env_id="Pendulum-v1", n_inputs=3, n_actions=1)
    obs = torch.randn(64, 3)
    assert torch.equal(loaded.action(obs), teacher.action(obs))
    if kind == "sac":  # its trained critics were saved (they moved from their init)
        q = loaded.q_value(obs, teacher.action(obs))
        assert q.shape == (64,) and torch.isfinite(q).all()
        again = train(kind, settings=tiny(kind, learning_starts=10_000))  # (no update at all)
        assert not torch.equal(again.q_value(obs, teacher.action(obs)), q)
    again = train(kind)
    assert torch.equal(again.action(obs), teacher.action(obs))


def test_measure_counts_whole_episodes_of_a_box_env():
    run = teacher_train.TeacherRun("MountainCarContinuous-v0", 30, seed=3, box=True)
    spec = box_spec()
    spec.env_id, spec.n_inputs = "MountainCarContinuous-v0", 2
    spec.action_low, spec.action_high = [-1.0], [1.0]
    torch.manual_seed(0)
    network = make_network(spec)
    returns = run.measure(network, 70)  # two rounds of lanes (50 and 20)
    assert returns.shape == (70,) and run.episodes == 70 and run.frames == 70 * 30
    again = teacher_train.TeacherRun("MountainCarContinuous-v0", 30, seed=3, box=True)
    assert (again.measure(network, 70) == returns).all()
    assert not (run.measure(network, 70) == returns).all()  # (the next seeds: other starts)


# --- progress -------------------------------------------------------------------------------------
def test_the_progress_callback_gets_frames_and_returns():
    seen = []
    teacher = train("dqn", progress=seen.append)
    assert [p.frames for p in seen] == [40, 80, 120, 160, 200]
    assert all(p.max_frames == 200 and len(p.returns) == 2 for p in seen)
    assert all(p.last_return == pytest.approx(sum(p.returns) / 2) for p in seen)
    best = [max(q.last_return for q in seen[: i + 1]) for i in range(len(seen))]
    assert [p.best_return for p in seen] == best
    # CartPole pays 1 a step: the frames are the training's, the measures' and the final's
    measured = sum(sum(p.returns) for p in seen) + teacher.spec.return_mean * 3
    assert teacher.spec.frames == 200 + measured


def test_the_progress_bar_counts_the_training_frames(capsys):
    train("ppo", progress=True)
    err = capsys.readouterr().err
    assert "192/192" in err and "best=" in err


# --- checkpoints ----------------------------------------------------------------------------------
class Stop(Exception):
    pass


def stopped_after(monkeypatch, saves: int):
    """Training stops (raises) right after its ``saves``-th checkpoint is written."""
    real = teacher_train.CheckpointStore.save
    count = {"n": 0}

    def save(self, *args):
        real(self, *args)
        count["n"] += 1
        if count["n"] == saves:
            raise Stop

    monkeypatch.setattr(teacher_train.CheckpointStore, "save", save)
    return lambda: monkeypatch.setattr(teacher_train.CheckpointStore, "save", real)


def files(teacher: Teacher, folder: Path) -> tuple[bytes, dict]:
    save_teacher(folder, teacher)
    spec = json.loads((folder / "teacher.json").read_text())
    spec.pop("wall_s")
    spec.pop("sha256")  # (its content hash covers wall_s)
    return (folder / "teacher.pt").read_bytes(), spec


@pytest.mark.parametrize("kind", ["dqn", "ppo", "sac"])
def test_a_stopped_training_resumes_to_the_same_teacher(kind, tmp_path, monkeypatch):
    reference = files(train(kind), tmp_path / "reference")  # (no checkpoints at all)
    restore = stopped_after(monkeypatch, 2)
    with pytest.raises(Stop):
        train(kind, checkpoint_dir=tmp_path / "ckpt")
    restore()
    meta = json.loads((tmp_path / "ckpt" / "teacher-checkpoint.json").read_text())
    assert meta["batches"] == 4 and len(list((tmp_path / "ckpt").glob("*.pt"))) == 1
    # resumed twice more: stopped again after one more checkpoint, then to the end
    restore = stopped_after(monkeypatch, 1)
    with pytest.raises(Stop):
        train(kind, checkpoint_dir=tmp_path / "ckpt")
    restore()
    resumed = files(train(kind, checkpoint_dir=tmp_path / "ckpt"), tmp_path / "resumed")
    assert resumed[0] == reference[0]
    assert resumed[1] == reference[1]
    # a finished training's checkpoint resumes to the same teacher too
    assert files(train(kind, checkpoint_dir=tmp_path / "ckpt"), tmp_path / "again") == reference


# --- teacher.attempts: trainings from other seeds until one reaches the target -------------------
def attempts(settings, **kwargs):
    env_id, steps = ENVS["dqn"]
    spaces = env_spaces(env_id)
    torch.manual_seed(0)
    return train_to_target(settings, env_id, steps, spaces.n_inputs, spaces.n_actions, 7,
                           **kwargs)


def test_one_attempt_is_the_teacher_of_train_teacher_and_writes_no_record(tmp_path):
    teacher, failed = attempts(tiny("dqn", attempts=1, target_return=1e9),
                               checkpoint_dir=tmp_path / "one")
    assert failed == [] and not (tmp_path / "one" / ATTEMPTS_JSON).exists()
    # (and teacher.json's config does not hold the key: a teacher of one attempt is the same file)
    alone = train("dqn", settings=tiny("dqn", target_return=1e9))
    assert files(teacher, tmp_path / "a") == files(alone, tmp_path / "b")
    assert "attempts" not in teacher.spec.config


@pytest.mark.slow  # (trains teachers: 5-15 s)
def test_a_teacher_below_target_is_trained_again_from_other_seeds(tmp_path):
    settings = tiny("dqn", attempts=3, target_return=1e9)  # (never reached: 3 trainings)
    teacher, failed = attempts(settings, checkpoint_dir=tmp_path / "run")
    assert [r["seed"] for r in failed] == [7, 7 + ATTEMPT_STRIDE]
    first = train("dqn", settings=tiny("dqn", target_return=1e9))  # attempt 0: train_teacher's
    assert failed[0]["return_mean"] == first.spec.return_mean
    assert failed[0]["frames"] == first.spec.frames and failed[0]["episodes"] == first.spec.episodes
    # attempt 2: the env seeds of seed + 2 strides, torch's generator seeded from them
    env_id, steps = ENVS["dqn"]
    spaces = env_spaces(env_id)
    torch.manual_seed(7 + 2 * ATTEMPT_STRIDE)
    third = train_teacher(tiny("dqn", target_return=1e9), env_id, steps, spaces.n_inputs,
                          spaces.n_actions, 7 + 2 * ATTEMPT_STRIDE)
    assert files(teacher, tmp_path / "a") == files(third, tmp_path / "b")
    assert read_attempts(tmp_path / "run") == failed
    # a target that the first attempt reaches: no more trainings
    teacher, failed = attempts(tiny("dqn", attempts=3, target_return=-1e9))
    assert failed == [] and files(teacher, tmp_path / "c")[0] == files(first, tmp_path / "d")[0]


@pytest.mark.slow  # (trains teachers: 5-15 s)
def test_a_run_stopped_in_its_second_attempt_resumes_to_the_same_teacher(tmp_path, monkeypatch):
    settings = tiny("dqn", attempts=2, target_return=1e9)
    reference, ref_failed = attempts(settings)  # (no folder: no checkpoints, no record)
    restore = stopped_after(monkeypatch, 5 + 2)  # 5 checkpoints an attempt: 2 into the second
    with pytest.raises(Stop):
        attempts(settings, checkpoint_dir=tmp_path / "run")
    restore()
    assert len(read_attempts(tmp_path / "run")) == 1
    resumed, failed = attempts(settings, checkpoint_dir=tmp_path / "run")
    assert files(resumed, tmp_path / "a") == files(reference, tmp_path / "b")
    drop = lambda records: [{k: v for k, v in r.items() if k != "wall_s"} for r in records]  # noqa: E731
    assert drop(failed) == drop(ref_failed)
    # a record of as many attempts as allowed: refused, nothing trained
    with pytest.raises(TeacherError, match="records 1 attempts, teacher.attempts=1"):
        attempts(tiny("dqn", attempts=1, target_return=1e9), checkpoint_dir=tmp_path / "run")


@pytest.mark.parametrize("text", [
    "not json", "{}", "[1]", '[{"seed": 7}]', "[" + ",".join(['{"seed": 1, "return_mean": 1, '
                                                           '"frames": 1, "episodes": 1, '
                                                           '"wall_s": 1}'] * 4) + "]",
    '[{"seed": -1, "return_mean": 1, "frames": 1, "episodes": 1, "wall_s": 1}]',
    '[{"seed": 1, "return_mean": NaN, "frames": 1, "episodes": 1, "wall_s": 1}]',
    '[{"seed": 1, "return_mean": 1, "frames": true, "episodes": 1, "wall_s": 1}]',
])
def test_a_damaged_attempts_record_is_refused_in_one_line(text, tmp_path):
    (tmp_path / ATTEMPTS_JSON).write_text(text)
    with pytest.raises(TeacherError, match="not a teacher attempts record") as error:
        read_attempts(tmp_path)
    assert "\n" not in str(error.value)


def test_attempts_are_bounded_by_the_teachers_share_of_seeds():
    from gp_torchrl.rl.env_config import SEED_CALLS

    assert 4 * ATTEMPT_STRIDE <= SEED_CALLS // 2
    with pytest.raises(ConfigError, match="attempts"):
        teacher_train.teacher_settings(OmegaConf.to_container(tiny("dqn", attempts=5)))


# --- env.workers: the training lanes in a TorchRL ParallelEnv ------------------------------------
@pytest.mark.slow  # (trains teachers: 5-15 s)
@pytest.mark.parametrize("kind", ["dqn", "ppo", "sac"])
def test_two_env_workers_train_the_same_teacher_and_resume_its_checkpoints(kind, tmp_path,
                                                                           monkeypatch):
    """W = 2 (a ParallelEnv of 2 shards of 1 lane; Discrete: make_lanes shards, Box: GymWrapper
    ones, SAC with its InitTracker on top) gives the byte-identical teacher.pt and teacher.json of
    W = 1, also when it stops after a checkpoint and is resumed on W = 1 (the checkpoint does not
    depend on W); its workers are ended and torch's thread count is left as it was."""
    import multiprocessing

    threads = torch.get_num_threads()
    reference = files(train(kind), tmp_path / "reference")
    assert files(train(kind, workers=2), tmp_path / "w2") == reference
    restore = stopped_after(monkeypatch, 1)
    with pytest.raises(Stop):
        train(kind, checkpoint_dir=tmp_path / "ckpt", workers=2)
    restore()
    assert multiprocessing.active_children() == []  # (the ParallelEnv closed on the way out)
    assert json.loads((tmp_path / "ckpt" / "teacher-checkpoint.json").read_text())["batches"] == 2
    resumed = files(train(kind, checkpoint_dir=tmp_path / "ckpt"), tmp_path / "resumed")
    assert resumed == reference
    assert torch.get_num_threads() == threads and multiprocessing.active_children() == []


def test_the_lanes_of_two_env_workers_are_the_lanes_of_one_process():
    """Lane i of the ParallelEnv's batch is lane i of the one-process env: the same batch
    shape, the same seeded starts, the same steps under the same actions (and its next segment,
    reseeded, starts as a fresh env of that seed would)."""
    for env_id, box in (("CartPole-v1", False), ("Pendulum-v1", True)):
        one = teacher_train.TeacherRun(env_id, 20, seed=5, box=box)
        two = teacher_train.TeacherRun(env_id, 20, seed=5, box=box, workers=2)
        try:
            for seed in (11, 12):  # (the second: W = 2's ParallelEnv reseeded, not rebuilt)
                a, b = one.lanes(4, seed), two.lanes(4, seed)
                assert a.batch_size == b.batch_size == ((4,) if box else (1, 4))
                ta, tb = a.reset(), b.reset()
                assert torch.equal(ta["observation"], tb["observation"])
                ended = 0
                for _ in range(25):  # (past the 20-step limit: partial resets of done lanes)
                    action = a.rand_action(ta.clone())["action"]
                    ta, tb = ta.set("action", action), tb.set("action", action.clone())
                    out_a, ta = a.step_and_maybe_reset(ta)
                    out_b, tb = b.step_and_maybe_reset(tb)
                    for key in ("observation", "reward", "done", "truncated"):
                        assert torch.equal(out_a["next", key], out_b["next", key]), key
                    assert torch.equal(ta["observation"], tb["observation"])
                    ended += int(out_a["next", "done"].sum())
                assert ended >= 4  # (every lane ended an episode, and went on in a new one)
                one.release(a)
                two.release(b)
                assert not b.is_closed  # (kept for the next segment)
        finally:
            two.close()
        assert b.is_closed


def test_lanes_that_do_not_split_into_equal_shards_are_refused_before_training():
    from conftest import compose_cfg

    from gp_torchrl.run.experiment import validate

    with pytest.raises(TeacherError, match=r"teacher.envs=3 .* env.workers=2 .*multiple"):
        train("ppo", settings=tiny("ppo", envs=3), workers=2)
    # a distill run's config, before any work (teacher=auto on lunar: the zoo's 16 lanes)
    for overrides, needle in ((["teacher=ppo", "teacher.envs=3", "teacher.minibatch=64",
                                "env.workers=2"],
                               "teacher.envs=3 lanes"),
                              (["env=lunar", "env.workers=3"], "teacher.envs=16 lanes"),
                              (["env=pendulum", "env.workers=3"], "teacher.envs=")):
        with pytest.raises(ConfigError, match=needle):
            validate(compose_cfg(["algo=distill", *overrides]))
    validate(compose_cfg(["algo=distill", "env=lunar", "env.workers=2"]))  # (16 = 2 x 8)


def test_a_damaged_or_foreign_checkpoint_is_refused_in_one_line(tmp_path, monkeypatch):
    restore = stopped_after(monkeypatch, 1)
    with pytest.raises(Stop):
        train("dqn", checkpoint_dir=tmp_path)
    restore()
    with pytest.raises(TeacherError, match="another teacher training"):
        train("dqn", settings=tiny("dqn", lr=0.01), checkpoint_dir=tmp_path)
    weights = next(tmp_path.glob("teacher-checkpoint-*.pt"))
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    with pytest.raises(TeacherError, match="sha256 differs") as error:
        train("dqn", checkpoint_dir=tmp_path)
    assert "\n" not in str(error.value)
    weights.write_bytes(data)
    meta = json.loads((tmp_path / "teacher-checkpoint.json").read_text())
    (tmp_path / "teacher-checkpoint.json").write_text(json.dumps({**meta, "frames": -1}))
    with pytest.raises(TeacherError, match="bad fields"):
        train("dqn", checkpoint_dir=tmp_path)
    (tmp_path / "teacher-checkpoint.json").write_text("{not json")
    with pytest.raises(TeacherError, match="not JSON"):
        train("dqn", checkpoint_dir=tmp_path)


# --- settings and the script ---------------------------------------------------------------------
def test_the_teacher_settings_are_checked_before_training():
    for kind, change, needle in (("ppo", {"minibatch": 0}, "teacher.minibatch"),
                                 ("sac", {"lr": -1}, "teacher.lr"),
                                 ("sac", {"tau": 0}, "teacher.tau"),
                                 ("dqn", {"final_episodes": 0}, "teacher.final_episodes"),
                                 ("sac", {"bogus": 1}, "bogus")):
        with pytest.raises(ConfigError, match=needle):
            train(kind, settings=tiny(kind, **change))
    with pytest.raises(TeacherError, match="needs a Box"):
        train("dqn", settings=tiny("sac"))
    with pytest.raises(TeacherError, match="needs a Discrete"):
        train("sac", settings=tiny("dqn"))


SCRIPT_TINY = [f"teacher.{k}={json.dumps(v)}" for k, v in TINY["dqn"].items()]


@pytest.mark.parametrize(("overrides", "needles"), [
    (["teacher=ppo", "teacher.minibatch=0"], ["teacher.minibatch"]),
    (["teacher=ppo", "teacher.lr=-1"], ["teacher.lr"]),
    (["teacher=dqn", "teacher.final_episodes=0"], ["teacher.final_episodes"]),
    (["teacher=sac"], ["teacher=sac needs a Box"]),
    (["teacher=dqn", "env.id=Pendulum-v1"], ["teacher=dqn needs a Discrete"]),
    (["teacher=dqn", "env.id=NoSuchEnv-v0"], ["unknown environment"]),
    (["teacher=file"], ["need teacher=dqn|ppo|sac"]),
    (["teacher=ppo", "teacher.envs=3", "teacher.minibatch=64", "env.workers=2"],
     ["teacher.envs=3", "multiple"]),
])
def test_the_script_refuses_bad_configs_in_one_line(overrides, needles, tmp_path):
    done = run_script(SCRIPT, [*overrides, f"+out={tmp_path / 'out'}",
                               f"hydra.run.dir={tmp_path / 'hydra'}"], cwd=tmp_path)
    assert_one_line_error(done, *needles)
    assert not (tmp_path / "out").exists()


def test_the_script_refuses_an_out_folder_under_a_file(tmp_path):
    (tmp_path / "afile").write_text("x")
    for out, needle in ((tmp_path / "afile" / "teacher", "is a file"),
                        (tmp_path / "afile", "is a file")):
        done = run_script(SCRIPT, ["teacher=dqn", f"+out={out}",
                                   f"hydra.run.dir={tmp_path / 'hydra'}"], cwd=tmp_path)
        assert_one_line_error(done, "+out", needle)


@pytest.mark.slow
def test_a_killed_script_resumes_to_the_uninterrupted_teacher(tmp_path):
    args = ["teacher=dqn", "env.max_episode_steps=60", "progress=false", *SCRIPT_TINY,
            "teacher.max_frames=4000", "teacher.eval_every=10", "teacher.updates=1",
            "teacher.target_return=null", "teacher.stop_return=null"]  # (over the tuned file)

    def script(out: Path):
        return [*args, f"+out={out}", f"hydra.run.dir={out}_hydra"]

    done = run_script(SCRIPT, script(tmp_path / "reference"), cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert not (tmp_path / "reference" / "checkpoint").exists()
    proc = ScriptProcess(SCRIPT, script(tmp_path / "killed"), cwd=tmp_path)
    ckpt = tmp_path / "killed" / "checkpoint" / "teacher-checkpoint.json"
    deadline = time.monotonic() + 300
    try:
        while proc.poll() is None:
            try:
                batches = json.loads(ckpt.read_text())["batches"]
            except (FileNotFoundError, ValueError):
                batches = 0
            if batches >= 30:
                proc.send_signal(signal.SIGKILL)
                break
            assert time.monotonic() < deadline, "no checkpoint"
            time.sleep(0.002)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "killed" / "teacher.json").exists()
    done = run_script(SCRIPT, script(tmp_path / "killed"), cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    ref, killed = tmp_path / "reference", tmp_path / "killed"
    assert (killed / "teacher.pt").read_bytes() == (ref / "teacher.pt").read_bytes()

    def spec(folder):
        raw = json.loads((folder / "teacher.json").read_text())
        raw.pop("wall_s")
        raw.pop("sha256")  # (its content hash covers wall_s)
        return raw

    assert spec(killed) == spec(ref)
    shutil.rmtree(tmp_path / "killed_hydra", ignore_errors=True)
