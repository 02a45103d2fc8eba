"""One run of an algorithm from a Hydra config: env lanes, evolution loop, logging, output files.

``run(cfg, out_dir)`` is what ``scripts/train.py`` calls. It validates the config before any
work (a ``ConfigError`` with a one-line message), then runs the algorithm's generations
(``gpdqn.GPDQN``, ``treegp.TreeGP``, ``lineargp.LinearGP``, one at a time) and writes
``stats.csv``, ``pareto.json``, ``best.json`` and ``checkpoint.json`` into ``out_dir``.

Resume: after every generation ``checkpoint.json`` is written atomically (a temporary file, then
``os.replace``): the population, the counters and the random states of ``random``, numpy and
torch, as JSON. A run started on a folder that holds a checkpoint of the same config goes on
from that generation (``resume=false`` starts afresh); env lanes are reseeded from the run seed
and a call counter before every call, so the resumed run ends exactly as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import fcntl
import os
import random
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from deap import tools
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import get_logger

from gp_torchrl.algorithms.algorithm import DIVERGED_RETURN, Algorithm, RunContext
from gp_torchrl.algorithms.distill import Distill
from gp_torchrl.algorithms.gpdqn import GPDQN
from gp_torchrl.algorithms.treegp import TreeGP
from gp_torchrl.linear import LinearGP
from gp_torchrl.rl.assessment import assess
from gp_torchrl.rl.envs import make_lanes, reseed
from gp_torchrl.rl.teacher import TeacherError
from gp_torchrl.run.checkpoint import CHECKPOINT_VERSION, CheckpointError, check_fields, verify_hash
from gp_torchrl.run.checkpoint import dumps as dump_checkpoint
from gp_torchrl.run.checkpoint import parse as parse_checkpoint
from gp_torchrl.run.config import (
    ALGORITHM_SCHEMAS,
    ConfigError,
    ConstantSearchSettings,
    FinalSearchConfig,
    check_config,
    from_node,
)
from gp_torchrl.trees.export import atomic_write_bytes, save_individuals

__all__ = ["ConfigError", "STATS_COLUMNS", "run"]

STATS_COLUMNS = (
    "generation",
    "episodes",
    "frames",
    "best_return",
    "mean_return",
    "best_complexity",
    "mean_complexity",
    "diverged",
    "wall_s",
)


# --- validation ---------------------------------------------------------------------------------
def probe_env(env_id: str) -> tuple[int, int]:
    """(observation features, discrete actions) of a Gymnasium id, or a ConfigError.

    Every algorithm here picks among discrete actions (GP-DQN: argmax of the Q-trees; the
    baselines: a bool tree or argmax), so a continuous action space is refused."""
    try:
        env = gym.make(env_id)
    except Exception as error:  # gymnasium raises several kinds for unknown ids
        raise ConfigError(f"unknown environment {env_id!r}: {error}".splitlines()[0]) from None
    try:
        obs, act = env.observation_space, env.action_space
        if not isinstance(act, gym.spaces.Discrete):
            raise ConfigError(
                f"{env_id} has a {type(act).__name__} action space; gp_torchrl needs a Discrete "
                f"one"
            )
        if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
            raise ConfigError(f"{env_id} has the observation space {obs}; a flat Box is needed")
        return int(obs.shape[0]), int(act.n)
    finally:
        env.close()


def validate(cfg: DictConfig) -> None:
    """Check the whole config against the schema (gp_torchrl/run/config.py: every key's type and
    bounds, unknown keys, the device), the episode budget and the env, before any work
    (ConfigError, one line)."""
    check_config(cfg)
    if set(ALGORITHMS) != set(ALGORITHM_SCHEMAS):  # (an algorithm registered in one only)
        raise ConfigError(f"algorithms {sorted(ALGORITHMS)} and their config schemas "
                          f"{sorted(ALGORITHM_SCHEMAS)} differ")
    _check_episode_budget(cfg)
    try:
        probe_env(cfg.env.id)
    except ConfigError as error:
        raise ConfigError(f"env.id: {error}") from None


def _check_episode_budget(cfg: DictConfig) -> None:
    """``evolution.max_episodes`` (optional) must allow the initial population and at least one
    generation (when generations are asked for)."""
    budget = cfg.evolution.get("max_episodes")
    if budget is None:
        return
    needed = ALGORITHMS[cfg.algo.name].episodes_needed
    first = needed(cfg, 0) + (needed(cfg, 1) if cfg.evolution.generations > 0 else 0)
    if first > budget:
        raise ConfigError(
            f"evolution.max_episodes={budget} is too small: the initial population and one "
            f"generation (mu={cfg.evolution.mu}, lambda_={cfg.evolution.lambda_}) need {first} "
            f"episodes"
        )


# --- outputs ------------------------------------------------------------------------------------
def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


LOCK_NAME = "run.lock"


class RunFolderBusy(ConfigError):
    """Another process holds the run folder's lock."""


