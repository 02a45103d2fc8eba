"""algo=distill: a neural teacher imitated by Q-trees (gp_torchrl.algorithms.distill,
gp_torchrl.rl.teacher).

Unit level: a teacher that is a known formula is distilled back; DAgger labels are the teacher's
outputs on the states the students visited; fitting K individuals at once equals fitting each
alone; teacher files round-trip and bad ones are refused. End to end (scripts/train.py): a short
run writes every output, a SIGKILLed run resumes to the same outputs, bad teachers are one-line
errors.
"""

from __future__ import annotations

import csv
import json
import random
import re
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import assert_one_line_error, kill_when, run_script, start_train
from deap import gp
from torch import nn

from gp_torchrl import make_pset, parse_tree
from gp_torchrl.algorithms.distill import (
    DAggerDataset,
    FitSettings,
    StateRecorder,
    fit_constants,
    imitation_loss,
)
from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.rl.assessment import assess
from gp_torchrl.rl.envs import make_lanes, reseed
from gp_torchrl.rl.teacher import (
    Teacher,
    TeacherError,
    TeacherSpec,
    load_teacher,
    make_network,
    save_teacher,
)
from gp_torchrl.rl.teacher import content_hash as teacher_content_hash
from gp_torchrl.rl.teacher_train import read_attempts
from gp_torchrl.trees.evolution import Individual, init_population
from gp_torchrl.trees.forest import Forest

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "scripts" / "train.py"

# a teacher of a few thousand frames (not good: the plumbing is under test, not its return)
TINY = [
    "algo=distill", "teacher=ppo", "teacher.envs=4", "teacher.steps=64", "teacher.minibatch=64",
    "teacher.epochs=1", "teacher.max_frames=512", "teacher.eval_every=1",
    "teacher.eval_episodes=2", "teacher.final_episodes=4", "teacher.stop_return=null",
    "teacher.target_return=null", "evolution.mu=4", "evolution.lambda_=4",
    "evolution.generations=8", "algo.eval_episodes=2", "algo.reassess_episodes=1",
    "algo.lanes_per_individual=2", "algo.fit.steps=5", "algo.fit.batch_size=64",
    "algo.dagger.teacher_episodes=2", "algo.dagger.states_per_generation=200",
    "env.max_episode_steps=60", "final_eval_episodes=3", "progress=false",
]
OUTPUTS = ("stats.csv", "pareto.json", "best.json", "checkpoint.json", "teacher.pt",
           "teacher.json")


