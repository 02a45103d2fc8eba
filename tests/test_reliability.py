"""Issue 6, reliability and security: resume after SIGKILL, determinism, divergence and a memory
soak (bad input and the eval/exec/unpickling scan: ``test_bad_input.py``).

Most runs go through ``scripts/train.py`` as a subprocess (what a user or a cluster job runs);
the divergence and soak tests call ``gp_torchrl.run.experiment.run`` in-process on a composed Hydra
config, so they can inject an individual or sample the memory of the process that runs.
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import time
from pathlib import Path

import pytest
import torch
from conftest import (
    GENERATIONS,
    GPDQN_RUN,
    RUNS,
    assert_one_line_error,
    compose_cfg,
    start_train,
    stats_rows,
    train,
)
from omegaconf import OmegaConf

from gp_torchrl import make_pset, parse_tree
from gp_torchrl.algorithms.algorithm import DIVERGED_RETURN, RunContext
from gp_torchrl.rl.env_config import SEED_CALLS
from gp_torchrl.rl.envs import LANE_SEED_STRIDE, lane_seeds, make_lanes, reseed
from gp_torchrl.trees.evolution import Individual
from gp_torchrl.trees.export import to_string

RESULT_FILES = ("checkpoint.json", "stats.csv", "pareto.json", "best.json")


# --- helpers --------------------------------------------------------------------------------------
def stats_without_wall(run_dir: Path) -> list[dict]:
    rows = stats_rows(run_dir)
    assert rows, f"{run_dir}/stats.csv has no rows"
    for row in rows:
        del row["wall_s"]
    return rows


def result_bytes(run_dir: Path) -> dict[str, bytes]:
    return {name: (run_dir / name).read_bytes() for name in RESULT_FILES}


def checkpoint_generation(path: Path) -> int | None:
    """The generation ``checkpoint.json`` reports (None before the first one is written).

    The file is replaced atomically, so a concurrent reader must always see complete JSON: a
    decode error here is a failure of the atomic write, and is left to fail the test."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    return json.loads(text)["generation"]


def start_and_kill(run_dir: Path, overrides, at_generation: int, timeout: float = 240):
    """Start train.py, SIGKILL it as soon as its checkpoint reports ``at_generation`` or later.

    Returns the generation of the checkpoint the kill left and the stats.csv rows it left.
    Fails if the run ended on its own before the kill (it must really be interrupted)."""
    proc = start_train(run_dir, overrides)
    deadline = time.monotonic() + timeout
    try:
        while proc.poll() is None:
            generation = checkpoint_generation(run_dir / "checkpoint.json")
            if generation is not None and generation >= at_generation:
                proc.send_signal(signal.SIGKILL)
                break
            if time.monotonic() > deadline:
                pytest.fail(f"no checkpoint of generation {at_generation} in {timeout} s")
            time.sleep(0.002)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, (
        f"the run was not killed (exit {proc.returncode}): it ended before its checkpoint "
        f"reported generation {at_generation}\n{proc.stderr_text()[-3000:]}"
    )
    assert not (run_dir / "best.json").exists() and not (run_dir / "pareto.json").exists()
    return checkpoint_generation(run_dir / "checkpoint.json"), stats_rows(run_dir)


def assert_kill_resumes(folder: Path, overrides, generations: int, at_generation: int = 3
                        ) -> tuple[Path, Path]:
    """An uninterrupted run (``folder/reference``) and one SIGKILLed at ``at_generation``
    (before its last, ``generations``) then resumed (``folder/killed``): the same stats.csv
    (but wall_s), pareto.json and best.json. Returns the two folders."""
    reference, killed = folder / "reference", folder / "killed"
    folder.mkdir(parents=True, exist_ok=True)
    train(reference, overrides)
    generation, _ = start_and_kill(killed, overrides, at_generation=at_generation)
    assert generation < generations
    train(killed, overrides)
    assert stats_without_wall(killed) == stats_without_wall(reference)
    for name in ("pareto.json", "best.json"):
        assert (killed / name).read_bytes() == (reference / name).read_bytes(), name
    return killed, reference


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """``reference(algo)``: the folder of one uninterrupted tiny run of ``algo`` (run once)."""
    runs: dict[str, Path] = {}

    def get(algo: str) -> Path:
        if algo not in runs:
            run_dir = tmp_path_factory.mktemp(f"reference_{algo}") / "run"
            train(run_dir, RUNS[algo])
            runs[algo] = run_dir
        return runs[algo]

    return get