@contextlib.contextmanager
def run_folder_lock(out_dir: Path):
    """An exclusive ``fcntl.flock`` on ``out_dir/run.lock`` for the block, the holder's pid
    written in it, the file removed at the end. Held by a live process: :class:`RunFolderBusy`
    naming its pid, nothing touched. The kernel drops the lock of a process that dies (even by
    SIGKILL): the file it leaves does not block the next run."""
    path = out_dir / LOCK_NAME
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = ""
            for _ in range(20):  # (the holder writes its pid just after it takes the lock)
                holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
                if holder:
                    break
                time.sleep(0.05)
            os.close(fd)
            raise RunFolderBusy(
                f"{out_dir} is in use by another run (pid {holder or 'unknown'}, {LOCK_NAME}); "
                f"wait for it to end or use another run folder"
            ) from None
        try:  # the file locked is still the one at the path (not one a holder just removed)
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        path.unlink(missing_ok=True)  # (removed while still held, then released)
        os.close(fd)


class StatsWriter:
    """``stats.csv``: one row per generation (columns :data:`STATS_COLUMNS`).

    ``keep_until``: resume: keep the rows up to that generation (a row written after the last
    checkpoint, by a run killed before it saved that checkpoint, is dropped); None: start afresh.
    """

    def __init__(self, path: Path, keep_until: int | None = None):
        self.path = path
        rows = []
        if keep_until is not None and path.exists():
            try:  # (read whole before the file is rewritten: a bad one is left as it is)
                with path.open(newline="") as f:
                    rows = [r for r in csv.DictReader(f) if int(r["generation"]) <= keep_until]
                rows = [{c: r[c] for c in STATS_COLUMNS} for r in rows]
            except (ValueError, KeyError, TypeError, csv.Error, UnicodeDecodeError) as error:
                raise ConfigError(f"{path} is not a readable stats file ({error!r}); remove "
                                  f"the run folder or set resume=false") from None
        with path.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(STATS_COLUMNS)
            writer.writerows([r[c] for c in STATS_COLUMNS] for r in rows)

    def write(self, row: dict) -> None:
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row[c] for c in STATS_COLUMNS])


def make_logger(cfg: DictConfig, out_dir: Path):
    """The torchrl logger named by ``cfg.logger`` (csv, tensorboard, wandb; empty: none),
    writing under ``out_dir/logs``."""
    if not cfg.logger:
        return None
    return get_logger(cfg.logger, logger_name=str(out_dir), experiment_name="logs")


# --- checkpoint -----------------------------------------------------------------------------------
# keys that do not change what the generations compute: a finished run resumed with other values
# only redoes its final outputs (e.g. another final pick or more final episodes)
_NOT_GENERATIONS = ("progress", "resume", "final_eval_episodes", "logger", "algo.final_pick",
                    "algo.final_pick_share", "algo.final_pick_min_episodes", "final_prune",
                    "final_validation", "final_search",
                    "env.workers")  # (every W gives the same lanes: a run resumes on any W)


# the constant search's keys added after the search itself
_SEARCH_KEYS_ADDED_LATER = ("insert_rate", "shrink_rate", "mutants", "ties", "max_complexity",
                            "insert_grid")


