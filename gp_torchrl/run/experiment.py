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
import csv
import fcntl
import os
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig
from torchrl.record.loggers import get_logger

from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.algorithms.algorithm import DIVERGED_RETURN, EvolutionConfig, RunContext
from gp_torchrl.rl.env_config import EnvConfig, probe
from gp_torchrl.rl.teacher import TeacherError
from gp_torchrl.run.checkpoint import (
    CHECKPOINT_VERSION,
    accept_checkpoint,
    random_states,
    read_checkpoint,
    run_config,
    set_random_states,
)
from gp_torchrl.run.checkpoint import dumps as dump_checkpoint
from gp_torchrl.run.config import (
    SEED_LIMIT,
    ConfigError,
    Schema,
    all_rows,
    check_config,
    group,
    key,
    markdown_table,
)
from gp_torchrl.run.files import UnsafePath, atomic_write_bytes, links_in, open_fd, open_text
from gp_torchrl.run.final import (
    FinalPruneConfig,
    FinalSearchConfig,
    FinalValidationConfig,
    final_outputs,
)

__all__ = ["ConfigError", "RunConfig", "STATS_COLUMNS", "run", "validate"]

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


# --- the top level of the config -------------------------------------------------------------
@dataclass
class RunConfig(Schema):
    """The top level (conf/config.yaml). ``algo`` is checked against the schema of the algorithm
    it names (``gp_torchrl.algorithms.ALGORITHMS``), and the top-level groups that schema names
    in ``top_groups`` (e.g. buffer, target)."""

    seed: int = key(0, "seed of random, torch and the env lanes", "int", low=0,
                    high=SEED_LIMIT, high_open=True)
    device: str = key("cpu", "torch device of the trees: cpu, cuda or cuda:N (a GPU that this "
                      "machine has)", "str")
    final_eval_episodes: int = key(100, "best.json re-measured on this many fresh episodes",
                                   "int", low=0)
    threads: int = key(1, "torch.set_num_threads", "int", low=1)
    progress: bool = key(True, "a progress bar per run", "bool")
    logger: str | None = key("csv", "torchrl logger: csv, tensorboard, wandb or '' (none)",
                             "str", choices=("csv", "tensorboard", "wandb", ""), null=True)
    resume: bool = key(True, "go on from checkpoint.json of the same config", "bool")
    env: EnvConfig = group(EnvConfig, "the environment (conf/env/)")
    evolution: EvolutionConfig = group(EvolutionConfig, "the population loop")
    final_prune: FinalPruneConfig | None = group(FinalPruneConfig, "best.json's pick pruned",
                                                 null=True)
    final_validation: FinalValidationConfig | None = group(
        FinalValidationConfig, "best.json's pick validated", null=True)
    final_search: FinalSearchConfig | None = group(
        FinalSearchConfig, "the final candidates' constants searched", null=True)


def config_rows() -> dict[str, dict]:
    """Every key of the run config, with every algorithm's (``run.config.all_rows``)."""
    return all_rows(RunConfig, ALGORITHMS)


def config_table() -> str:
    """docs/configuration.md's table of every key (a test keeps the doc current)."""
    return markdown_table(config_rows())


# --- validation ---------------------------------------------------------------------------------
def validate(cfg: DictConfig) -> None:
    """Check the whole config against the schema (gp_torchrl/run/config.py: every key's type and
    bounds, unknown keys, the device), the episode budget and the env, before any work
    (ConfigError, one line)."""
    check_config(cfg, RunConfig, ALGORITHMS)
    _check_episode_budget(cfg)
    try:
        spaces = probe(cfg.env.id)
    except ConfigError as error:
        raise ConfigError(f"env.id: {error}") from None
    algorithm = ALGORITHMS[cfg.algo.name]
    if spaces.continuous and not algorithm.box_actions:
        takes = ", ".join(name for name, cls in ALGORITHMS.items() if cls.box_actions)
        raise ConfigError(f"env.id: {cfg.env.id} has a Box action space of {spaces.n_actions} "
                          f"dimension(s); algo={cfg.algo.name} needs discrete actions (Box "
                          f"actions: algo={takes})")
    algorithm.check_spaces(cfg, spaces)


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
        try:  # (never through a link: run/files.open_fd)
            fd = open_fd(path, os.O_RDWR | os.O_CREAT, 0o644)
        except UnsafePath as error:
            raise ConfigError(str(error)) from None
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

    def __init__(self, path: Path, keep_until: int | None = None,
                 rows: list[dict] | None = None):
        self.path = path
        if rows is None:
            rows = [] if keep_until is None else self.kept_rows(path, keep_until)
        with open_text(path, "w", newline="") as f:  # (never through a link: run/files.py)
            writer = csv.writer(f)
            writer.writerow(STATS_COLUMNS)
            writer.writerows([r[c] for c in STATS_COLUMNS] for r in rows)

    @staticmethod
    def kept_rows(path: Path, keep_until: int) -> list[dict]:
        """The rows of ``path`` up to generation ``keep_until`` (read whole before the file is
        rewritten: part of the acceptance step; a bad file is a ConfigError, left as it is)."""
        if not path.exists() and not path.is_symlink():
            return []
        try:
            with open_text(path, "r", newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["generation"]) <= keep_until]
            return [{c: r[c] for c in STATS_COLUMNS} for r in rows]
        except (ValueError, KeyError, TypeError, csv.Error, UnicodeDecodeError) as error:
            raise ConfigError(f"{path} is not a readable stats file ({error!r}); remove "
                              f"the run folder or set resume=false") from None

    def write(self, row: dict) -> None:
        with open_text(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row[c] for c in STATS_COLUMNS])