# --- 1. resume after SIGKILL ----------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "treegp", "lineargp"])
def test_run_killed_twice_resumes_to_exactly_the_uninterrupted_result(algo, reference, tmp_path):
    reference_dir = reference(algo)
    run_dir = tmp_path / "killed"
    first, rows_first = start_and_kill(run_dir, RUNS[algo], at_generation=1)
    # a kill inside the checkpoint write leaves its temporary behind: it must not matter
    (run_dir / ".checkpoint.json.tmp").write_text('{"version": 1, "generation": 99, "popul')
    second, rows_second = start_and_kill(
        run_dir, RUNS[algo], at_generation=min(first + 3, GENERATIONS - 1)
    )
    assert first < second < GENERATIONS
    done = train(run_dir, RUNS[algo])  # the same command, the same folder
    assert "Traceback" not in done.stderr

    rows = stats_rows(run_dir)
    assert [int(r["generation"]) for r in rows] == list(range(GENERATIONS + 1))
    # resumed, not started over: the rows of the killed runs' checkpoints are kept verbatim,
    # their measured wall_s included, and the wall-clock time goes on from the checkpoint's
    assert rows[: first + 1] == rows_first[: first + 1]
    assert rows[: second + 1] == rows_second[: second + 1]
    walls = [float(r["wall_s"]) for r in rows]
    assert walls == sorted(walls)
    # and it ends exactly where the uninterrupted run ended
    assert stats_without_wall(run_dir) == stats_without_wall(reference_dir)
    for name in ("pareto.json", "best.json"):
        assert (run_dir / name).read_bytes() == (reference_dir / name).read_bytes(), name
    resumed = json.loads((run_dir / "checkpoint.json").read_text())
    uninterrupted = json.loads((reference_dir / "checkpoint.json").read_text())
    for checkpoint in (resumed, uninterrupted):  # (the content hash covers the wall time)
        checkpoint.pop("wall_s")
        checkpoint.pop("sha256")
    assert resumed == uninterrupted


def test_atomic_write_keeps_the_old_file_when_the_write_dies_midway(tmp_path, monkeypatch):
    from gp_torchrl.run import experiment

    path = tmp_path / "checkpoint.json"
    experiment._atomic_write_text(path, '{"generation": 3}')
    new = '{"generation": 4, "population": ["' + "x" * 100_000 + '"]}'

    class Killed(BaseException):
        """Stands for SIGKILL: nothing after it runs (not even ``except Exception``)."""

    def die(*args, **kwargs):
        raise Killed

    real_fdopen = os.fdopen

    def open_dying_midway(fd, *args, **kwargs):  # writes half of the text, then dies
        f = real_fdopen(fd, *args, **kwargs)  # (run/files.py writes the temporary file so)

        class HalfWriter:
            def __enter__(self):
                return self

            def __exit__(self, *exc):
                f.close()

            def write(self, text):
                f.write(text[: len(text) // 2])
                f.flush()
                raise Killed

        return HalfWriter()

    for target, name, replacement in [(experiment.os, "fdopen", open_dying_midway),
                                      (experiment.os, "fsync", die),
                                      (experiment.os, "replace", die)]:
        with monkeypatch.context() as m:
            m.setattr(target, name, replacement)
            with pytest.raises(Killed):
                experiment._atomic_write_text(path, new)
        assert path.read_text() == '{"generation": 3}', name
    # what a SIGKILL inside the write leaves behind does not stop the next write
    (tmp_path / ".checkpoint.json.tmp").write_text(new[:1000])
    experiment._atomic_write_text(path, new)
    assert path.read_text() == new
    assert not (tmp_path / ".checkpoint.json.tmp").exists()


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "treegp", "lineargp"])
def test_checkpoint_is_plain_json_data(algo, reference):
    from gp_torchrl.rl.env_config import probe_env
    from gp_torchrl.run.experiment import ALGORITHMS

    run_dir = reference(algo)
    raw = (run_dir / "checkpoint.json").read_bytes()
    assert raw[:1] == b"{"  # not a pickle (those start with b"\x80")
    checkpoint = json.loads(raw)
    assert set(checkpoint) >= {"version", "config", "generation", "totals", "random",
                               "population"}
    assert checkpoint["generation"] == GENERATIONS
    assert all(isinstance(v, int) for v in checkpoint["random"]["torch"])
    assert all(isinstance(v, int) for v in checkpoint["random"]["python"][1])
    # every individual is tree text (or program data) the safe parser reads back to the same
    cfg = OmegaConf.create(checkpoint["config"])
    algorithm = ALGORITHMS[algo](cfg, RunContext(cfg, *probe_env(cfg.env.id)))
    assert len(checkpoint["population"]) == cfg.evolution.mu
    for state in checkpoint["population"]:
        if algo == "lineargp":  # a program as plain JSON data, read back by the strict parser
            from gp_torchrl.linear import program_body

            assert program_body(algorithm.load(state)) == state["program"]
            continue
        assert all(isinstance(text, str) for text in state["trees"])
        assert to_string(algorithm.load(state)) == state["trees"]