# keys added to the config after runs were made, each with the value under which the code
# computes what it computed before the key existed: a checkpoint written before the key (so
# without it) resumes under that value, and only under that value
_ADDED_LATER = {
    "algo.dqn.train_freq": 1,
    "evolution.distinct_objectives": False,
    # (before the whole search: the searches of older checkpoints lack these six)
    "algo.constant_search.insert_rate": 0.0,
    "algo.constant_search.shrink_rate": 0.0,
    "algo.constant_search.mutants": 1,
    "algo.constant_search.ties": "accept",
    "algo.constant_search.max_complexity": None,
    "algo.constant_search.insert_grid": 0,
    "algo.constant_search": {key: value for key, value in  # top 0: off
                             dataclasses.asdict(ConstantSearchSettings()).items()
                             if key not in _SEARCH_KEYS_ADDED_LATER},
}


# the budgets: a run may resume under other values of these when they would have let it reach
# the checkpoint's generation (e.g. a finished run extended by more generations or frames): the
# generations it runs then are those of an uninterrupted run of the new budget
_BUDGETS = ("evolution.generations", "evolution.max_episodes", "evolution.max_frames")


def _without_nulls(node):
    """``node`` without its None-valued keys (an optional key added to the config later, left at
    None, does not make an older checkpoint another config's)."""
    if isinstance(node, dict):
        return {k: _without_nulls(v) for k, v in node.items() if v is not None}
    return node


def _run_config(cfg: DictConfig | dict, *, budgets: bool = True) -> dict:
    """The part of a config that decides what the generations compute (without the budgets
    unless ``budgets``)."""
    config = copy.deepcopy(cfg) if isinstance(cfg, dict) else OmegaConf.to_container(
        cfg, resolve=True)
    for key in _NOT_GENERATIONS + (() if budgets else _BUDGETS):
        node, last = _parent(config, key)
        node.pop(last, None)
    schema = ALGORITHM_SCHEMAS.get(config.get("algo", {}).get("name"))
    for schema_ in ALGORITHM_SCHEMAS.values():  # groups of other algorithms only (checkpoints
        for name in schema_.top_groups:          # of the baselines held buffer and target)
            if schema is not None and name not in schema.top_groups:
                config.pop(name, None)
    for key, neutral in _ADDED_LATER.items():
        node, last = _parent(config, key)
        if last in node and node[last] == neutral:
            del node[last]
    return _without_nulls(config)


def _parent(config: dict, key: str) -> tuple[dict, str]:
    """The dict that holds dotted ``key`` in ``config`` (an empty one where a part is missing),
    and the key's last part."""
    *path, last = key.split(".")
    node = config
    for part in path:
        node = node.get(part, {})
    return node, last


def _random_states() -> dict:
    # (nothing here draws from numpy's global generator: gymnasium lanes have their own)
    version, state, gauss = random.getstate()
    return {"python": [version, list(state), gauss], "torch": torch.get_rng_state().tolist()}


def _set_random_states(states: dict) -> None:
    version, state, gauss = states["python"]
    random.setstate((version, tuple(state), gauss))
    torch.set_rng_state(torch.tensor(states["torch"], dtype=torch.uint8))


def _read_checkpoint(path: Path, cfg: DictConfig) -> dict | None:
    """The checkpoint in ``path``, its fields checked (gp_torchrl/run/checkpoint.py) and its run
    that of ``cfg`` within its budgets; None when there is none; else a ConfigError."""
    if not path.exists():
        return None
    algorithm = ALGORITHMS[cfg.algo.name]
    try:
        checkpoint = parse_checkpoint(path.read_text(encoding="utf-8"))
        check_fields(checkpoint, mu=cfg.evolution.mu, state_keys=algorithm.state_keys,
                     state_required=algorithm.state_required)
    except (CheckpointError, UnicodeDecodeError) as error:
        raise ConfigError(
            f"{path} is not a readable checkpoint ({error}); remove it or set resume=false"
        ) from None
    try:
        same = _run_config(checkpoint["config"], budgets=False) == _run_config(cfg,
                                                                               budgets=False)
    except (AttributeError, TypeError, KeyError):  # (a config field of another shape)
        same = False
    if not same:
        raise ConfigError(
            f"{path.parent} holds a run of another config; use another run folder "
            f"(hydra.run.dir=...) or resume=false to overwrite it"
        )
    past = _past_budget(checkpoint, cfg)
    if past:
        raise ConfigError(
            f"{path.parent} holds a run past this config's budget ({past}); use another run "
            f"folder (hydra.run.dir=...) or resume=false to overwrite it"
        )
    return checkpoint


