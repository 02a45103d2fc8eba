"""Continuous control end to end (issue 36): a clipped formula teacher distilled back, a Box env
given only by id through every algorithm that takes Box actions, a killed continuous distill
run resuming to the same outputs."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import TRAIN, compose_cfg, run_script, start_train, train
from omegaconf import OmegaConf
from torch import nn

from gp_torchrl import Forest, make_pset, parse_tree
from gp_torchrl.algorithms.distill import DAggerDataset, FitSettings, action_error, fit_constants
from gp_torchrl.rl.teacher import Teacher, TeacherError, TeacherSpec
from gp_torchrl.trees.evolution import Individual

LOW, HIGH = (-2.0,), (2.0,)


class ClippedFormula(nn.Module):
    """A Pendulum torque written by hand: clip(-3 x2 - 0.8 x1 + 0.5, -2, 2)."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        torque = -3.0 * observation[..., 2] - 0.8 * observation[..., 1] + 0.5
        return torque.clamp(LOW[0], HIGH[0])[..., None]


def formula_teacher() -> Teacher:
    spec = TeacherSpec(kind="sac", env_id="Pendulum-v1", n_inputs=3, n_actions=1, hidden=[1],
                       activation="relu", box=True, action_low=list(LOW), action_high=list(HIGH))
    return Teacher(ClippedFormula(), spec)


def test_a_clipped_formula_teacher_is_distilled_back_within_1e_2_on_99_percent_of_states():
    teacher = formula_teacher()
    gen = torch.Generator().manual_seed(0)
    # states of Pendulum's observation box (cos, sin, angular velocity), many past the bounds
    theta = torch.rand(20_000, generator=gen) * 2 * torch.pi
    states = torch.stack([theta.cos(), theta.sin(), (torch.rand(20_000, generator=gen) - 0.5)
                          * 16], dim=-1)
    dataset = DAggerDataset(teacher, capacity=100_000)
    dataset.add(states[:10_000])
    pset = make_pset(3, "gpdqn")
    # the teacher's structure with wrong constants
    student = Individual([parse_tree("add(add(mul(-1.0, x2), mul(0.3, x1)), 0.1)", pset)])
    forest = Forest([student], pset)
    torch.manual_seed(0)
    diverged = fit_constants(forest, dataset, FitSettings(steps=600, batch_size=512, lr=0.05),
                             (LOW, HIGH))
    assert not diverged.any()
    forest.write_back()
    held_out = states[10_000:]
    with torch.no_grad():
        action = Forest([student], pset)(held_out[None])[0].clamp(LOW[0], HIGH[0])
        error = (action - teacher.outputs(held_out)).abs()[:, 0]
    assert (error <= 1e-2).double().mean().item() >= 0.99, error.quantile(0.99)


def test_the_action_error_is_zero_where_both_are_past_the_same_bound_and_pulls_back_elsewhere():
    outputs = torch.tensor([[[3.0], [3.0], [-5.0], [1.0]]], requires_grad=True)
    teacher = torch.tensor([[2.0], [1.0], [-2.0], [0.5]])
    error = action_error(outputs, teacher, (LOW, HIGH))
    error.sum().backward()
    assert error.tolist() == [[0.0, 4.0, 0.0, 0.25]]
    assert outputs.grad[0, :, 0].tolist() == [0.0, 4.0, 0.0, 1.0]  # 2 (3 - 1), 2 (1 - 0.5)


