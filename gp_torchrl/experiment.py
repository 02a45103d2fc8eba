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

import copy
import csv
import dataclasses
import json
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

from gp_torchrl.algorithm import DIVERGED_RETURN, Algorithm, RunContext
from gp_torchrl.constant_search import ConstantSearchSettings, constant_search_settings
from gp_torchrl.envs import assess, make_lanes, reseed
from gp_torchrl.export import save_individuals
from gp_torchrl.gpdqn import GPDQN, dqn_settings
from gp_torchrl.lineargp import LinearGP, make_spec, make_toolbox
from gp_torchrl.primitives import resolve_names
from gp_torchrl.reevaluation import reevaluation_settings
from gp_torchrl.treegp import TreeGP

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
CHECKPOINT_VERSION = 1


class ConfigError(ValueError):
    """A configuration that cannot work, reported before any work starts."""


# --- validation ---------------------------------------------------------------------------------
def _integer(cfg: DictConfig, key: str, minimum: int = 1) -> None:
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ConfigError(f"{key} must be an integer >= {minimum}, got {value!r}")


def _probability(cfg: DictConfig, key: str) -> None:
    value = OmegaConf.select(cfg, key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise ConfigError(f"{key} must be a number in [0, 1], got {value!r}")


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


# every key the code reads, per config node: any other key is a ConfigError (a key that no code
# reads would silently do nothing)
_TREE_ALGO = {"name", "primitives", "constant_range", "constant_mutation_rate", "constant_sigma"}
_BASELINE = {"reevaluation", "constant_search", "final_pick", "final_pick_share",
             "final_pick_min_episodes"}
KNOWN_KEYS = {
    "": {"env", "algo", "buffer", "target", "seed", "device", "final_eval_episodes", "threads",
         "progress", "logger", "evolution", "resume", "final_prune", "final_validation"},
    "final_prune": {"episodes", "max_steps"},
    "final_validation": {"candidates", "episodes"},
    "env": {"name", "id", "max_episode_steps", "workers"},
    "evolution": {"mu", "lambda_", "generations", "max_episodes", "max_frames", "cxpb", "mutpb",
                  "height_limit", "init_min_depth", "init_max_depth", "distinct_objectives"},
    "algo@gpdqn": _TREE_ALGO | {"train_episodes", "eval_episodes", "lanes_per_individual",
                                "lane_pool", "train_survivors", "reassess_episodes", "lamarckian",
                                "constant_relative", "constant_search", "dqn"},
    "algo@treegp": _TREE_ALGO | _BASELINE | {"node_replacement_rate"},
    "algo@lineargp": _BASELINE | {"name", "operators", "calculation_registers", "constants",
                                  "init_min_length", "init_max_length", "max_length",
                                  "tournament_size", "mutation"},
}


def _check_keys(cfg: DictConfig) -> None:
    nodes = {"": cfg, "env": cfg.env, "evolution": cfg.evolution,
             f"algo@{cfg.algo.name}": cfg.algo, "final_prune": cfg.get("final_prune") or {},
             "final_validation": cfg.get("final_validation") or {}}
    for name, node in nodes.items():
        known = KNOWN_KEYS[name]
        unknown = sorted(set(node.keys()) - known)
        if unknown:
            where = name.split("@")[0] or "the top level"
            raise ConfigError(f"unknown key(s) {unknown} in {where}; known: {sorted(known)}")


def _check_primitives(cfg: DictConfig) -> None:
    names = cfg.algo.primitives
    try:
        resolve_names(names if isinstance(names, str) else list(names))
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _check_gpdqn(cfg: DictConfig) -> None:
    for key in ("algo.lanes_per_individual", "algo.train_episodes", "algo.eval_episodes"):
        _integer(cfg, key)
    if OmegaConf.select(cfg, "algo.dqn.train_freq") is not None:  # (older configs lack it)
        _integer(cfg, "algo.dqn.train_freq")
    if cfg.algo.get("lane_pool") is not None:
        _integer(cfg, "algo.lane_pool")
        if str(cfg.get("device", "cpu")) != "cpu":
            raise ConfigError("algo.lane_pool runs on the CPU only (device=cpu)")
    if cfg.buffer.mode not in ("none", "individual", "shared"):
        raise ConfigError(f"unknown buffer mode {cfg.buffer.mode!r}: none, individual or shared")
    if cfg.target.mode not in ("hard", "soft"):
        raise ConfigError(f"unknown target mode {cfg.target.mode!r}: hard or soft")
    if cfg.algo.get("reassess_episodes") is not None:
        _integer(cfg, "algo.reassess_episodes", minimum=0)
        if cfg.algo.reassess_episodes > 0 and cfg.algo.train_survivors:
            raise ConfigError("algo.reassess_episodes needs train_survivors=false (trained "
                              "survivors are assessed afresh every generation)")
    try:
        dqn_settings(cfg)
    except (KeyError, TypeError) as error:
        raise ConfigError(str(error).strip("'\"")) from None


def _check_baseline(cfg: DictConfig) -> None:
    try:
        reevaluation_settings(cfg.algo.reevaluation)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"algo.reevaluation: {error}") from None
    share = cfg.algo.final_pick_share
    if not (isinstance(share, int | float) and 0 < share <= 1):
        raise ConfigError(f"algo.final_pick_share must be in (0, 1], got {share!r}")
    if cfg.algo.final_pick not in ("videau", "best"):
        raise ConfigError(f"unknown algo.final_pick {cfg.algo.final_pick!r}: videau or best")
    _integer(cfg, "algo.final_pick_min_episodes")