def _accept_checkpoint(path: Path, checkpoint: dict, algorithm: Algorithm) -> list:
    """The population of a checkpoint :func:`_read_checkpoint` read, parsed and fitted to
    ``algorithm``'s run, the algorithm's own state taken back, the content hash verified: all
    before anything of the run folder is touched (else a ConfigError)."""
    population = []
    for i, state in enumerate(checkpoint["population"]):
        try:  # parsed with the project's own parsers, never evaluated
            ind = algorithm.load(state)
            algorithm.check_loaded(ind)
        except (ValueError, KeyError, TypeError, IndexError) as error:
            raise ConfigError(
                f"{path} holds an unreadable population (population[{i}]: {error}); remove it "
                f"or set resume=false"
            ) from None
        population.append(ind)
    if checkpoint.get("algorithm") is not None:
        try:
            algorithm.restore_state(checkpoint["algorithm"], path.parent)
        except (ValueError, KeyError, TypeError, OSError) as error:
            raise ConfigError(f"{path} holds an unreadable algorithm state ({error}); remove "
                              f"it or set resume=false") from None
    try:
        verify_hash(checkpoint)
    except CheckpointError as error:
        raise ConfigError(f"{path} is not a readable checkpoint ({error}); remove it or set "
                          f"resume=false") from None
    return population


def _past_budget(checkpoint: dict, cfg: DictConfig) -> str | None:
    """Why ``cfg``'s budgets would not have let a run start the checkpoint's generation (None
    when they would). Frames are checked on the totals before that generation (in checkpoints
    since ``max_frames``; else on the totals after it, which is stricter)."""
    evo, generation = cfg.evolution, checkpoint["generation"]
    totals = checkpoint["totals"]
    before = checkpoint.get("totals_before", totals)
    if generation > evo.generations:
        return f"generation {generation} > evolution.generations={evo.generations}"
    max_episodes, max_frames = evo.get("max_episodes"), evo.get("max_frames")
    if max_episodes is not None and totals["episodes"] > max_episodes:
        return f"{totals['episodes']} episodes > evolution.max_episodes={max_episodes}"
    if max_frames is not None and before["frames"] >= max_frames:
        return (f"{before['frames']} frames before generation {generation} >= "
                f"evolution.max_frames={max_frames}")
    return None


# --- the run --------------------------------------------------------------------------------------
ALGORITHMS: dict[str, type[Algorithm]] = {"gpdqn": GPDQN, "treegp": TreeGP, "lineargp": LinearGP,
                                          "distill": Distill}


def _log_row(generation: int, population: list, totals: dict, wall_s: float) -> dict:
    best = max(population, key=lambda ind: (ind.fitness.values[0], -ind.fitness.values[1]))
    returns = [ind.fitness.values[0] for ind in population]
    return {
        "generation": generation,
        "episodes": totals["episodes"],
        "frames": totals["frames"],
        "best_return": best.fitness.values[0],
        # (diverged individuals, marked DIVERGED_RETURN, are counted in "diverged" instead)
        "mean_return": float(np.mean([r for r in returns if r > DIVERGED_RETURN] or [np.nan])),
        "best_complexity": int(best.fitness.values[1]),
        "mean_complexity": float(np.mean([ind.fitness.values[1] for ind in population])),
        "diverged": totals["diverged"],
        "wall_s": round(wall_s, 3),
    }