@pytest.mark.slow
def test_resuming_a_folder_of_another_config_is_a_one_line_error(reference, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference("gpdqn"), run_dir)
    before = result_bytes(run_dir)
    done = train(run_dir, [*GPDQN_RUN, "seed=1"], ok=False)
    assert_one_line_error(done, "another config")
    assert result_bytes(run_dir) == before  # the old run is untouched


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "treegp"])
def test_a_finished_run_extended_by_more_generations_is_the_longer_run(algo, reference, tmp_path):
    run_dir = tmp_path / "run"
    train(run_dir, [*RUNS[algo], "evolution.generations=5"])
    assert len(stats_rows(run_dir)) == 6
    train(run_dir, RUNS[algo])  # the same folder, generations 12
    assert stats_without_wall(run_dir) == stats_without_wall(reference(algo))
    for name in ("pareto.json", "best.json"):
        assert (run_dir / name).read_bytes() == (reference(algo) / name).read_bytes(), name


@pytest.mark.slow
def test_a_frame_budget_stops_after_the_generation_that_spends_it_and_extends(reference,
                                                                                tmp_path):
    full = stats_rows(reference("gpdqn"))
    budget = int(full[4]["frames"]) - 1  # generation 4 crosses it
    assert int(full[3]["frames"]) < budget
    run_dir = tmp_path / "run"
    train(run_dir, [*GPDQN_RUN, f"evolution.max_frames={budget}"])
    rows = stats_rows(run_dir)
    assert [r["generation"] for r in rows] == [str(g) for g in range(5)]
    assert stats_without_wall(run_dir) == stats_without_wall(reference("gpdqn"))[:5]
    assert json.loads((run_dir / "best.json").read_text())["episodes"] == 3
    # a larger budget (here: none) goes on to where the uninterrupted run ends
    train(run_dir, [*GPDQN_RUN, "evolution.max_frames=null"])
    assert stats_without_wall(run_dir) == stats_without_wall(reference("gpdqn"))
    for name in ("pareto.json", "best.json"):
        assert (run_dir / name).read_bytes() == (reference("gpdqn") / name).read_bytes(), name


@pytest.mark.slow
@pytest.mark.parametrize("smaller", ["generations", "frames"])
def test_resuming_a_run_past_a_smaller_budget_is_a_one_line_error(smaller, reference, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference("gpdqn"), run_dir)
    before = result_bytes(run_dir)
    frames = int(stats_rows(run_dir)[5]["frames"])
    budget = {"generations": "evolution.generations=6",
              "frames": f"evolution.max_frames={frames}"}[smaller]
    done = train(run_dir, [*GPDQN_RUN, budget], ok=False)
    assert_one_line_error(done, "past this config's budget")
    assert result_bytes(run_dir) == before  # the old run is untouched