class KnownCritic(nn.Module):
    """A SAC-shaped network written by hand: the action x1 (in the bounds) and the critic
    Q(s, a) = -|x0| (a - x1)^2, so that the action matters in proportion to |x0|."""

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return observation[..., 1:2]

    def q_value(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return -observation[..., 0].abs() * (action[..., 0] - observation[..., 1]) ** 2


def test_the_box_action_gap_is_the_critics_q_spread_and_weights_the_fit():
    spec = TeacherSpec(kind="sac", env_id="Pendulum-v1", n_inputs=3, n_actions=1, hidden=[1],
                       activation="relu", box=True, action_low=list(LOW), action_high=list(HIGH))
    teacher = Teacher(KnownCritic(), spec)
    gen = torch.Generator().manual_seed(0)
    states = torch.stack([torch.randn(4000, generator=gen), torch.rand(4000, generator=gen) * 4
                          - 2, torch.zeros(4000)], dim=-1)
    gap = teacher.action_gap(states, LOW, HIGH)
    # the worst grid action is the bound farthest from x1: |x0| (2 + |x1|)^2 below the best
    expected = states[:, 0].abs() * (2 + states[:, 1].abs()) ** 2
    torch.testing.assert_close(gap, expected)
    other = Teacher(KnownCritic(), TeacherSpec(**{**spec.__dict__, "kind": "ppo"}))
    with pytest.raises(TeacherError, match="needs teacher=sac"):
        other.action_gap(states, LOW, HIGH)
    # a constant student regresses the teacher's x1: its mean unweighted, and weighted by the
    # gap the states where the action matters weigh in proportion (x1 = 1 where |x0| is large)
    states[:, 1] = torch.where(states[:, 0].abs() > 1, 1.0, -1.0)
    pset = make_pset(3, "gpdqn")
    fitted = {}
    for weight in ("none", "gap"):
        dataset = DAggerDataset(teacher, capacity=10_000,
                                gap_bounds=(LOW, HIGH) if weight == "gap" else None)
        dataset.add(states)
        student = Individual([parse_tree("0.0", pset)])
        forest = Forest([student], pset)
        torch.manual_seed(0)
        fit_constants(forest, dataset, FitSettings(steps=300, batch_size=4000, lr=0.05,
                                                   weight=weight), (LOW, HIGH))
        forest.write_back()
        fitted[weight] = float(student[0][0].value)
    w = expected
    target = states[:, 1]
    assert fitted["none"] == pytest.approx(float(target.mean()), abs=0.02)
    assert fitted["gap"] == pytest.approx(float((w * target).sum() / w.sum()), abs=0.02)
    assert fitted["gap"] > fitted["none"] + 0.3


@pytest.mark.parametrize("teacher", ["teacher=ppo", "teacher=auto"])
def test_the_box_gap_weighting_without_a_critic_is_refused_in_one_line(teacher):
    from gp_torchrl.algorithms import ALGORITHMS
    from gp_torchrl.run.config import ConfigError, check_config
    from gp_torchrl.run.hydra_conf import RunConfig

    env = "env=lunar_continuous" if teacher == "teacher=auto" else "env=pendulum"
    cfg = compose_cfg(["algo=distill", env, teacher, "algo.fit.weight=gap"])
    with pytest.raises(ConfigError, match=r"^algo.fit.weight=gap on Box actions .*teacher=sac "
                                          r"has one, teacher=ppo has not \(with it: "
                                          r"algo.fit.weight=none\)$"):
        check_config(cfg, RunConfig, ALGORITHMS)
    check_config(compose_cfg(["algo=distill", "env=pendulum", "teacher=sac",
                              "algo.fit.weight=gap"]), RunConfig, ALGORITHMS)


@pytest.mark.slow
def test_a_saved_ppo_box_teacher_with_the_gap_weighting_stops_in_one_line(tmp_path):
    from conftest import assert_one_line_error

    from gp_torchrl.rl.teacher import make_network, save_teacher

    spec = TeacherSpec(kind="ppo", env_id="Pendulum-v1", n_inputs=3, n_actions=1, hidden=[8],
                       activation="tanh", box=True, action_low=list(LOW), action_high=list(HIGH))
    torch.manual_seed(0)
    save_teacher(tmp_path / "teacher", Teacher(make_network(spec), spec))
    done = train(tmp_path / "run", ["algo=distill", "env=pendulum", "teacher=file",
                                    f"teacher.path={tmp_path / 'teacher'}", *COMMON], ok=False)
    assert_one_line_error(done, "algo.fit.weight=gap", "this teacher is ppo",
                          "algo.fit.weight=none")
    assert not (tmp_path / "run" / "best.json").exists()


TINY = {
    "treegp": ["algo=treegp", "evolution.mu=4", "evolution.lambda_=4", "evolution.generations=1",
               "algo.reevaluation.parallel_update=2"],
    "lineargp": ["algo=lineargp", "evolution.mu=4", "evolution.lambda_=4",
                 "evolution.generations=1", "algo.reevaluation.parallel_update=2"],
    "distill": ["algo=distill", "teacher=sac", "teacher.max_frames=640", "teacher.eval_every=5",
                "teacher.eval_episodes=1", "teacher.final_episodes=2",
                "teacher.learning_starts=100", "teacher.updates=1", "evolution.mu=4",
                "evolution.lambda_=4", "evolution.generations=4", "algo.eval_episodes=1",
                "algo.reassess_episodes=1", "algo.lanes_per_individual=1", "algo.fit.steps=5",
                "algo.fit.batch_size=64", "algo.dagger.teacher_episodes=1"],
}
COMMON = ["env.max_episode_steps=40", "final_eval_episodes=3", "progress=false", "logger="]


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(TINY))
def test_a_box_env_by_id_alone_runs_end_to_end_in_a_folder_named_after_it(algo, tmp_path):
    # BipedalWalker-v3: Box(4) actions in [-1, 1], no conf/env file of its own
    # (the run folder of conf/config.yaml without its override part: distill's many tiny
    # settings would make a name longer than a file name may be)
    folder = ("hydra.run.dir='outputs/${env_folder:${env.name},${env.id}}_${algo.name}"
              "_seed${seed}'")
    done = run_script(TRAIN, ["env.id=BipedalWalker-v3", *TINY[algo], *COMMON, folder],
                      cwd=tmp_path, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = list((tmp_path / "outputs").glob(f"BipedalWalker-v3_{algo}_seed0/best.json"))
    assert len(runs) == 1, list((tmp_path / "outputs").rglob("best.json"))
    best = json.loads(runs[0].read_text())
    assert best["env"] == "BipedalWalker-v3"
    assert best["action_bounds"] == [[-1.0] * 4, [1.0] * 4]
    assert all(f.startswith("clip(") for f in best["formula"])
    config = OmegaConf.load(runs[0].parent / ".hydra" / "config.yaml")
    assert config.env.name is None and config.env.id == "BipedalWalker-v3"
    # the env group is conf/env/gym.yaml, not the default cartpole (whose tuned file would apply)
    choices = OmegaConf.load(runs[0].parent / ".hydra" / "hydra.yaml").hydra.runtime.choices
    assert choices.env == "gym" and not (Path(TRAIN).parents[1] / "conf" / "tuned" /
                                         f"{choices.tuned}.yaml").exists()


DISTILL = ["env=pendulum", *TINY["distill"], *COMMON, "evolution.generations=6"]


def _without_walls(path: Path) -> dict:
    best = json.loads(path.read_text())
    for record in ("teacher", "validated", "pruned", "searched"):
        if isinstance(best.get(record), dict):
            best[record].pop("wall_s", None)
    return best


@pytest.mark.slow
def test_a_killed_continuous_distill_run_resumes_to_the_uninterrupted_outputs(tmp_path):
    reference = tmp_path / "reference"
    train(reference, DISTILL, timeout=600)
    killed = tmp_path / "killed"
    proc = start_train(killed, DISTILL)
    deadline = time.monotonic() + 600
    try:
        while proc.poll() is None:
            try:
                generation = json.loads((killed / "checkpoint.json").read_text())["generation"]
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
    assert not (killed / "best.json").exists()
    train(killed, DISTILL, timeout=600)
    for name in ("teacher.pt", "pareto.json"):
        assert (killed / name).read_bytes() == (reference / name).read_bytes(), name
    assert _without_walls(killed / "best.json") == _without_walls(reference / "best.json")
    rows = [np.array(line.split(",")[:-1]) for line in
            (killed / "stats.csv").read_text().splitlines()]
    ref = [np.array(line.split(",")[:-1]) for line in
           (reference / "stats.csv").read_text().splitlines()]
    assert all((a == b).all() for a, b in zip(rows, ref, strict=True))