def _final_outputs(cfg: DictConfig, algorithm: Algorithm, population: list, out_dir: Path):
    """``pareto.json`` (the non-dominated set, each individual once) and ``best.json`` (the
    recommended individual, checked against the next fittest with ``final_validation`` if on,
    their constants searched first with ``final_search`` if on, pruned with ``final_prune`` if
    on, re-measured on ``final_eval_episodes`` fresh episodes; the episodes, frames and time of
    a search, a validation and a pruning are in their ``searched``, ``validated`` and ``pruned``
    records, not in ``stats.csv``)."""
    front = tools.sortNondominated(population, len(population), first_front_only=True)[0]
    front = sorted(front, key=lambda ind: (-ind.fitness.values[0], ind.fitness.values[1]))
    unique = {}
    for ind in front:  # copies of one individual (reproduction) are listed once
        if ind.fitness.values[0] > DIVERGED_RETURN:
            unique.setdefault(algorithm.key(ind), ind)
    save_individuals(out_dir / "pareto.json", [algorithm.entry(ind) for ind in unique.values()])
    best = algorithm.recommend(population)
    validated = searched = None
    validation = cfg.get("final_validation")
    validating = validation is not None and validation.candidates > 1
    candidates = [best]
    if validating:
        candidates = algorithm.final_candidates(population, best, validation.candidates,
                                                validation.pool)
    search = cfg.get("final_search")
    if search is not None and search.top > 0:
        before, start = dict(algorithm.ctx.totals), time.perf_counter()
        complexities = [int(algorithm.genome.complexity(ind)) for ind in candidates]
        candidates, changed = algorithm.search_final(
            candidates, from_node(FinalSearchConfig, search, "final_search"))
        best = candidates[0]
        searched = {
            "searched": min(search.top, len(candidates)), "changed": changed,
            "complexities_before": complexities,
            "complexities": [int(algorithm.genome.complexity(ind)) for ind in candidates],
            "episodes": algorithm.ctx.totals["episodes"] - before["episodes"],
            "frames": algorithm.ctx.totals["frames"] - before["frames"],
            "wall_s": round(time.perf_counter() - start, 3),
        }
    if validating:
        before, start = dict(algorithm.ctx.totals), time.perf_counter()
        rank, mean, means = 0, None, []  # a pick alone is not run
        if len(candidates) > 1:
            best, rank, mean, means = algorithm.validate(candidates, validation.episodes,
                                                         validation.tolerance,
                                                         validation.min_return)
        validated = {
            "candidates": len(candidates), "rank": rank, "return_mean": mean,
            "means": means, "complexities": [int(ind.fitness.values[1]) for ind in candidates],
            "episodes": algorithm.ctx.totals["episodes"] - before["episodes"],
            "frames": algorithm.ctx.totals["frames"] - before["frames"],
            "wall_s": round(time.perf_counter() - start, 3),
        }
    extra = {"fitness_return_mean": best.fitness.values[0]}
    if searched is not None:
        extra["searched"] = searched
    if validated is not None:
        extra["validated"] = validated
    prune = cfg.get("final_prune")
    if prune is not None and prune.episodes > 0:
        before, start = dict(algorithm.ctx.totals), time.perf_counter()
        complexity = best.complexity
        best, steps = algorithm.prune(best, prune.episodes, prune.max_steps)
        extra["pruned"] = {
            "from_complexity": int(complexity), "steps": steps,
            "episodes": algorithm.ctx.totals["episodes"] - before["episodes"],
            "frames": algorithm.ctx.totals["frames"] - before["frames"],
            "wall_s": round(time.perf_counter() - start, 3),
        }
    entry = algorithm.entry(best, **extra)
    if cfg.final_eval_episodes > 0:
        lanes = min(cfg.final_eval_episodes, 50)
        env = make_lanes(cfg.env.id, 1, lanes, seed=0, max_episode_steps=cfg.env.max_episode_steps)
        reseed(env, algorithm.ctx.final_seed())  # seeds disjoint from every training call
        recorder = algorithm.final_recorder()
        result = assess(env, algorithm.policy([best]), cfg.final_eval_episodes, observe=recorder)
        env.close()
        returns = result.returns[0].tolist()
        entry.update(return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
                     episodes=len(returns))
        entry.update(algorithm.final_report(best, recorder))
    else:
        entry.update(algorithm.final_report(best, None))
    save_individuals(out_dir / "best.json", entry)
    return entry