@pytest.mark.slow
def test_resume_false_starts_afresh_in_a_folder_of_another_config(reference, tmp_path):
    from gp_torchrl.run.experiment import run

    old = tmp_path / "old"
    shutil.copytree(reference("gpdqn"), old)
    other_config = [*GPDQN_RUN, "seed=1", "evolution.generations=3"]
    train(old, [*other_config, "resume=false"])
    fresh = tmp_path / "fresh"
    run(compose_cfg([*other_config, "logger="]), fresh)
    assert json.loads((old / "checkpoint.json").read_text())["config"]["seed"] == 1
    assert stats_without_wall(old) == stats_without_wall(fresh)
    for name in ("pareto.json", "best.json"):
        assert (old / name).read_bytes() == (fresh / name).read_bytes(), name


@pytest.mark.slow
def test_a_bad_config_aimed_at_an_existing_run_folder_leaves_it_intact(reference, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference("gpdqn"), run_dir)
    before = result_bytes(run_dir)
    done = train(run_dir, [*GPDQN_RUN, "evolution.mu=0"], ok=False)
    assert_one_line_error(done, "evolution.mu")
    assert run_dir.is_dir(), "the bad config deleted the existing run folder"
    assert result_bytes(run_dir) == before


@pytest.mark.slow
def test_a_checkpoint_is_parsed_never_evaluated(reference, tmp_path):
    run_dir = tmp_path / "run"
    shutil.copytree(reference("gpdqn"), run_dir)
    marker = tmp_path / "pwned"
    path = run_dir / "checkpoint.json"
    checkpoint = json.loads(path.read_text())
    checkpoint["population"][0]["trees"][0] = f"__import__('os').system('touch {marker}')"
    from gp_torchrl.run.checkpoint import content_hash

    checkpoint["sha256"] = content_hash(checkpoint)  # (re-hashed: the parser refuses it)
    path.write_text(json.dumps(checkpoint))
    before = result_bytes(run_dir)
    done = train(run_dir, GPDQN_RUN, ok=False, timeout=120)  # (the timeout: a hang guard)
    assert not marker.exists()
    assert_one_line_error(done, "__import__")
    assert result_bytes(run_dir) == before  # refused before any generation ran


# --- 2. determinism -------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "treegp", "lineargp"])
def test_same_seed_gives_identical_outputs_and_another_seed_does_not(algo, reference, tmp_path):
    from gp_torchrl.run.experiment import run

    reference_dir = reference(algo)
    again = tmp_path / "again"
    # another process than the reference's train.py (another hash seed), another folder
    run(compose_cfg(RUNS[algo]), again)
    assert stats_without_wall(again) == stats_without_wall(reference_dir)
    for name in ("pareto.json", "best.json"):
        assert (again / name).read_bytes() == (reference_dir / name).read_bytes(), name
    other = tmp_path / "seed1"
    run(compose_cfg([*RUNS[algo], "seed=1", "logger="]), other)
    assert stats_without_wall(other) != stats_without_wall(reference_dir)
    assert [r["generation"] for r in stats_without_wall(other)] == [
        r["generation"] for r in stats_without_wall(reference_dir)
    ]


def test_lane_seeds_are_distinct_reproducible_and_disjoint_across_base_seeds():
    assert lane_seeds(3, 4) == [3 * LANE_SEED_STRIDE + i for i in range(4)]
    assert lane_seeds(3, 4) == lane_seeds(3, 4)
    widest = LANE_SEED_STRIDE - 1
    first, second = lane_seeds(7, widest), lane_seeds(8, widest)
    assert len(set(first)) == widest and not set(first) & set(second)
    for bad in [(-1, 4), (0, 0), (0, LANE_SEED_STRIDE)]:
        with pytest.raises(ValueError):
            lane_seeds(*bad)

    env = make_lanes("CartPole-v1", 2, 3, seed=0, max_episode_steps=20)
    try:
        reseed(env, 5)
        start = env.reset()["observation"].clone()
        env.rand_step(env.reset())
        reseed(env, 5)
        assert torch.equal(env.reset()["observation"], start)  # reproducible
        reseed(env, 6)
        assert not torch.equal(env.reset()["observation"], start)
    finally:
        env.close()
    assert len({tuple(obs) for obs in start.reshape(-1, 4).tolist()}) == 6  # distinct lanes