def _check_lineargp(cfg: DictConfig) -> None:
    algo = cfg.algo
    if cfg.evolution.cxpb != 0:
        raise ConfigError("Linear GP is mutation only: set evolution.cxpb=0")
    if cfg.evolution.get("distinct_objectives", False):
        raise ConfigError("evolution.distinct_objectives is for NSGA-II (gpdqn, treegp); Linear "
                          "GP chooses its survivors by tournaments")
    for key in ("algo.calculation_registers", "algo.init_min_length", "algo.init_max_length",
                "algo.max_length", "algo.tournament_size"):
        _integer(cfg, key)
    if not algo.init_min_length <= algo.init_max_length <= algo.max_length:
        raise ConfigError("need algo.init_min_length <= init_max_length <= max_length")
    try:  # the spec checks ops, registers and constants; the toolbox the mutation keys
        spec = make_spec(2, 2, ops=algo.operators if isinstance(algo.operators, str)
                         else tuple(algo.operators), n_calc=algo.calculation_registers,
                         constants=tuple(algo.constants), max_length=algo.max_length)
        make_toolbox(spec, **OmegaConf.to_container(algo.mutation, resolve=True))
    except (TypeError, ValueError) as error:
        raise ConfigError(f"algo: {error}".splitlines()[0]) from None


def _check_device(cfg: DictConfig) -> None:
    """``device``: cpu, or cuda (cuda:N) where torch sees a CUDA GPU."""
    device = str(cfg.get("device", "cpu"))
    try:
        kind = torch.device(device).type
    except (RuntimeError, ValueError):
        raise ConfigError(f"unknown device {device!r}: cpu or cuda") from None
    if kind == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={device} needs a CUDA GPU, and torch sees none on this "
                          f"machine (torch.cuda.is_available() is False): use device=cpu")
    if kind not in ("cpu", "cuda"):
        raise ConfigError(f"unknown device {device!r}: cpu or cuda")


