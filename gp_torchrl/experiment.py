"""One run of an algorithm from a Hydra config: env lanes, evolution loop, logging, output files.

``run(cfg, out_dir)`` is what ``scripts/train.py`` calls. It validates the config before any
work (a ``ConfigError`` with a one-line message), then runs the algorithm's generations and writes
``stats.csv``, ``pareto.json``, ``best.json`` and ``checkpoint.json`` into ``out_dir``.
"""

from __future__ import annotations

import csv
import json
import math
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

from gp_torchrl.actors import make_q_actor
from gp_torchrl.envs import assess, make_lanes
from gp_torchrl.evolution import Individual, init_population, make_toolbox, select_nsga2, vary
from gp_torchrl.export import individual_to_dict, save_individuals, to_string
from gp_torchrl.forest import Forest
from gp_torchrl.gpdqn import DQNSettings, ReplaySettings, TargetSettings, train_population
from gp_torchrl.primitives import make_pset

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
DIVERGED_RETURN = -1e9  # fitness of an individual whose Q-values diverged (finite for NSGA-II)


class ConfigError(ValueError):
    """A configuration that cannot work, reported before any work starts."""


# --- validation ---------------------------------------------------------------------------------
def _positive(cfg: DictConfig, key: str, minimum: int = 1) -> None:
    value = OmegaConf.select(cfg, key)
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ConfigError(f"{key} must be an integer >= {minimum}, got {value!r}")


def probe_env(env_id: str) -> tuple[int, int]:
    """(observation features, discrete actions) of a Gymnasium id, or a ConfigError."""
    try:
        env = gym.make(env_id)
    except Exception as error:  # gymnasium raises several kinds for unknown ids
        raise ConfigError(f"unknown environment {env_id!r}: {error}".splitlines()[0]) from None
    try:
        obs, act = env.observation_space, env.action_space
        if not isinstance(act, gym.spaces.Discrete):
            raise ConfigError(
                f"{env_id} has a {type(act).__name__} action space; GP-DQN needs discrete actions"
            )
        if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
            raise ConfigError(f"{env_id} has the observation space {obs}; a flat Box is needed")
        return int(obs.shape[0]), int(act.n)
    finally:
        env.close()


# every key the code reads, per config node: any other key is a ConfigError (a key that no code
# reads would silently do nothing)
KNOWN_KEYS = {
    "": {"env", "algo", "buffer", "target", "seed", "device", "final_eval_episodes", "threads",
         "progress", "logger", "evolution"},
    "env": {"name", "id", "max_episode_steps"},
    "evolution": {"mu", "lambda_", "generations", "cxpb", "mutpb", "height_limit",
                  "init_min_depth", "init_max_depth"},
    "algo@gpdqn": {"name", "primitives", "constant_range", "train_episodes", "eval_episodes",
                   "lanes_per_individual", "train_survivors", "lamarckian",
                   "constant_mutation_rate", "constant_sigma", "constant_relative", "dqn"},
}


def _check_keys(cfg: DictConfig) -> None:
    nodes = {"": cfg, "env": cfg.env, "evolution": cfg.evolution,
             f"algo@{cfg.algo.name}": cfg.algo}
    for name, node in nodes.items():
        known = KNOWN_KEYS.get(name)
        if known is None:
            continue
        unknown = sorted(set(node.keys()) - known)
        if unknown:
            where = name.split("@")[0] or "the top level"
            raise ConfigError(f"unknown key(s) {unknown} in {where}; known: {sorted(known)}")


def validate(cfg: DictConfig) -> None:
    """Check the sizes and names that cannot work, before any work."""
    if cfg.algo.name not in ALGORITHMS:
        raise ConfigError(f"unknown algorithm {cfg.algo.name!r}; known: {sorted(ALGORITHMS)}")
    _check_keys(cfg)
    for key in ("evolution.mu", "evolution.lambda_", "algo.lanes_per_individual"):
        _positive(cfg, key)
    for key in ("evolution.generations", "final_eval_episodes"):
        _positive(cfg, key, minimum=0)
    for key in ("algo.train_episodes", "algo.eval_episodes"):
        _positive(cfg, key)
    evo = cfg.evolution
    if not (0 <= evo.cxpb <= 1 and 0 <= evo.mutpb <= 1 and evo.cxpb + evo.mutpb <= 1):
        raise ConfigError(
            f"evolution.cxpb and mutpb must be probabilities summing to at most 1, got "
            f"{evo.cxpb} and {evo.mutpb}"
        )
    if evo.cxpb > 0 and evo.mu < 2:
        raise ConfigError("crossover needs at least 2 parents: set evolution.mu >= 2 or cxpb=0")
    if cfg.buffer.mode not in ("none", "individual", "shared"):
        raise ConfigError(f"unknown buffer mode {cfg.buffer.mode!r}: none, individual or shared")
    if cfg.target.mode not in ("hard", "soft"):
        raise ConfigError(f"unknown target mode {cfg.target.mode!r}: hard or soft")
    if cfg.logger not in ("csv", "tensorboard", "wandb", "", None):
        raise ConfigError(f"unknown logger {cfg.logger!r}: csv, tensorboard, wandb or ''")
    if cfg.algo.name == "gpdqn":
        _dqn_settings(cfg)
    probe_env(cfg.env.id)