def test_run_context_gives_every_call_its_own_seeds_and_the_final_one_apart():
    def context(seed):
        cfg = OmegaConf.create({"env": {"id": "CartPole-v1", "max_episode_steps": 20},
                                "device": "cpu", "seed": seed})
        return RunContext(cfg, 4, 2)

    runs = {}
    for seed in range(4):
        ctx = context(seed)
        runs[seed] = [ctx.next_seed() for _ in range(1000)]
        assert len(set(runs[seed])) == 1000 and ctx.totals["env_calls"] == 1000
        replay = context(seed)
        assert [replay.next_seed() for _ in range(1000)] == runs[seed]  # reproducible
        final = ctx.final_seed()
        assert final not in runs[seed]
        # no training call of any run seed, however many calls it makes, uses a final seed
        for other in range(4):
            lowest = context(other).next_seed()
            assert not lowest <= final < lowest + SEED_CALLS
    all_seeds = [s for seeds in runs.values() for s in seeds]
    assert len(set(all_seeds)) == len(all_seeds)  # runs of different seeds never share one

    ctx = context(0)
    ctx.totals["env_calls"] = SEED_CALLS - 1
    ctx.next_seed()
    with pytest.raises(RuntimeError):  # rather than run into the final seeds
        ctx.next_seed()

    # the lanes of successive calls start different episodes, a new context replays them
    def starts(ctx):
        return [ctx.lanes(2, 2).reset()["observation"].clone() for _ in range(3)]

    first, again = context(0), context(0)
    try:
        a, b = starts(first), starts(again)
    finally:
        first.close()
        again.close()
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not torch.equal(a[0], a[1]) and not torch.equal(a[1], a[2])


# --- 3. divergence --------------------------------------------------------------------------------
NORMAL = [
    ["add(mul(x2, 0.5), 0.25)", "sub(x3, 0.75)"],
    ["mul(x3, -0.3)", "add(x2, 0.1)"],
    ["dif(x0, x2, 0.2)", "sin(mul(x3, 0.9))"],
]
# Q(s, 0) = 1e30 (finite in float32): the TD error squared, ~1e56, overflows to inf at once
DIVERGING = ["1e30", "x0"]
BENIGN = {
    # the same tree shape and the same greedy actions (always 0): the same episode lengths
    "same_actions": ["0.5", "x0"],
    # a good fixed CartPole policy: much longer episodes than the diverging one's
    "longer_episodes": ["sub(x2, x2)", "add(x2, x3)"],
}


def train_batch(middle: list[str], buffer: str):
    from gp_torchrl.algorithms.dqn_training import (
        DQNSettings,
        ReplaySettings,
        TargetSettings,
        train_population,
    )

    random.seed(0)
    torch.manual_seed(0)
    pset = make_pset(4)
    texts = [NORMAL[0], middle, NORMAL[1], NORMAL[2]]
    population = [Individual(parse_tree(t, pset) for t in ind) for ind in texts]
    env = make_lanes("CartPole-v1", 4, 2, seed=7, max_episode_steps=50)
    try:
        return train_population(
            population, pset, env, train_episodes=3, dqn=DQNSettings(batch_size=16),
            replay=ReplaySettings(buffer, capacity=1000, warmup=16),
            target=TargetSettings("hard", interval=10),
        )
    finally:
        env.close()


@pytest.mark.parametrize(("buffer", "control"), [("none", "same_actions"),
                                                 ("individual", "same_actions"),
                                                 ("none", "longer_episodes")])
def test_a_diverging_individual_is_marked_and_leaves_the_others_untouched(buffer, control):
    bad = train_batch(DIVERGING, buffer)
    good = train_batch(BENIGN[control], buffer)
    assert bad.diverged.tolist() == [False, True, False, False]
    assert good.diverged.tolist() == [False, False, False, False]
    for i, initial in [(0, NORMAL[0]), (2, NORMAL[1]), (3, NORMAL[2])]:
        trained = to_string(bad.trained[i])
        assert trained != initial  # they did train
        assert trained == to_string(good.trained[i]), f"individual {i}"  # bit-identical
        assert torch.equal(bad.returns[i], good.returns[i])