def run(cfg: DictConfig, out_dir: str | Path, progress: Callable | None = None) -> dict:
    """Validate ``cfg``, seed everything, and run ``cfg.algo.name`` writing into ``out_dir``
    (resuming from ``out_dir/checkpoint.json`` when it holds a run of the same config)."""
    validate(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with run_folder_lock(out_dir):  # one writer per run folder, taken before anything is written
        return _run(cfg, out_dir, progress)


def _run(cfg: DictConfig, out_dir: Path, progress: Callable | None) -> dict:
    checkpoint_path = out_dir / "checkpoint.json"
    torch.set_num_threads(int(cfg.threads))
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    ctx = RunContext(cfg, *probe_env(cfg.env.id), out_dir=out_dir)
    checkpoint = _read_checkpoint(checkpoint_path, cfg) if cfg.get("resume", True) else None
    try:  # (distill: its teacher, loaded from the run folder or trained and saved there)
        algorithm = ALGORITHMS[cfg.algo.name](cfg, ctx)
    except TeacherError as error:  # (a teacher below its target, or unreadable)
        raise ConfigError(str(error)) from None
    loaded = None if checkpoint is None else _accept_checkpoint(checkpoint_path, checkpoint,
                                                                algorithm)
    # the checkpoint is accepted (or there is none): from here on the run folder is written
    if loaded is None:
        first, wall_before = 0, 0.0
        stats = StatsWriter(out_dir / "stats.csv")
    else:
        population = loaded
        first, wall_before = checkpoint["generation"] + 1, checkpoint["wall_s"]
        stats = StatsWriter(out_dir / "stats.csv", keep_until=checkpoint["generation"])
        ctx.totals.update(checkpoint["totals"])
        _set_random_states(checkpoint["random"])
    logger = make_logger(cfg, out_dir)
    start = time.perf_counter()
    row = None
    max_episodes = cfg.evolution.get("max_episodes")
    max_frames = cfg.evolution.get("max_frames")
    for generation in range(first, cfg.evolution.generations + 1):
        need = algorithm.episodes_needed(cfg, generation)
        if max_episodes is not None and ctx.totals["episodes"] + need > max_episodes:
            break  # the episode budget would be exceeded: stop after the last full generation
        if max_frames is not None and ctx.totals["frames"] >= max_frames:
            break  # the frame budget is spent (the generation that crossed it ran in full)
        totals_before = dict(ctx.totals)
        if generation == 0:
            population = algorithm.initial_population()
        else:
            population = algorithm.next_generation(population, generation)
        wall_s = wall_before + time.perf_counter() - start
        row = _log_row(generation, population, ctx.totals, wall_s)
        stats.write(row)
        if logger is not None:  # torchrl logger, namespaced, x-axis: cumulative episodes
            for key in ("best_return", "mean_return", "best_complexity", "frames", "diverged"):
                logger.log_scalar(f"train/{key}", float(row[key]), step=row["episodes"])
            logger.log_scalar("time/wall_s", row["wall_s"], step=row["episodes"])
        checkpoint = {
            "version": CHECKPOINT_VERSION,
            "config": _run_config(cfg),
            "generation": generation,
            "wall_s": wall_s,
            "totals": dict(ctx.totals),
            "totals_before": totals_before,
            "random": _random_states(),
            "population": [algorithm.save(ind) for ind in population],
        }
        state = algorithm.checkpoint_state(out_dir, generation)
        if state is not None:
            checkpoint["algorithm"] = state
        _atomic_write_text(checkpoint_path, dump_checkpoint(checkpoint))
        if progress is not None:
            progress(row)
    best = _final_outputs(cfg, algorithm, population, out_dir)
    ctx.close()
    return {"stats": row, "best": best}