# --- outputs ------------------------------------------------------------------------------------
def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class StatsWriter:
    """``stats.csv``: one row per generation (columns :data:`STATS_COLUMNS`)."""

    def __init__(self, path: Path):
        self.path = path
        with path.open("w", newline="") as f:
            csv.writer(f).writerow(STATS_COLUMNS)

    def write(self, row: dict) -> None:
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([row[c] for c in STATS_COLUMNS])


def make_logger(cfg: DictConfig, out_dir: Path):
    """The torchrl logger named by ``cfg.logger`` (csv, tensorboard, wandb; empty: none),
    writing under ``out_dir/logs``."""
    if not cfg.logger:
        return None
    return get_logger(cfg.logger, logger_name=str(out_dir), experiment_name="logs")


def _entry(individual: Individual, env_id: str, algo: str, **extra) -> dict:
    returns = individual.returns
    return individual_to_dict(
        individual.assessed_trees,
        env=env_id,
        algo=algo,
        return_mean=float(np.mean(returns)) if returns else float("nan"),
        return_std=float(np.std(returns)) if returns else float("nan"),
        episodes=len(returns),
        **extra,
    )


# --- GP-DQN -------------------------------------------------------------------------------------
def _dqn_settings(cfg: DictConfig) -> tuple[DQNSettings, ReplaySettings, TargetSettings]:
    return (
        _settings(DQNSettings, cfg.algo.dqn, "algo.dqn"),
        _settings(ReplaySettings, cfg.buffer, "buffer"),
        _settings(TargetSettings, cfg.target, "target"),
    )


def _settings(cls, node, name: str) -> object:
    """``cls(**node)``; a key the dataclass does not know is a ConfigError (no silent drop)."""
    values = OmegaConf.to_container(node)
    unknown = sorted(set(values) - set(cls.__dataclass_fields__))
    if unknown:
        known = sorted(cls.__dataclass_fields__)
        raise ConfigError(f"unknown key(s) {unknown} in {name}; known: {known}")
    return cls(**values)