def validate(cfg: DictConfig) -> None:
    """Check the names, keys and sizes that cannot work, before any work (ConfigError)."""
    if cfg.algo.name not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {cfg.algo.name!r}; known: {sorted(ALGORITHMS)}")
    _check_keys(cfg)
    for key in ("evolution.mu", "evolution.lambda_"):
        _integer(cfg, key)
    for key in ("evolution.generations", "final_eval_episodes", "seed"):
        _integer(cfg, key, minimum=0)
    if cfg.get("final_prune") is not None:
        _integer(cfg, "final_prune.episodes", minimum=0)
        _integer(cfg, "final_prune.max_steps")
    if cfg.get("final_validation") is not None:
        _integer(cfg, "final_validation.candidates", minimum=0)
        _integer(cfg, "final_validation.episodes")
    _integer(cfg, "threads")
    if cfg.env.get("workers") is not None:
        _integer(cfg, "env.workers")
    _check_device(cfg)
    evo = cfg.evolution
    _probability(cfg, "evolution.cxpb")
    _probability(cfg, "evolution.mutpb")
    if evo.cxpb + evo.mutpb > 1:
        raise ConfigError(
            f"evolution.cxpb + mutpb must be at most 1, got {evo.cxpb} + {evo.mutpb}"
        )
    if evo.cxpb > 0 and evo.mu < 2:
        raise ConfigError("crossover needs at least 2 parents: set evolution.mu >= 2 or cxpb=0")
    if cfg.logger not in ("csv", "tensorboard", "wandb", "", None):
        raise ConfigError(f"unknown logger {cfg.logger!r}: csv, tensorboard, wandb or ''")
    if cfg.algo.name in ("gpdqn", "treegp"):
        _check_primitives(cfg)
        for key in ("evolution.height_limit", "evolution.init_min_depth"):
            _integer(cfg, key, minimum=0)
        if evo.init_max_depth < evo.init_min_depth:
            raise ConfigError("evolution.init_max_depth must be >= init_min_depth")
    try:
        search = constant_search_settings(cfg.algo.get("constant_search"))
    except (TypeError, ValueError) as error:
        raise ConfigError(f"algo.constant_search: {error}") from None
    if search.insert_grid and cfg.algo.name != "lineargp":
        raise ConfigError("algo.constant_search.insert_grid is Linear GP's (its inserted "
                          "constant registers); trees have none: set it to 0")
    if cfg.algo.name == "gpdqn":
        _check_gpdqn(cfg)
    else:
        _check_baseline(cfg)
    if cfg.algo.name == "lineargp":
        _check_lineargp(cfg)
    _check_episode_budget(cfg)
    if cfg.evolution.get("max_frames") is not None:
        _integer(cfg, "evolution.max_frames")
    probe_env(cfg.env.id)


def _check_episode_budget(cfg: DictConfig) -> None:
    """``evolution.max_episodes`` (optional) must allow the initial population and at least one
    generation (when generations are asked for)."""
    budget = cfg.evolution.get("max_episodes")
    if budget is None:
        return
    _integer(cfg, "evolution.max_episodes")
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
    """Write ``text`` to a temporary file beside ``path``, fsync it, then rename it over
    ``path``: a kill at any moment leaves either the old file or the new one."""
    tmp = path.with_name(f".{path.name}.tmp")
    with tmp.open("w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class StatsWriter:
    """``stats.csv``: one row per generation (columns :data:`STATS_COLUMNS`).

    ``keep_until``: resume: keep the rows up to that generation (a row written after the last
    checkpoint, by a run killed before it saved that checkpoint, is dropped); None: start afresh.
    """

    def __init__(self, path: Path, keep_until: int | None = None):
        self.path = path
        rows = []
        if keep_until is not None and path.exists():
            with path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["generation"]) <= keep_until]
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
                    "final_validation",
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