class FormulaTeacher(nn.Module):
    """Q-values of a tree written by hand: Q(left) = 0, Q(right) = 3 x2 + x3 (CartPole)."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        right = 3.0 * observation[..., 2] + observation[..., 3]
        return torch.stack([torch.zeros_like(right), right], dim=-1)


def formula_teacher() -> Teacher:
    spec = TeacherSpec(kind="dqn", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[1],
                       activation="relu")
    return Teacher(FormulaTeacher(), spec)


def visited_states(policy, k: int, episodes: int, seed: int, steps: int = 500):
    """States ``policy`` visits on CartPole (``[K, N]`` lanes), with the assessment."""
    env = make_lanes("CartPole-v1", k, episodes, seed=0, max_episode_steps=steps)
    reseed(env, seed)
    recorder = StateRecorder()
    result = assess(env, policy, episodes, observe=recorder)
    env.close()
    return recorder.states(), result


def test_a_known_formula_teacher_is_distilled_back_to_the_same_policy():
    teacher = formula_teacher()
    states, teacher_run = visited_states(teacher.policy(), 1, 10, seed=11)
    dataset = DAggerDataset(teacher, capacity=100_000)
    dataset.add(states)
    pset = make_pset(4, "gpdqn")
    # the teacher's structure with wrong constants: c0, c1 * x2 + x3 (from 0.5 and -1.0)
    student = Individual([parse_tree("0.5", pset), parse_tree("add(mul(-1.0, x2), x3)", pset)])
    forest = Forest([student], pset)
    torch.manual_seed(0)
    settings = FitSettings(loss="advantage", steps=300, batch_size=512, lr=0.05)
    diverged = fit_constants(forest, dataset, settings)
    assert not diverged.any()
    forest.write_back()
    # on held-out states (other seeds) the greedy actions agree on at least 99 %
    held_out, _ = visited_states(teacher.policy(), 1, 10, seed=99)
    obs = torch.as_tensor(held_out)
    with torch.no_grad():
        agree = (Forest([student], pset)(obs[None])[0].argmax(-1)
                 == teacher.outputs(obs).argmax(-1)).double().mean().item()
    assert agree >= 0.99, agree
    # and the student's return matches the teacher's on the same start states
    _, student_run = visited_states(make_policy_actor(Forest([student], pset)), 1, 10, seed=11)
    assert teacher_run.mean.item() >= 475
    assert abs(student_run.mean.item() - teacher_run.mean.item()) <= 0.05 * teacher_run.mean.item()


def test_recorded_states_are_the_ones_the_policy_saw_and_labels_are_the_teachers():
    teacher = formula_teacher()
    pset = make_pset(4, "gpdqn")
    random.seed(3)
    students = init_population(pset, 3, 2, min_depth=1, max_depth=3)
    seen = []

    class Watch(nn.Module):  # the student's Forest, keeping what it is shown
        def __init__(self, forest):
            super().__init__()
            self.forest = forest

        def forward(self, observation):
            seen.append(observation.clone())
            return self.forest(observation)

    states, result = visited_states(make_policy_actor(Watch(Forest(students, pset))), 3, 4, 5)
    # one recorded state per counted frame
    assert len(states) == result.frames
    shown = torch.cat([o.reshape(-1, 4) for o in seen])
    shown_rows = {tuple(row) for row in shown.numpy().tolist()}
    assert all(tuple(row) in shown_rows for row in states.tolist())
    dataset = DAggerDataset(teacher, capacity=10 * len(states))
    dataset.add(states)
    stored = dataset.buffer[:]
    assert torch.equal(stored["observation"], torch.as_tensor(states))
    assert torch.equal(stored["teacher"], FormulaTeacher()(torch.as_tensor(states)))


def test_fitting_k_individuals_at_once_equals_fitting_each_alone():
    teacher = formula_teacher()
    states, _ = visited_states(teacher.policy(), 1, 4, seed=7)
    pset = make_pset(4, "gpdqn")
    random.seed(1)
    population = init_population(pset, 24, 2, min_depth=2, max_depth=5)
    # grad_clip small: the clipping is active (its norm must not depend on the padding)
    settings = FitSettings(loss="ce", weight="gap", steps=25, batch_size=128, lr=0.05,
                           grad_clip=0.05)

    def fitted(individuals):
        dataset = DAggerDataset(teacher, capacity=100_000)
        dataset.add(states)
        forest = Forest([[gp.PrimitiveTree(list(t)) for t in ind] for ind in individuals], pset)
        torch.manual_seed(123)
        fit_constants(forest, dataset, settings)
        return forest.constants.detach()

    together = fitted(population)
    assert not torch.equal(together, Forest(population, pset).constants.detach())  # it moved
    for k, ind in enumerate(population):
        alone = fitted([ind])
        width = alone.shape[1] if Forest([ind], pset).n_constants[0] else 0
        assert torch.equal(together[k, :width], alone[0, :width]), k


@pytest.mark.parametrize("loss", ["ce", "kl", "advantage"])
def test_every_imitation_loss_prefers_the_teachers_choice(loss):
    teacher = torch.tensor([[1.0, 3.0, -2.0], [0.5, -1.0, 0.0]])
    settings = FitSettings(loss=loss)
    # ce and kl: sharper logits of the same order; advantage: the same outputs shifted per state
    good = (teacher * 4 if loss != "advantage" else teacher + torch.tensor([[7.0], [-3.0]]))
    good = imitation_loss(good[None], teacher, settings)
    bad = imitation_loss((-teacher)[None], teacher, settings)
    assert (good < bad).all()
    if loss == "advantage":  # the state value's scale does not enter
        assert torch.allclose(good, torch.zeros_like(good), atol=1e-6)
    with pytest.raises(ValueError, match="algo.fit.loss must be one of"):  # (the schema's)
        imitation_loss(teacher[None], teacher, FitSettings(loss="l1"))


def test_teacher_files_round_trip_and_bad_ones_are_refused(tmp_path):
    spec = TeacherSpec(kind="ppo", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[8, 8],
                       activation="tanh", frames=123, episodes=4, return_mean=10.0)
    torch.manual_seed(0)
    teacher = Teacher(make_network(spec), spec)
    save_teacher(tmp_path / "t", teacher)
    loaded = load_teacher(tmp_path / "t", env_id="CartPole-v1", n_inputs=4, n_actions=2)
    obs = torch.randn(32, 4)
    assert torch.equal(loaded.outputs(obs), teacher.outputs(obs))
    assert loaded.spec == teacher.spec
    with pytest.raises(TeacherError, match="a teacher for env"):
        load_teacher(tmp_path / "t", env_id="LunarLander-v3")
    # truncated weights
    broken = tmp_path / "broken"
    shutil.copytree(tmp_path / "t", broken)
    data = (broken / "teacher.pt").read_bytes()
    (broken / "teacher.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(TeacherError, match="sha256"):
        load_teacher(broken)
    # a foreign JSON, and a state dict of other sizes under a matching hash
    (broken / "teacher.json").write_text('{"kind": "ppo", "bogus": 1}')
    with pytest.raises(TeacherError, match="not a teacher spec"):
        load_teacher(broken)
    other = TeacherSpec(**{**spec.__dict__, "hidden": [16]})
    save_teacher(broken, Teacher(make_network(other), other))
    raw = json.loads((broken / "teacher.json").read_text())
    raw["hidden"] = [8, 8]
    raw["sha256"] = teacher_content_hash(raw)  # (re-hashed: the weights' fit refuses it)
    (broken / "teacher.json").write_text(json.dumps(raw))
    with pytest.raises(TeacherError, match="does not fit"):
        load_teacher(broken)
    with pytest.raises(TeacherError, match="no teacher"):
        load_teacher(tmp_path / "nowhere")


# --- end to end ----------------------------------------------------------------------------------
def train(run_dir: Path, overrides, timeout: float = 600):
    return run_script(TRAIN, [*overrides, f"hydra.run.dir={run_dir}"], cwd=run_dir.parent,
                      timeout=timeout)


def without_teacher_wall(best_json: Path) -> dict:
    """best.json without its wall times (the teacher's, the final search's, validation's and
    pruning's: README's determinism guarantee)."""
    best = json.loads(best_json.read_text())
    for record in ("teacher", "searched", "validated", "pruned"):
        if isinstance(best.get(record), dict):
            best[record].pop("wall_s", None)
    return best


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("distill") / "run"
    done = train(run_dir, TINY)
    assert done.returncode == 0, done.stderr[-3000:]
    return run_dir


@pytest.mark.slow
def test_a_short_distill_run_writes_every_output(reference):
    for name in OUTPUTS:
        assert (reference / name).is_file(), name
    assert list(reference.glob("dagger-*.pt"))
    best = json.loads((reference / "best.json").read_text())
    assert best["algo"] == "distill" and best["env"] == "CartPole-v1"
    assert best["teacher"]["kind"] == "ppo" and best["teacher"]["episodes"] == 4
    assert 0.0 <= best["agreement"] <= 1.0 and best["agreement_states"] > 0
    spec = json.loads((reference / "teacher.json").read_text())
    rows = (reference / "stats.csv").read_text().splitlines()
    assert len(rows) == 1 + 9
    # the teacher's frames are counted first: generation 0 holds them and more
    assert int(rows[1].split(",")[2]) > spec["frames"] > 512
    # the teacher reloads as it was saved
    teacher = load_teacher(reference)
    assert teacher.spec.frames == spec["frames"]


@pytest.mark.slow
def test_a_run_folder_holding_its_saved_teacher_gives_the_trained_runs_outputs(reference,
                                                                               tmp_path):
    # a run killed after its teacher was saved, before any checkpoint: the teacher is loaded
    # from the folder and the rest of the run is the uninterrupted one's (the student's
    # streams do not depend on whether the teacher was trained or loaded)
    folder = tmp_path / "run"
    folder.mkdir()
    for name in ("teacher.json", "teacher.pt"):
        shutil.copy(reference / name, folder / name)
    done = train(folder, TINY)
    assert done.returncode == 0, done.stderr[-3000:]
    for name in ("teacher.pt", "teacher.json", "pareto.json", "stats.csv"):
        if name == "stats.csv":  # (its wall_s column aside)
            strip = lambda p: [r.rsplit(",", 1)[0] for r in p.read_text().splitlines()]  # noqa: E731
            assert strip(folder / name) == strip(reference / name)
        else:
            assert (folder / name).read_bytes() == (reference / name).read_bytes(), name
    assert without_teacher_wall(folder / "best.json") == \
        without_teacher_wall(reference / "best.json")


@pytest.mark.slow
def test_a_killed_distill_run_resumes_to_the_uninterrupted_outputs(reference, tmp_path):
    run_dir = tmp_path / "killed"
    proc = start_train(run_dir, TINY)
    deadline = time.monotonic() + 300
    try:
        while proc.poll() is None:
            try:
                generation = json.loads((run_dir / "checkpoint.json").read_text())["generation"]
            except (FileNotFoundError, ValueError):
                generation = -1
            if generation >= 3:
                proc.send_signal(signal.SIGKILL)
                break
            assert time.monotonic() < deadline, "no checkpoint of generation 3"
            time.sleep(0.002)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (run_dir / "best.json").exists()
    done = train(run_dir, TINY)
    assert done.returncode == 0, done.stderr[-3000:]
    # the killed run trained its own teacher: the same one (same seeds), wall time aside
    for name in ("teacher.pt", "pareto.json"):
        assert (run_dir / name).read_bytes() == (reference / name).read_bytes(), name
    assert without_teacher_wall(run_dir / "best.json") == \
        without_teacher_wall(reference / "best.json")

    def stats(folder):
        return [line.rsplit(",", 1)[0] for line in (folder / "stats.csv").read_text().splitlines()]

    assert stats(run_dir) == stats(reference)


# a teacher of 12 collector batches, measured and checkpointed after each
LONG_TEACHER = [*TINY, "teacher.max_frames=3072", "evolution.generations=2"]


@pytest.mark.slow
def test_a_run_killed_mid_teacher_resumes_to_the_same_teacher_and_outputs(tmp_path):
    reference = tmp_path / "reference"
    done = train(reference, [*LONG_TEACHER, "progress=true"])
    assert done.returncode == 0, done.stderr[-3000:]
    assert "teacher ppo CartPole-v1" in done.stderr  # the teacher's own bar, with its returns
    assert "greedy=" in done.stderr and "best=" in done.stderr
    assert not list(reference.glob("teacher-checkpoint*"))  # (removed once the teacher is saved)
    killed = tmp_path / "killed"

    def four_batches() -> bool:
        try:
            return json.loads((killed / "teacher-checkpoint.json").read_text())["batches"] >= 4
        except (FileNotFoundError, ValueError, KeyError):
            return False

    kill_when(start_train(killed, LONG_TEACHER), four_batches, "teacher checkpoint of 4 batches")
    assert not (killed / "teacher.json").exists()  # killed mid-teacher
    done = train(killed, LONG_TEACHER)
    assert done.returncode == 0, done.stderr[-3000:]
    for name in ("teacher.pt", "pareto.json"):
        assert (killed / name).read_bytes() == (reference / name).read_bytes(), name
    assert without_teacher_wall(killed / "best.json") == \
        without_teacher_wall(reference / "best.json")
    teacher = {k: v for k, v in json.loads((killed / "teacher.json").read_text()).items()
               if k not in ("wall_s", "sha256")}
    assert teacher == {k: v for k, v in json.loads((reference / "teacher.json").read_text())
                       .items() if k not in ("wall_s", "sha256")}


@pytest.mark.slow
def test_teacher_file_reuses_a_saved_teacher_and_bad_files_are_one_line_errors(reference,
                                                                              tmp_path):
    reuse = [*TINY, "teacher=file", f"teacher.path={reference}", "evolution.generations=1"]
    reuse = [o for o in reuse if not o.startswith("teacher.") or o.startswith("teacher.path")]
    done = train(tmp_path / "reuse", reuse)
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "reuse" / "teacher.pt").read_bytes() == \
        (reference / "teacher.pt").read_bytes()
    # a truncated teacher file: refused before any work, nothing written
    bad = tmp_path / "bad_teacher"
    shutil.copytree(reference, bad)
    data = (bad / "teacher.pt").read_bytes()
    (bad / "teacher.pt").write_bytes(data[:100])
    reuse_bad = [o if not o.startswith("teacher.path") else f"teacher.path={bad}" for o in reuse]
    done = train(tmp_path / "refused", reuse_bad)
    assert_one_line_error(done, "teacher.path", "sha256")
    assert not (tmp_path / "refused").exists()
    # a teacher below its target stops the run with one line
    done = train(tmp_path / "low", [*reuse, "teacher.target_return=1000"])
    # the line names what would work: training longer, the other kind of teacher
    assert_one_line_error(done, "below teacher.target_return=1000", "teacher.max_frames",
                          "teacher=dqn")


@pytest.mark.slow
def test_a_teacher_below_target_trains_again_and_every_attempt_counts(tmp_path):
    base = [*TINY, "teacher.attempts=2"]
    # both attempts below an unreachable target: the run stops with one line naming them
    done = train(tmp_path / "miss", [*base, "teacher.target_return=1000"])
    assert_one_line_error(done, "the last of 2 attempts", "below teacher.target_return=1000",
                          "teacher.attempts")
    assert not (tmp_path / "miss").exists()  # (a new run folder that stopped: left as it was)
    said = done.stdout + done.stderr  # (the warning: Hydra's log on stdout)
    first = float(re.search(r"attempt 1 scored (-?[0-9.]+)", said).group(1))
    second = float(re.search(r"attempts\) scored (-?[0-9.]+)", done.stderr).group(1))
    assert second > first + 0.1  # (so a target between them passes the second attempt only)
    done = train(tmp_path / "run", [*base, f"teacher.target_return={(first + second) / 2}"])
    assert done.returncode == 0, done.stderr[-3000:]
    assert "training again from other seeds" in done.stdout + done.stderr
    teacher = json.loads((tmp_path / "run" / "best.json").read_text())["teacher"]
    [kept] = teacher["failed_attempts"]
    assert kept == read_attempts(tmp_path / "run")[0] and abs(kept["return_mean"] - first) < 0.01
    assert teacher["return_mean"] == second
    # every attempt's frames and episodes come first in the run's counts
    with open(tmp_path / "run" / "stats.csv") as handle:
        row = next(csv.DictReader(handle))
    assert int(row["frames"]) > kept["frames"] + teacher["frames"]
    spec = json.loads((tmp_path / "run" / "teacher.json").read_text())
    assert int(row["episodes"]) > kept["episodes"] + spec["episodes"]


@pytest.mark.slow
def test_distill_config_errors_are_one_line(tmp_path):
    done = train(tmp_path / "a", [*TINY, "algo.fit.loss=l1"])
    assert_one_line_error(done, "algo.fit.loss")
    done = train(tmp_path / "b", [*TINY, "algo.fit.lr=0"])
    assert_one_line_error(done, "algo.fit.lr")
    done = train(tmp_path / "c", ["algo=gpdqn", "teacher=ppo"])
    assert_one_line_error(done, "teacher")


def test_states_of_a_paused_lane_are_not_recorded():
    # 3 episodes on 4 lanes: lane 3 never runs, and its (reset-free) observation is not kept
    env = make_lanes("CartPole-v1", 1, 4, seed=0, max_episode_steps=30)
    reseed(env, 1)
    recorder = StateRecorder()
    result = assess(env, make_policy_actor(FormulaTeacher()), 3, observe=recorder)
    env.close()
    assert len(recorder.states()) == result.frames == int(result.lengths.sum())
    assert np.isfinite(recorder.states()).all()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["dqn", "ppo"])
def test_each_teacher_kind_trains_on_torchrl_and_saves_loadably(kind, tmp_path):
    from conftest import compose_cfg
    from omegaconf import OmegaConf

    from gp_torchrl.rl.teacher_train import train_teacher

    settings = compose_cfg(["algo=distill", f"teacher={kind}", "env=cartpole"]).teacher
    small = {"max_frames": 600, "eval_every": 100 if kind == "dqn" else 1, "eval_episodes": 2,
             "final_episodes": 3, "envs": 4, "steps": 1 if kind == "dqn" else 50}
    if kind == "dqn":
        small.update(learning_starts=100, batch_size=32, hidden=[32], updates=1)
    else:
        small.update(minibatch=50, epochs=1, hidden=[16])
    settings = OmegaConf.merge(settings, small)
    torch.manual_seed(0)
    teacher = train_teacher(settings, "CartPole-v1", 100, 4, 2, seed=5)
    spec = teacher.spec
    assert spec.kind == kind and spec.final_episodes == 3 and spec.return_mean is not None
    assert spec.frames >= 600 and spec.episodes >= 3
    save_teacher(tmp_path, teacher)
    loaded = load_teacher(tmp_path, env_id="CartPole-v1", n_inputs=4, n_actions=2)
    obs = torch.randn(10, 4)
    assert torch.equal(loaded.outputs(obs), teacher.outputs(obs))
    # the same seed trains the same teacher
    torch.manual_seed(0)
    again = train_teacher(settings, "CartPole-v1", 100, 4, 2, seed=5)
    assert torch.equal(again.outputs(obs), teacher.outputs(obs))


def test_prescreen_assesses_the_fitted_candidates_that_agree_most_with_the_teacher(tmp_path):
    """algo.prescreen=P: P x n candidates are fitted, and the n whose greedy actions agree most
    with the teacher on the dataset's states are kept (in their drawn order); P=1 keeps all."""
    from omegaconf import OmegaConf

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.algorithms.distill import Distill
    from gp_torchrl.run.experiment import validate

    torch.manual_seed(0)  # a saved MLP teacher (random weights: agreement is what is tested)
    spec = TeacherSpec(kind="ppo", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[8],
                       activation="tanh", return_mean=0.0, final_episodes=1)
    save_teacher(tmp_path / "teacher", Teacher(make_network(spec), spec))
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[
            "algo=distill", "env=cartpole", "teacher=file", f"teacher.path={tmp_path / 'teacher'}",
            "algo.prescreen=4", "algo.prescreen_states=2000", "algo.fit.steps=20",
            "algo.init=linear", "evolution.complexity_limit=null"])
    validate(cfg)
    OmegaConf.set_struct(cfg, False)
    distill = Distill(cfg, RunContext(cfg, n_inputs=4, n_actions=2))
    distill.prepare()  # (its teacher)
    teacher = distill.teacher
    states, _ = visited_states(formula_teacher().policy(), 1, 10, seed=3)
    distill.dataset.add(states)
    random.seed(0)
    torch.manual_seed(0)
    candidates = distill.draw_trees(24)
    kept = distill.prescreened(candidates, 6)
    assert len(kept) == 6 and all(any(k is c for c in candidates) for k in kept)
    assert [candidates.index(k) for k in kept] == sorted(candidates.index(k) for k in kept)
    obs = torch.as_tensor(states)
    labels = teacher.outputs(obs).argmax(-1)
    with torch.no_grad():  # the kept ones (fitted, written back) agree more than the others
        agree = (Forest(candidates, distill.pset)(obs.expand(24, *obs.shape)).argmax(-1)
                 == labels).double().mean(1)
    kept_ids = {id(k) for k in kept}
    kept_agree = [float(a) for c, a in zip(candidates, agree, strict=True) if id(c) in kept_ids]
    other = [float(a) for c, a in zip(candidates, agree, strict=True) if id(c) not in kept_ids]
    assert min(kept_agree) >= max(other) - 0.02  # (measured on all states, chosen on a sample)
    assert np.mean(kept_agree) > np.mean(other)
    assert distill.prescreened(candidates[:5], 6) == candidates[:5]  # nothing to screen out


@pytest.mark.slow
def test_an_unparsable_population_under_a_rewritten_hash_is_refused_before_a_teacher(reference,
                                                                                       tmp_path):
    # an attacker's checkpoint: a population that does not parse, its hash written again; the
    # run folder lacks its teacher. Refused in one line, and no teacher trained or saved
    from gp_torchrl.run.checkpoint import dumps, parse

    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    for name in ("teacher.json", "teacher.pt", "best.json", "pareto.json"):
        (run_dir / name).unlink()
    checkpoint = parse((run_dir / "checkpoint.json").read_text())
    checkpoint.pop("sha256")
    checkpoint["population"][0]["trees"] = ["__import__('os')"]
    (run_dir / "checkpoint.json").write_text(dumps(checkpoint))
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    done = train(run_dir, TINY)
    assert_one_line_error(done, "population[0]")
    assert not (run_dir / "teacher.json").exists() and not (run_dir / "teacher.pt").exists()
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