def run_gpdqn(cfg: DictConfig, out_dir: Path, progress: Callable | None = None) -> dict:
    """GP-DQN (Algorithm 3): evolve Q-individuals whose constants are trained by DQN."""
    algo, evo = cfg.algo, cfg.evolution
    env_id = cfg.env.id
    n_inputs, n_actions = probe_env(env_id)
    pset = make_pset(
        n_inputs, algo.primitives, constant_range=tuple(algo.constant_range)
    )
    toolbox = make_toolbox(
        pset,
        height_limit=evo.height_limit,
        constant_mutation_rate=algo.constant_mutation_rate,
        constant_sigma=algo.constant_sigma,
        constant_relative=algo.constant_relative,
    )
    dqn, replay, target = _dqn_settings(cfg)
    lanes = algo.lanes_per_individual
    envs: dict[int, object] = {}

    def lanes_for(k: int):
        if k not in envs:  # training seeds: 2 * seed (final assessment uses 2 * seed + 1)
            envs[k] = make_lanes(
                env_id, k, lanes, seed=2 * cfg.seed, max_episode_steps=cfg.env.max_episode_steps
            )
        return envs[k]

    totals = {"episodes": 0, "frames": 0, "diverged": 0}

    def train_and_assess(individuals: list[Individual]) -> None:
        if not individuals:
            return
        env = lanes_for(len(individuals))
        result = train_population(
            individuals, pset, env, train_episodes=algo.train_episodes, dqn=dqn,
            replay=replay, target=target, device=cfg.device, lamarckian=algo.lamarckian,
        )
        trained = Forest(result.trained, pset, device=cfg.device)
        assessment = assess(env, make_q_actor(trained), algo.eval_episodes)
        totals["episodes"] += result.episodes + assessment.episodes
        totals["frames"] += result.frames + assessment.frames
        totals["diverged"] += int(result.diverged.sum())
        for ind, phenotype, returns, diverged in zip(
            individuals, result.trained, assessment.returns.tolist(), result.diverged.tolist(),
            strict=True,
        ):
            ind.phenotype = None if algo.lamarckian else phenotype
            ind.returns = [float(r) for r in returns]
            mean = float(np.mean(ind.returns))
            if diverged or not math.isfinite(mean):
                mean = DIVERGED_RETURN
            ind.fitness.values = (mean, float(ind.complexity))

    stats = StatsWriter(out_dir / "stats.csv")
    logger = make_logger(cfg, out_dir)
    start = time.perf_counter()

    def log(generation: int, population: list[Individual]) -> dict:
        returns = [ind.fitness.values[0] for ind in population]
        best = max(population, key=lambda ind: (ind.fitness.values[0], -ind.fitness.values[1]))
        row = {
            "generation": generation,
            "episodes": totals["episodes"],
            "frames": totals["frames"],
            "best_return": best.fitness.values[0],
            "mean_return": float(np.mean(returns)),
            "best_complexity": int(best.fitness.values[1]),
            "mean_complexity": float(np.mean([ind.fitness.values[1] for ind in population])),
            "diverged": totals["diverged"],
            "wall_s": round(time.perf_counter() - start, 3),
        }
        stats.write(row)
        if logger is not None:  # torchrl logger, namespaced, x-axis: cumulative episodes
            for key in ("best_return", "mean_return", "best_complexity", "frames", "diverged"):
                logger.log_scalar(f"train/{key}", float(row[key]), step=row["episodes"])
            logger.log_scalar("time/wall_s", row["wall_s"], step=row["episodes"])
        checkpoint = {
            "generation": generation,
            "totals": totals,
            "population": [
                {"trees": to_string(ind), "fitness": list(ind.fitness.values),
                 "returns": ind.returns,
                 "phenotype": None if ind.phenotype is None else to_string(ind.phenotype)}
                for ind in population
            ],
        }
        _atomic_write_text(out_dir / "checkpoint.json", json.dumps(checkpoint))
        if progress is not None:
            progress(row)
        return row

    population = init_population(
        pset, evo.mu, n_actions, min_depth=evo.init_min_depth, max_depth=evo.init_max_depth
    )
    train_and_assess(population)
    row = log(0, population)
    for generation in range(1, evo.generations + 1):
        offspring = vary(population, toolbox, evo.lambda_, evo.cxpb, evo.mutpb)
        train_and_assess(offspring + (population if algo.train_survivors else []))
        population = select_nsga2(population + offspring, evo.mu)
        row = log(generation, population)

    # final non-dominated set, and the recommended individual re-measured on fresh episodes
    front = tools.sortNondominated(population, len(population), first_front_only=True)[0]
    front = sorted(front, key=lambda ind: (-ind.fitness.values[0], ind.fitness.values[1]))
    unique = {}
    for ind in front:  # copies of one individual (reproduction) are listed once
        if ind.fitness.values[0] > DIVERGED_RETURN:
            unique.setdefault(tuple(to_string(ind.assessed_trees)), ind)
    save_individuals(
        out_dir / "pareto.json", [_entry(ind, env_id, "gpdqn") for ind in unique.values()]
    )
    best = front[0]
    final = {}
    if cfg.final_eval_episodes > 0:
        eval_lanes = min(cfg.final_eval_episodes, 50)
        env = make_lanes(env_id, 1, eval_lanes, seed=2 * cfg.seed + 1,
                         max_episode_steps=cfg.env.max_episode_steps)
        best_forest = Forest([best.assessed_trees], pset, device=cfg.device)
        assessment = assess(env, make_q_actor(best_forest), cfg.final_eval_episodes)
        env.close()
        final_returns = assessment.returns[0].tolist()
        final = {
            "return_mean": float(np.mean(final_returns)),
            "return_std": float(np.std(final_returns)),
            "episodes": len(final_returns),
            "fitness_return_mean": best.fitness.values[0],
        }
    entry = _entry(best, env_id, "gpdqn")
    entry.update(final)
    save_individuals(out_dir / "best.json", entry)
    for env in envs.values():
        env.close()
    return {"stats": row, "best": entry}


ALGORITHMS: dict[str, Callable] = {"gpdqn": run_gpdqn}


def run(cfg: DictConfig, out_dir: str | Path, progress: Callable | None = None) -> dict:
    """Validate ``cfg``, seed everything, and run ``cfg.algo.name`` writing into ``out_dir``."""
    validate(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(cfg.threads))
    random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    return ALGORITHMS[cfg.algo.name](cfg, out_dir, progress)