def _load_checkpoint(path: Path, cfg: DictConfig) -> dict | None:
    """The checkpoint in ``path`` if it belongs to a run of ``cfg`` (else ConfigError)."""
    if not path.exists():
        return None
    try:
        checkpoint = json.loads(path.read_text())
        if checkpoint["version"] != CHECKPOINT_VERSION:
            raise ValueError(f"version {checkpoint['version']}, expected {CHECKPOINT_VERSION}")
    except (ValueError, KeyError, TypeError) as error:
        raise ConfigError(
            f"{path} is not a readable checkpoint ({error}); remove it or set resume=false"
        ) from None
    if _run_config(checkpoint["config"], budgets=False) != _run_config(cfg, budgets=False):
        raise ConfigError(
            f"{path.parent} holds a run of another config; use another run folder "
            f"(hydra.run.dir=...) or resume=false to overwrite it"
        )
    try:
        past = _past_budget(checkpoint, cfg)
    except (KeyError, TypeError) as error:
        raise ConfigError(
            f"{path} is not a readable checkpoint ({error!r}); remove it or set resume=false"
        ) from None
    if past:
        raise ConfigError(
            f"{path.parent} holds a run past this config's budget ({past}); use another run "
            f"folder (hydra.run.dir=...) or resume=false to overwrite it"
        )
    return checkpoint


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
ALGORITHMS: dict[str, type[Algorithm]] = {"gpdqn": GPDQN, "treegp": TreeGP, "lineargp": LinearGP}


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
    pruned with ``final_prune`` if on, re-measured on ``final_eval_episodes`` fresh episodes; the
    episodes, frames and time of a validation and of a pruning are in their ``validated`` and
    ``pruned`` records, not in ``stats.csv``)."""
    front = tools.sortNondominated(population, len(population), first_front_only=True)[0]
    front = sorted(front, key=lambda ind: (-ind.fitness.values[0], ind.fitness.values[1]))
    unique = {}
    for ind in front:  # copies of one individual (reproduction) are listed once
        if ind.fitness.values[0] > DIVERGED_RETURN:
            unique.setdefault(algorithm.key(ind), ind)
    save_individuals(out_dir / "pareto.json", [algorithm.entry(ind) for ind in unique.values()])
    best = algorithm.recommend(population)
    validated = None
    validation = cfg.get("final_validation")
    if validation is not None and validation.candidates > 1:
        before, start = dict(algorithm.ctx.totals), time.perf_counter()
        candidates = algorithm.final_candidates(population, best, validation.candidates)
        rank, mean = 0, None  # a pick alone is not run
        if len(candidates) > 1:
            best, rank, mean = algorithm.validate(candidates, validation.episodes)
        validated = {
            "candidates": len(candidates), "rank": rank, "return_mean": mean,
            "episodes": algorithm.ctx.totals["episodes"] - before["episodes"],
            "frames": algorithm.ctx.totals["frames"] - before["frames"],
            "wall_s": round(time.perf_counter() - start, 3),
        }
    extra = {"fitness_return_mean": best.fitness.values[0]}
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
        result = assess(env, algorithm.policy([best]), cfg.final_eval_episodes)
        env.close()
        returns = result.returns[0].tolist()
        entry.update(return_mean=float(np.mean(returns)), return_std=float(np.std(returns)),
                     episodes=len(returns))
    save_individuals(out_dir / "best.json", entry)
    return entry


def run(cfg: DictConfig, out_dir: str | Path, progress: Callable | None = None) -> dict:
    """Validate ``cfg``, seed everything, and run ``cfg.algo.name`` writing into ``out_dir``
    (resuming from ``out_dir/checkpoint.json`` when it holds a run of the same config)."""
    validate(cfg)
    out_dir = Path(out_dir)
    checkpoint_path = out_dir / "checkpoint.json"
    checkpoint = _load_checkpoint(checkpoint_path, cfg) if cfg.get("resume", True) else None
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(cfg.threads))
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)

    ctx = RunContext(cfg, *probe_env(cfg.env.id))
    algorithm = ALGORITHMS[cfg.algo.name](cfg, ctx)
    logger = make_logger(cfg, out_dir)
    if checkpoint is None:
        first, wall_before = 0, 0.0
        stats = StatsWriter(out_dir / "stats.csv")
    else:
        first, wall_before = checkpoint["generation"] + 1, checkpoint["wall_s"]
        stats = StatsWriter(out_dir / "stats.csv", keep_until=checkpoint["generation"])
        try:  # parsed with the project's own parsers, never evaluated
            ctx.totals.update(checkpoint["totals"])
            population = [algorithm.load(state) for state in checkpoint["population"]]
            _set_random_states(checkpoint["random"])
        except (ValueError, KeyError, TypeError, IndexError) as error:
            raise ConfigError(
                f"{checkpoint_path} holds an unreadable population ({error}); remove it or set "
                f"resume=false"
            ) from None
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
        _atomic_write_text(checkpoint_path, json.dumps(checkpoint))
        if progress is not None:
            progress(row)
    best = _final_outputs(cfg, algorithm, population, out_dir)
    ctx.close()
    return {"stats": row, "best": best}