def make_logger(cfg: DictConfig, out_dir: Path):
    """The torchrl logger named by ``cfg.logger`` (csv, tensorboard, wandb; empty: none),
    writing under ``out_dir/logs``."""
    if not cfg.logger:
        return None
    return get_logger(cfg.logger, logger_name=str(out_dir), experiment_name="logs")


# --- the run --------------------------------------------------------------------------------------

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


def run(cfg: DictConfig, out_dir: str | Path, progress: Callable | None = None,
        accepted: Callable[[], None] | None = None) -> dict:
    """Validate ``cfg``, seed everything, and run ``cfg.algo.name`` writing into ``out_dir``
    (resuming from ``out_dir/checkpoint.json`` when it holds a run of the same config).

    ``accepted``: called once the run folder is accepted (:func:`_run`'s acceptance step),
    before the first file of the run is written (``scripts/train.py`` writes its record of the
    command, ``.hydra/``, there: a refused command leaves the folder's earlier record as it was).
    """
    validate(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    links = links_in(out_dir)
    if links:  # (before the lock: run.lock itself may be one)
        raise ConfigError(f"{out_dir} holds symbolic links ({', '.join(links[:5])}): a run "
                          f"folder's files are never written or read through a link; remove them")
    with run_folder_lock(out_dir):  # one writer per run folder, taken before anything is written
        return _run(cfg, out_dir, progress, accepted)


def _run(cfg: DictConfig, out_dir: Path, progress: Callable | None,
         accepted: Callable[[], None] | None = None) -> dict:
    """The acceptance step, then the generations. Acceptance: the checkpoint read and checked
    whole (strict JSON, every field, the config, the content hash, the algorithm's state file
    and its hash: ``checkpoint.read_checkpoint``) before the algorithm is built; built (it
    writes nothing), the population parsed and fitted to it (``accept_checkpoint``); only then
    ``Algorithm.prepare`` (distill: its teacher loaded from the run folder, or trained and
    saved there). Nothing of the run folder is written before the checkpoint's content is known
    good."""
    checkpoint_path = out_dir / "checkpoint.json"
    torch.set_num_threads(int(cfg.threads))
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    spaces = probe(cfg.env.id)
    ctx = RunContext(cfg, spaces.n_inputs, spaces.n_actions, out_dir=out_dir, spaces=spaces)
    checkpoint = read_checkpoint(checkpoint_path, cfg) if cfg.get("resume", True) else None
    algorithm = ALGORITHMS[cfg.algo.name](cfg, ctx)  # (writes nothing)
    loaded = None if checkpoint is None else accept_checkpoint(checkpoint_path, checkpoint,
                                                                algorithm)
    kept = None if loaded is None else StatsWriter.kept_rows(out_dir / "stats.csv",
                                                             checkpoint["generation"])
    try:  # (distill: its teacher, loaded from the run folder or trained and saved there)
        algorithm.prepare()
    except TeacherError as error:  # (a teacher below its target, or unreadable)
        raise ConfigError(str(error)) from None
    # the checkpoint is accepted (or there is none): from here on the run folder is written
    if accepted is not None:
        accepted()
    if loaded is None:
        first, wall_before = 0, 0.0
        stats = StatsWriter(out_dir / "stats.csv")
    else:
        population = loaded
        first, wall_before = checkpoint["generation"] + 1, checkpoint["wall_s"]
        stats = StatsWriter(out_dir / "stats.csv", rows=kept)
        ctx.totals.update(checkpoint["totals"])
        set_random_states(checkpoint["random"])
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
            for name in ("best_return", "mean_return", "best_complexity", "frames", "diverged"):
                logger.log_scalar(f"train/{name}", float(row[name]), step=row["episodes"])
            logger.log_scalar("time/wall_s", row["wall_s"], step=row["episodes"])
        checkpoint = {
            "version": CHECKPOINT_VERSION,
            "config": run_config(cfg),
            "generation": generation,
            "wall_s": wall_s,
            "totals": dict(ctx.totals),
            "totals_before": totals_before,
            "random": random_states(),
            "population": [algorithm.save(ind) for ind in population],
        }
        state = algorithm.checkpoint_state(out_dir, generation)
        if state is not None:
            checkpoint["algorithm"] = state
        _atomic_write_text(checkpoint_path, dump_checkpoint(checkpoint))
        if progress is not None:
            progress(row)
    best = final_outputs(cfg, algorithm, population, out_dir)
    ctx.close()
    return {"stats": row, "best": best}