@pytest.mark.slow
def test_a_run_with_a_diverging_individual_completes_and_leaves_it_out(tmp_path, monkeypatch):
    from gp_torchrl.algorithms import algorithm as gpdqn  # (TreeLoop draws the trees)
    from gp_torchrl.run.experiment import run

    real_init = gpdqn.init_population

    def with_a_diverging_individual(pset, *args, **kwargs):
        population = real_init(pset, *args, **kwargs)
        # complexity 2, the least there is: on the first front, unless something filters it
        population[0][:] = [parse_tree(text, pset) for text in DIVERGING]
        return population

    monkeypatch.setattr(gpdqn, "init_population", with_a_diverging_individual)
    run(compose_cfg([*GPDQN_RUN, "evolution.generations=3", "logger="]), tmp_path)

    rows = stats_rows(tmp_path)
    diverged = [int(r["diverged"]) for r in rows]
    assert diverged[0] == 1  # the injected one, counted
    assert diverged == sorted(diverged)
    for row in rows:
        assert DIVERGED_RETURN < float(row["best_return"]) < math.inf
    # the final population holds it, non-dominated: pareto.json must leave it out on purpose
    checkpoint = json.loads((tmp_path / "checkpoint.json").read_text())
    population = checkpoint["population"]
    for ind in population:
        ind["values"] = tuple(ind["fitness"])
    marked = [ind for ind in population if ind["fitness"][0] == DIVERGED_RETURN]
    assert marked, "the diverged individual did not stay in the population"
    front = non_dominated([ind["values"] for ind in population])
    assert any(ind["values"] in front for ind in marked)
    pareto = json.loads((tmp_path / "pareto.json").read_text())
    assert pareto
    for entry in pareto:
        assert all(entry["trees"] != ind["trees"] for ind in marked), entry["trees"]
        assert math.isfinite(entry["return_mean"])
    best = json.loads((tmp_path / "best.json").read_text())
    assert all(best["trees"] != ind["trees"] for ind in marked)
    for key in ("return_mean", "return_std", "fitness_return_mean"):
        assert math.isfinite(best[key]) and best[key] > DIVERGED_RETURN, key


def non_dominated(values: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """(return, complexity) pairs no other pair dominates (higher return, lower complexity)."""
    def dominates(a, b):
        return a[0] >= b[0] and a[1] <= b[1] and a != b

    return [v for v in values if not any(dominates(w, v) for w in values)]


# --- 4. soak --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_soak_300_generations_without_memory_growth(tmp_path):
    from gp_torchrl.run.experiment import run

    generations = 300
    cfg = compose_cfg([
        "evolution.mu=2", "evolution.lambda_=2", f"evolution.generations={generations}",
        "algo.train_episodes=1", "algo.eval_episodes=1", "algo.lanes_per_individual=1",
        "env.max_episode_steps=10", "final_eval_episodes=1", "logger=", "progress=false",
    ])
    page = os.sysconf("SC_PAGE_SIZE")
    rss = {}

    def progress(row):
        with open("/proc/self/statm") as f:
            rss[row["generation"]] = int(f.read().split()[1]) * page

    start = time.perf_counter()
    run(cfg, tmp_path, progress)
    elapsed = time.perf_counter() - start
    assert sorted(rss) == list(range(generations + 1))
    growth = rss[generations] / rss[50] - 1
    print(f"soak: {generations} generations in {elapsed:.1f} s, RSS {rss[50] / 2**20:.1f} MiB "
          f"at generation 50 -> {rss[generations] / 2**20:.1f} MiB ({100 * growth:+.2f} %)")
    assert growth < 0.10


def test_a_checkpoint_from_before_a_config_key_existed_resumes_only_under_its_old_value():
    """``algo.dqn.train_freq`` came after runs were made: a checkpoint config without it is the
    same run as train_freq 1 (what the code computed before), and another run for any other."""
    from gp_torchrl.run.checkpoint import run_config as _run_config

    cfg = compose_cfg([*GPDQN_RUN, "algo.dqn.train_freq=1"])  # (the tuned CartPole uses 8)
    old = OmegaConf.to_container(cfg, resolve=True)
    del old["algo"]["dqn"]["train_freq"]
    assert _run_config(old) == _run_config(cfg)
    cfg.algo.dqn.train_freq = 2
    assert _run_config(old) != _run_config(cfg)
    old["algo"]["dqn"]["train_freq"] = 2
    assert _run_config(old) == _run_config(cfg)
