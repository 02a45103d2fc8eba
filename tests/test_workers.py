"""Issue 20: env lanes in worker processes (``env.workers``).

The same lanes, seeds and pause masks on every W: the runs' outputs are byte-identical for W = 1,
2 and 3 (also across a SIGKILL of the main process and a resume on another W); a worker that
dies stops the run with one ``error:`` line and the same command resumes it. Tiny configs."""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch
from conftest import run_script, start_train

from gp_torchrl import Forest, make_pset
from gp_torchrl.algorithms.dqn_training import (
    DQNSettings,
    ReplaySettings,
    TargetSettings,
    train_population,
)
from gp_torchrl.rl.actors import make_policy_actor
from gp_torchrl.rl.assessment import assess
from gp_torchrl.rl.envs import EnvWorkerError, make_lanes, reseed
from gp_torchrl.run.experiment import ConfigError, run, validate
from gp_torchrl.trees.evolution import Individual, init_population

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "scripts" / "train.py"

TINY = {
    "gpdqn": ["evolution.mu=4", "evolution.lambda_=4", "algo.train_episodes=1",
              "algo.eval_episodes=2", "algo.lanes_per_individual=2", "env.max_episode_steps=40"],
    "treegp": ["algo=treegp", "evolution.mu=5", "evolution.lambda_=5",
               "algo.reevaluation.simulation_budget=2", "algo.reevaluation.parallel_update=4",
               "algo.reevaluation.budget_schedule=[[1,3]]", "env.max_episode_steps=60"],
    "lineargp": ["algo=lineargp", "evolution.mu=5", "evolution.lambda_=5",
                 "algo.reevaluation.simulation_budget=2", "algo.reevaluation.parallel_update=4",
                 "algo.reevaluation.budget_schedule=[[1,3]]", "env.max_episode_steps=60"],
}
COMMON = ["final_eval_episodes=3", "progress=false", "logger=''"]


def compose_cfg(overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def outputs(run_dir: Path) -> dict:
    """stats.csv and checkpoint.json without wall_s, best.json without its records' wall_s,
    and the bytes of pareto.json."""
    with (run_dir / "stats.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows
    for row in rows:
        del row["wall_s"]
    checkpoint = json.loads((run_dir / "checkpoint.json").read_text())
    checkpoint.pop("wall_s")
    checkpoint.pop("sha256", None)  # (a hash over the whole checkpoint, wall_s included)
    best = json.loads((run_dir / "best.json").read_text())
    for record in ("validated", "pruned"):  # (their wall times, as stats.csv's)
        if record in best:
            best[record].pop("wall_s")
    return {"stats": rows, "checkpoint": checkpoint, "best": best,
            "pareto.json": (run_dir / "pareto.json").read_bytes()}


def train(run_dir: Path, overrides, timeout: float = 300):
    done = run_script(TRAIN, [*overrides, f"hydra.run.dir={run_dir}"], cwd=run_dir.parent,
                      timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr
    return done


def generation(run_dir: Path) -> int | None:
    try:
        return json.loads((run_dir / "checkpoint.json").read_text())["generation"]
    except FileNotFoundError:
        return None


def children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def start_and_wait(run_dir: Path, overrides, at_generation: int, timeout: float = 240):
    """Start train.py; return the process once its checkpoint reports ``at_generation``."""
    proc = start_train(run_dir, overrides)
    deadline = time.monotonic() + timeout
    while (generation(run_dir) or -1) < at_generation:
        if proc.poll() is not None:
            pytest.fail(f"the run ended (exit {proc.returncode}) before generation "
                        f"{at_generation}: {proc.stderr_text()[-3000:]}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"no checkpoint of generation {at_generation} in {timeout} s")
        time.sleep(0.005)
    return proc


def saved_teacher(folder: Path) -> list[str]:
    """A CartPole PPO-kind teacher of random weights saved in ``folder`` (the plumbing is
    under test, not its return); the overrides that make a distill run load it."""
    from gp_torchrl.rl.teacher import Teacher, TeacherSpec, make_network, save_teacher

    torch.manual_seed(0)
    spec = TeacherSpec(kind="ppo", env_id="CartPole-v1", n_inputs=4, n_actions=2, hidden=[8],
                       activation="tanh", return_mean=0.0, final_episodes=1)
    save_teacher(folder, Teacher(make_network(spec), spec))
    # (~tuned: CartPole's tuned distill settings, e.g. its complexity limit, are not under test)
    return ["algo=distill", "~tuned", "teacher=file", f"teacher.path={folder}", "evolution.mu=4",
            "evolution.lambda_=4", "algo.eval_episodes=2", "algo.reassess_episodes=1",
            "algo.lanes_per_individual=2", "algo.fit.steps=5", "algo.fit.batch_size=64",
            "algo.dagger.teacher_episodes=2", "algo.dagger.states_per_generation=200",
            "algo.init=linear", "algo.term_mutation_rate=0.5", "env.max_episode_steps=60"]


# --- 1. the same outputs on every W ---------------------------------------------------------------
@pytest.mark.parametrize("algo", ["gpdqn", "treegp", "lineargp", "distill"])
def test_outputs_are_byte_identical_for_1_2_and_3_workers(algo, tmp_path):
    results = {}
    tiny = saved_teacher(tmp_path / "teacher") if algo == "distill" else TINY[algo]
    for workers in (1, 2, 3):
        cfg = compose_cfg([*tiny, *COMMON, "evolution.generations=3",
                           f"env.workers={workers}"])
        run(cfg, tmp_path / f"w{workers}")
        results[workers] = outputs(tmp_path / f"w{workers}")
    assert len(results[1]["stats"]) == 4
    assert results[2] == results[1]
    assert results[3] == results[1]


def tiny_population(env, seed: int = 0):
    random.seed(seed)
    torch.manual_seed(seed)
    n_inputs = int(env.observation_spec["observation"].shape[-1])
    n_actions = int(env.full_action_spec["action"].space.n)
    pset = make_pset(n_inputs)
    trees = init_population(pset, int(env.batch_size[0]), n_actions, min_depth=1, max_depth=3)
    return pset, [Individual(t) for t in trees]


@pytest.mark.parametrize("direct", [True, False])
def test_training_and_assessment_on_workers_are_the_in_process_ones(direct):
    """Both loops (the direct one and torchrl's Collector / step_and_maybe_reset) on W = 1, 2, 3
    give the same episodes, updates, constants and torch random stream."""
    runs = []
    for workers in (1, 2, 3):
        env = make_lanes("CartPole-v1", 3, 2, seed=0, max_episode_steps=40, workers=workers)
        try:
            pset, population = tiny_population(env)
            reseed(env, 11)
            trained = train_population(
                population, pset, env, train_episodes=3,
                dqn=DQNSettings(batch_size=8), replay=ReplaySettings("none", warmup=8),
                target=TargetSettings("soft"), direct=direct)
            reseed(env, 12)
            actor = make_policy_actor(Forest(trained.trained, pset))
            greedy = assess(env, actor, torch.tensor([3, 0, 5]), direct=direct)
        finally:
            env.close()
        runs.append((trained.frames, trained.updates, trained.returns, greedy.returns,
                     greedy.frames, [str(tree) for ind in trained.trained for tree in ind],
                     torch.rand(2)))
    assert runs[0][1] > 0
    for other in runs[1:]:
        for ours, theirs in zip(runs[0], other, strict=True):
            if isinstance(ours, torch.Tensor):
                assert ours.dtype == theirs.dtype
                assert torch.allclose(ours, theirs, rtol=0, atol=0, equal_nan=True)
            else:
                assert ours == theirs


def test_workers_must_be_a_positive_integer():
    with pytest.raises(ValueError, match="env.workers"):
        make_lanes("CartPole-v1", 2, 2, seed=0, workers=0)
    for bad in ("0", "1.5", "true"):
        with pytest.raises(ConfigError, match="env.workers"):
            validate(compose_cfg([*TINY["treegp"], *COMMON, f"env.workers={bad}"]))


def test_device_cuda_without_a_gpu_is_refused_before_any_work():
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU: tests/test_cuda.py runs device=cuda")
    with pytest.raises(ConfigError, match="device=cuda: this machine has no CUDA GPU"):
        validate(compose_cfg([*TINY["gpdqn"], *COMMON, "device=cuda"]))
    with pytest.raises(ConfigError, match="device must be cpu, cuda or cuda:N"):
        validate(compose_cfg([*TINY["gpdqn"], *COMMON, "device=tpu"]))


# --- 2. a worker that dies, a main process that dies ----------------------------------------------
LONG = [*TINY["gpdqn"], *COMMON, "evolution.generations=6"]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    train(run_dir, [*LONG, "env.workers=1"])
    return outputs(run_dir)


@pytest.mark.slow  # (an end-to-end subprocess run)
def test_a_killed_worker_stops_the_run_with_one_error_line_and_the_rerun_resumes(
        uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    command = [*LONG, "env.workers=2"]
    proc = start_and_wait(run_dir, command, at_generation=1)
    workers = children(proc.pid)
    if not workers:  # (between calls of this generation: the next call's workers come)
        time.sleep(0.05)
        workers = children(proc.pid)
    assert workers, "no env worker processes under the run"
    os.kill(workers[-1], signal.SIGKILL)
    try:
        stderr = proc.completed(timeout=60).stderr  # never a hang
    except subprocess.TimeoutExpired:
        pytest.fail("the run hung after its worker died")
    assert proc.returncode not in (0, None), stderr[-3000:]
    assert "Traceback" not in stderr, stderr[-3000:]
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "env worker" in errors[0] and "died" in errors[0], stderr
    assert not (run_dir / "best.json").exists()
    for pid in workers:  # no worker is left behind
        deadline = time.monotonic() + 10
        while alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not alive(pid), pid
    killed_at = generation(run_dir)
    assert killed_at is not None and killed_at < 6
    train(run_dir, command)  # the same command resumes
    assert outputs(run_dir) == uninterrupted


@pytest.mark.slow  # (an end-to-end subprocess run)
def test_a_sigkilled_run_on_2_workers_resumes_on_3_to_the_uninterrupted_outputs(
        uninterrupted, tmp_path):
    run_dir = tmp_path / "run"
    proc = start_and_wait(run_dir, [*LONG, "env.workers=2"], at_generation=2)
    workers = children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for pid in workers:  # orphaned workers notice and end
        deadline = time.monotonic() + 10
        while alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not alive(pid), pid
    assert not (run_dir / "best.json").exists()
    train(run_dir, [*LONG, "env.workers=3"])
    assert outputs(run_dir) == uninterrupted


def test_a_dead_worker_raises_env_worker_error_not_a_hang():
    env = make_lanes("CartPole-v1", 2, 2, seed=0, workers=2)
    vec = env.base_env._env
    try:
        env.reset()
        os.kill(vec.worker_pids()[0], signal.SIGKILL)
        with pytest.raises(EnvWorkerError, match="env worker 0 .* died"):
            env.rand_step(env.reset())
    finally:
        env.close()


def test_w_shards_are_w_minus_1_workers_and_the_parents_own():
    """W = 3 steps 7 lanes in 3 shards: two worker processes (lanes 0-2, 3-4) and the parent
    (lanes 5-6); an error in the parent's own shard (a done lane stepped without a reset) is
    raised once the workers have answered, so the next commands still get their own answers
    and the arrays stay those of the in-process vector env."""
    import numpy as np

    envs = [make_lanes("CartPole-v1", 7, 1, seed=3, max_episode_steps=5, workers=w)
            for w in (1, 3)]
    vecs = [env.base_env._env for env in envs]
    try:
        assert len(vecs[1].worker_pids()) == 2
        assert vecs[1].bounds == [(0, 3), (3, 5), (5, 7)]
        for vec in vecs:
            vec.reset(seed=[10 + i for i in range(7)])
        mask = np.zeros(7, dtype=bool)
        mask[[1, 6]] = True  # a worker's lane and one of the parent's
        for vec in vecs:
            vec.step_mask = mask
        for _ in range(5):  # the 5-step time limit: both lanes end
            steps = [vec.step(np.ones(7, dtype=np.int64)) for vec in vecs]
        assert steps[0][3][[1, 6]].all()
        for vec in vecs:
            with pytest.raises(AssertionError, match="done lane"):
                vec.step(np.ones(7, dtype=np.int64))
        for vec in vecs:
            vec.step_mask = None
        resets = [vec.reset(seed=[20 + i for i in range(7)])[0] for vec in vecs]
        steps = [vec.step(np.zeros(7, dtype=np.int64)) for vec in vecs]
        assert np.array_equal(resets[0], resets[1])
        for ours, theirs in zip(steps[0][:4], steps[1][:4], strict=True):
            assert np.array_equal(ours, theirs)
    finally:
        for env in envs:
            env.close()
