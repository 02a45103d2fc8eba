"""Issue 22: every config value typed and bounded, checkpoints checked whole before use, one
writer per run folder, output paths checked first, strict JSON (docs/guarantees.md).

The big tables run in-process (``experiment.validate`` for the config, ``experiment.run`` for
checkpoints, ``main()`` of the scripts for output paths); a handful of ``scripts/train.py``
subprocesses hold the end-to-end promises (one ``error:`` line, exit 2, no traceback, the run
folder's earlier files byte-identical; two processes on one folder; a SIGKILLed holder)."""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import (
    EVALUATE,
    GPDQN_RUN,
    ROOT,
    TREEGP_RUN,
    assert_one_line_error,
    compose_cfg,
    run_script,
    start_train,
    train,
)
from omegaconf import OmegaConf
from test_reliability import stats_without_wall

from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.rl.env_config import probe
from gp_torchrl.run.checkpoint import content_hash
from gp_torchrl.run.config import ConfigError
from gp_torchrl.run.experiment import LOCK_NAME, config_rows, config_table, run, validate
from gp_torchrl.run.files import save_individuals

NAN = float("nan")

# --- 1. the config table --------------------------------------------------------------------------
# key: (a value of the wrong type, a value out of range or not among the choices, or None where
# the key has no range: a bool, a free name). NaN is tried on every key whose schema kind is a
# number (float) or a list of numbers. The error must name the key (or ``needle``).
BAD_VALUES: dict[str, tuple] = {
    "seed": ("0", 2**63),
    "device": (0, "cuda:99"),
    "final_eval_episodes": (1.5, -1),
    "final_validation.candidates": ("2", -1),
    "final_validation.episodes": (True, 0),
    "final_validation.pool": (1, "pareto"),
    "final_validation.tolerance": ("5", -1.0),
    "final_validation.min_return": ("200", None),
    "final_prune.episodes": (0.5, -1),
    "final_prune.max_steps": ("20", 0),
    "threads": (1.0, 0),
    "progress": ("yes", None),
    "logger": (1, "csvv"),
    "resume": (1, None),
    "evolution.mu": (2.5, 0),
    "evolution.lambda_": ("4", 0),
    "evolution.generations": (1.5, -1),
    "evolution.max_episodes": ("100", 0),
    "evolution.max_frames": (1e6, 0),
    "evolution.cxpb": ("0.3", 1.5),
    "evolution.mutpb": (None, -0.1),
    "evolution.height_limit": (8.0, 0),
    "evolution.distinct_objectives": ("false", None),
    "evolution.init_min_depth": ("1", -1),
    "evolution.init_max_depth": (3.5, -1),
    "env.name": (5, None),
    "env.id": (5, "NoSuchEnv-v0"),
    "env.max_episode_steps": (10.5, 0),
    "env.workers": (1.5, 0),
    "algo.name": (5, "nosuch"),
    "algo.primitives": (5, ["add", "nosuch"]),
    "algo.constant_range": ("[-1, 1]", [1.0, -1.0]),
    "algo.constant_mutation_rate": ("0.2", 1.2),
    "algo.constant_sigma": (None, -0.1),
    "algo.constant_search.top": (1.5, -1),
    "algo.constant_search.steps": ("1", 0),
    "algo.constant_search.episodes": (5.0, 0),
    "algo.constant_search.mutants": (True, 0),
    "algo.constant_search.rate": ("0.7", 1.5),
    "algo.constant_search.log_sigma": ([0.5], -0.1),
    "algo.constant_search.sigma": ("x", -1.0),
    "algo.constant_search.mutation_rate": (None, 1.1),
    "algo.constant_search.insert_rate": ("0", -0.5),
    "algo.constant_search.shrink_rate": ([], 2.0),
    "algo.constant_search.ties": (1, "never"),
    "algo.constant_search.max_complexity": (2.5, 0),
    "algo.constant_search.insert_grid": (True, 1),
    "algo.constant_search.scale_rate": ("0.5", 1.5),
    "algo.constant_search.scale_grid": (2.0, [2.0, -1.0]),
    "algo.constant_search.max_episodes": (2.5, 0),
    "algo.train_episodes": (1.5, 0),
    "algo.eval_episodes": ("5", 0),
    "algo.lanes_per_individual": (2.0, 0),
    "algo.lane_pool": ("160", 0),
    "algo.train_survivors": ("no", None),
    "algo.reassess_episodes": (1.5, -1),
    "algo.lamarckian": (1, None),
    "algo.constant_relative": ("true", None),
    "algo.dqn.gamma": ("0.99", 2),
    "algo.dqn.lr": ("0.01", 0),
    "algo.dqn.batch_size": (64.0, 0),
    "algo.dqn.train_freq": ("1", 0),
    "algo.dqn.updates_per_step": (1.5, 0),
    "algo.dqn.loss": (2, "foo"),
    "algo.dqn.grad_clip": ("10", 0),
    "algo.dqn.eps_start": (None, 1.5),
    "algo.dqn.eps_end": ("0.05", -0.1),
    "algo.dqn.eps_decay": ([0.5], -0.5),
    "algo.injection.every": (2.5, -1),
    "algo.injection.updates": ("200", 0),
    "algo.injection.capacity": (1.5, 0),
    "algo.injection.warmup": ("256", 0),
    "algo.injection.batch_size": (64.0, 0),
    "algo.injection.lr": ("0.01", 0),
    "algo.injection.critic_hidden": (256.5, 0),
    "algo.injection.critic_lr": ("3e-4", 0),
    "algo.injection.tau": ("0.005", 2),
    "algo.injection.policy_delay": (2.5, 0),
    "algo.injection.policy_noise": ("0.2", -1),
    "algo.injection.noise_clip": ("0.5", -1),
    "algo.injection.grad_clip": ("10", 0),
    "buffer.mode": (1, "replay"),
    "buffer.capacity": (1.5, 0),
    "buffer.warmup": ("256", 0),
    "target.mode": (1, "medium"),
    "target.interval": (200.0, 0),
    "target.tau": ("0.01", 0),
    "algo.node_replacement_rate": ("0.4", 1.4),
    "algo.final_pick": (1, "worst"),
    "algo.final_pick_share": ("0.8", 0),
    "algo.final_pick_min_episodes": (10.5, 0),
    "algo.reevaluation.simulation_budget": ("5", -1),
    "algo.reevaluation.parallel_update": (16.5, 0),
    "algo.reevaluation.exploration_c": ("0", -1.0),
    "algo.reevaluation.budget_schedule": ("[[10, 10]]", [[10, -1]]),
    "algo.operators": (5, "nosuch"),
    "algo.calculation_registers": (4.0, 0),
    "algo.constants": ("1.0", [1.0, math.inf]),
    "algo.init_min_length": ("5", 0),
    "algo.init_max_length": (15.5, 0),
    "algo.max_length": ("128", 0),
    "algo.tournament_size": (5.0, 0),
    "algo.mutation.p_delete": ("0.6", 1.5),
    "algo.mutation.p_insert": (None, -0.3),
    "algo.mutation.p_swap": ([0.1], 1.1),
    "algo.mutation.p_modify": ("x", 2.0),
    "algo.mutation.modify_weights": ("w", [0.3, 0.3]),
    "algo.mutation.constant_sigma": ("1", -1.0),
    "algo.mutation.exclusive": ("no", None),
    "evolution.complexity_limit": ("40", 0),
    "algo.init": (1, "full"),
    "algo.linear_terms": ([1.5, 2], [-1, 2]),
    "algo.term_mutation_rate": ("0.5", 1.5),
    "algo.prescreen": (2.5, 0),
    "algo.prescreen_states": ("4096", 0),
    "algo.pg.loss": (1, "a2c"),
    "algo.pg.gamma": ("0.99", 1.5),
    "algo.pg.gae_lambda": ("0.95", -0.1),
    "algo.pg.steps_per_batch": (64.5, 0),
    "algo.pg.epochs": ("1", 0),
    "algo.pg.minibatches": (1.5, 0),
    "algo.pg.clip_epsilon": ("0.2", 0),
    "algo.pg.entropy_coeff": ([0.0], -0.01),
    "algo.pg.lr": ("0.01", 0),
    "algo.pg.critic_lr": (None, 0),
    "algo.pg.critic_hidden": (32.5, -1),
    "algo.pg.grad_clip": ("10", 0),
    "algo.pg.normalize_advantage": ("yes", None),
    "algo.pg.init_std": (0, "big"),
    "algo.fit.loss": (1, "l1"),
    "algo.fit.weight": (1, "heavy"),
    "algo.fit.temperature": ("1", 0),
    "algo.fit.steps": (1.5, -1),
    "algo.fit.batch_size": ("512", 0),
    "algo.fit.lr": ("0.05", 0),
    "algo.fit.grad_clip": (None, 0),
    "algo.dagger.teacher_episodes": ("20", -1),
    "algo.dagger.capacity": (1.5, 0),
    "algo.dagger.states_per_generation": ("1", 0),
    "teacher.kind": (1, "a2c"),
    "teacher.target_return": ("200", None),
    "teacher.hidden": ("64", [64, 0]),
    "teacher.activation": (1, "gelu"),
    "teacher.envs": (1.5, 0),
    "teacher.steps": ("1", 0),
    "teacher.lr": ("0.1", 0),
    "teacher.gamma": (None, 1.5),
    "teacher.grad_clip": ("1", 0),
    "teacher.max_frames": (1e6, 0),
    "teacher.eval_every": ("2", 0),
    "teacher.eval_episodes": (2.5, 0),
    "teacher.stop_return": ("500", None),
    "teacher.final_episodes": ("100", -1),
    "teacher.attempts": (1.5, 5),
    "teacher.minibatch": ("64", 0),
    "teacher.epochs": (4.5, 0),
    "teacher.gae_lambda": ("0.9", 1.5),
    "teacher.clip": (None, 0),
    "teacher.entropy": ("0", -0.1),
    "teacher.critic_coeff": ("0.5", -1.0),
    "teacher.updates": ("1", 0),
    "teacher.batch_size": (1.5, 0),
    "teacher.buffer_size": ("1", 0),
    "teacher.learning_starts": (1.5, -1),
    "teacher.loss": (1, "huber"),
    "teacher.target_interval": (250.0, 0),
    "teacher.eps_start": ("1", 1.5),
    "teacher.eps_end": (None, -0.5),
    "teacher.eps_frames": ("1", 0),
    "teacher.tau": ("0.005", 0),
    "teacher.alpha_init": ("1", 0),
    "teacher.ou_sigma": ("0", -1.0),
    "teacher.ou_theta": ("0.15", 0),
    "teacher.ou_frames": (1.5, 0),
    "teacher.path": (5, "/no/such/teacher"),
}
# final_search has algo.constant_search's keys (one schema): the same bad values
BAD_VALUES.update({f"final_search.{k.rsplit('.', 1)[1]}": v for k, v in BAD_VALUES.items()
                   if k.startswith("algo.constant_search.")})
NEEDLES = {("algo.operators", "out of range"): "nosuch",  # (the op set is checked whole)
           ("teacher.kind", "wrong type"): "needs a teacher",  # (the kind picks the schema)
           ("teacher.kind", "out of range"): "needs a teacher"}


def _plain(name: str) -> str:
    """A schema row's name as a config key: ``algo@gpdqn.dqn.lr`` -> ``algo.dqn.lr``."""
    return f"{name.split('@')[0]}.{name.split('.', 1)[1]}" if "@" in name else name


KINDS: dict[str, set] = {}
for _name, _meta in config_rows().items():
    KINDS.setdefault(_plain(_name), set()).add(_meta["kind"])

# the configs the table is tried on: every algo (CartPole), GP-DQN also with every buffer and
# the soft target; the completeness test walks every algo x env
ALGOS = tuple(ALGORITHMS)  # every registered algorithm
ENVS = tuple(p.stem for p in sorted((ROOT / "conf" / "env").glob("*.yaml")))
BASES = {**{algo: [f"algo={algo}"] for algo in ALGOS},
         "gpdqn_soft": ["algo=gpdqn", "target=soft", "buffer=individual"],
         "distill_dqn": ["algo=distill", "teacher=dqn"],
         "distill_sac": ["algo=distill", "teacher=sac"],
         "distill_file": ["algo=distill", "teacher=file", "teacher.path=/no/such/teacher"]}
# the other options composed by the completeness test, per algorithm (and whether the config
# passes as it is: teacher=file needs a saved teacher)
OPTIONS = {"gpdqn": [([], True), (["target=soft", "buffer=individual"], True),
                     (["buffer=shared"], True)],
           "distill": [([], True), (["teacher=dqn"], True), (["teacher=file"], False)]}


def _walk(node: dict, prefix: str = ""):
    for name, value in node.items():
        if isinstance(value, dict) and value:
            yield from _walk(value, f"{prefix}{name}.")
        else:
            yield f"{prefix}{name}"


@pytest.fixture(scope="module")
def composed():
    """{base: the composed config as a container} (composed once)."""
    return {name: OmegaConf.to_container(compose_cfg(overrides), resolve=True)
            for name, overrides in BASES.items()}


def _get(config: dict, key: str):
    node = config
    for part in key.split("."):
        node = node[part]
    return node


def _has_value(config: dict, key: str) -> bool:
    try:
        _get(config, key)
    except KeyError:
        return False
    return True


def _with(config: dict, key: str, value) -> dict:
    config = copy.deepcopy(config)
    *path, last = key.split(".")
    node = config
    for part in path:
        node = node[part]
    node[last] = value
    return config


def _cases():
    for key, (wrong_type, out_of_range) in BAD_VALUES.items():
        yield key, "wrong type", wrong_type
        if out_of_range is not None:
            yield key, "out of range", out_of_range
        if KINDS.get(key, set()) & {"float", "floats"}:
            yield key, "NaN", NAN


def _has(config: dict, key: str) -> bool:
    *path, last = key.split(".")
    node = config
    for part in path:
        if not isinstance(node.get(part), dict):
            return False
        node = node[part]
    return last in node or key.startswith("algo.mutation.")  # (schema keys not in the YAML)


@pytest.mark.parametrize(("key", "case", "value"), list(_cases()),
                         ids=[f"{k}-{c}" for k, c, _ in _cases()])
def test_every_config_key_refuses_a_bad_value_in_one_line(key, case, value, composed):
    tried = 0
    for base, config in composed.items():
        if not _has(config, key):
            continue
        bad = value
        if case == "NaN" and "floats" in KINDS[key]:  # (a list: NaN in place of its first)
            good = _get(config, key) if _has_value(config, key) else BAD_VALUES[key][1]
            bad = [NAN, *good[1:]]
        with pytest.raises(ConfigError) as error:
            validate(OmegaConf.create(_with(config, key, bad)))
        message = str(error.value)
        assert "\n" not in message, message
        assert NEEDLES.get((key, case), key) in message, (base, bad, message)
        tried += 1
    assert tried, f"{key} is in no composed config"


def test_the_config_table_is_complete_for_every_algo_and_env():
    """Every key of the composed config of every algo x env (and of every buffer and target
    option) has a row, and so has every key of the schema: a new key needs its bad values."""
    seen = set()
    for algo in ALGOS:
        for env in ENVS:
            for overrides, passes in OPTIONS.get(algo, [([], True)]):
                cfg = compose_cfg([f"algo={algo}", f"env={env}", *overrides])
                box = probe(cfg.env.id).continuous
                if box and (not ALGORITHMS[algo].box_actions or "teacher=dqn" in overrides):
                    with pytest.raises(ConfigError, match="discrete actions"):
                        validate(cfg)  # (Box envs: refused where not taken, in one line)
                elif passes:
                    validate(cfg)  # (the configs themselves pass)
                seen |= set(_walk(OmegaConf.to_container(cfg, resolve=True)))
    missing = sorted(seen - set(BAD_VALUES))
    assert not missing, f"config keys without a row in BAD_VALUES: {missing}"
    schema_keys = {_plain(name) for name in config_rows()}
    assert not sorted(schema_keys - set(BAD_VALUES)), sorted(schema_keys - set(BAD_VALUES))


def test_the_configuration_doc_lists_every_key():
    assert config_table() in (ROOT / "docs" / "configuration.md").read_text()


def test_a_device_is_checked_against_the_machine(composed):
    for device in ("cpu", "cuda", "cuda:0", "tpu", "cuda:x"):
        config = OmegaConf.create(_with(composed["treegp"], "device", device))
        if device == "cpu" or (device in ("cuda", "cuda:0") and torch.cuda.is_available()):
            validate(config)
            continue
        with pytest.raises(ConfigError, match="device"):
            validate(config)


# --- 2. checkpoints -------------------------------------------------------------------------------
SMALL = ["evolution.generations=2", "final_eval_episodes=2"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """{algo: (cfg, the folder of a finished tiny in-process run)}."""
    runs = {}
    for algo, overrides in (("treegp", TREEGP_RUN), ("lineargp", ["algo=lineargp",
                                                                  *TREEGP_RUN[1:]]),
                            ("gpdqn", GPDQN_RUN)):
        cfg = compose_cfg([*overrides, *SMALL])
        folder = tmp_path_factory.mktemp(f"finished_{algo}") / "run"
        run(cfg, folder)
        runs[algo] = (cfg, folder)
    return runs


def folder_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def _rehash(data: dict) -> dict:
    if isinstance(data, dict) and data.get("version") == 2:
        data["sha256"] = content_hash(data)
    return data


def _set(path: str, value):
    """A change of the checkpoint: the field at ``path`` (dots; ``[i]`` indices) set to
    ``value``, or deleted for ``value is DELETE``."""
    def change(data):
        parts = path.replace("[", ".").replace("]", "").split(".")
        node = data
        for part in parts[:-1]:
            node = node[int(part)] if isinstance(node, list) else node[part]
        last = parts[-1]
        if value is DELETE:
            del node[int(last) if isinstance(node, list) else last]
        elif isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
        return data
    return change


DELETE = object()
_DEEP: dict = {}
_node = _DEEP
for _ in range(400):  # a very deeply nested extra field
    _node["x"] = {}
    _node = _node["x"]

# case: (algo, change, needle); every change but the hash's own is re-hashed, so that the field
# check, not the hash, is what refuses it
CHECKPOINT_CASES = {
    "version missing": ("treegp", _set("version", DELETE), "version"),
    "version wrong type": ("treegp", _set("version", "2"), "version"),
    "version out of range": ("treegp", _set("version", 3), "version"),
    "config missing": ("treegp", _set("config", DELETE), "config"),
    "config wrong type": ("treegp", _set("config", [1]), "config"),
    "config of another run": ("treegp", _set("config.seed", 7), "another config"),
    "generation missing": ("treegp", _set("generation", DELETE), "generation"),
    "generation fractional": ("treegp", _set("generation", 1.5), "generation"),
    "generation negative": ("treegp", _set("generation", -1), "generation"),
    "generation past the budget": ("treegp", _set("generation", 3), "generation 3"),
    "wall_s missing": ("treegp", _set("wall_s", DELETE), "wall_s"),
    "wall_s wrong type": ("treegp", _set("wall_s", "1"), "wall_s"),
    "wall_s negative": ("treegp", _set("wall_s", -1.0), "wall_s"),
    "totals missing": ("treegp", _set("totals", DELETE), "totals"),
    "totals wrong type": ("treegp", _set("totals", [1, 2]), "totals"),
    "totals.episodes missing": ("treegp", _set("totals.episodes", DELETE), "totals"),
    "totals.episodes wrong type": ("treegp", _set("totals.episodes", "3"), "totals.episodes"),
    "totals.frames negative": ("treegp", _set("totals.frames", -5), "totals.frames"),
    "totals.diverged wrong type": ("treegp", _set("totals.diverged", 0.5), "totals.diverged"),
    "totals.env_calls out of range": ("treegp", _set("totals.env_calls", 10**12),
                                      "totals.env_calls"),
    "totals extra key": ("treegp", _set("totals.bonus", 1), "totals"),
    "totals_before wrong type": ("treegp", _set("totals_before", 3), "totals_before"),
    "totals_before above totals": ("treegp", _set("totals_before.episodes", 10**9),
                                   "totals_before"),
    "random missing": ("treegp", _set("random", DELETE), "random"),
    "random wrong type": ("treegp", _set("random", "seed"), "random"),
    "random.python missing": ("treegp", _set("random.python", DELETE), "random"),
    "random.python wrong length": ("treegp", _set("random.python", [3, []]), "random.python"),
    "random.python version": ("treegp", _set("random.python[0]", 2), "random.python[0]"),
    "random.python state short": ("treegp", _set("random.python[1]", [1, 2, 3]),
                                  "random.python[1]"),
    "random.python word out of range": ("treegp", _set("random.python[1][0]", 2**40),
                                        "random.python[1]"),
    "random.python gauss wrong type": ("treegp", _set("random.python[2]", "g"),
                                       "random.python[2]"),
    "random.torch missing": ("treegp", _set("random.torch", DELETE), "random"),
    "random.torch wrong size": ("treegp", _set("random.torch", [0] * 100), "random.torch"),
    "random.torch not bytes": ("treegp", _set("random.torch[0]", 256), "random.torch"),
    "population missing": ("treegp", _set("population", DELETE), "population"),
    "population wrong type": ("treegp", _set("population", {"a": 1}), "population"),
    "population empty": ("treegp", _set("population", []), "population"),
    "population[0] wrong type": ("treegp", _set("population[0]", "x0"), "population[0]"),
    "population[0] extra key": ("treegp", _set("population[0].code", "x"), "population[0]"),
    "trees missing": ("treegp", _set("population[0].trees", DELETE), "population[0]"),
    "trees wrong type": ("treegp", _set("population[0].trees", "x0"), "population[0].trees"),
    "trees too many for the env": ("treegp", _set("population[0].trees", ["gt(x0, x1)"] * 2),
                                   "trees"),
    "trees unparsable": ("treegp", _set("population[0].trees", ["foo(x0)"]), "population[0]"),
    "fitness missing": ("treegp", _set("population[0].fitness", DELETE), "population[0]"),
    "fitness wrong length": ("treegp", _set("population[0].fitness", [1.0]),
                             "population[0].fitness"),
    "fitness wrong type": ("treegp", _set("population[0].fitness[0]", "1"),
                           "population[0].fitness[0]"),
    "returns missing": ("treegp", _set("population[0].returns", DELETE), "population[0]"),
    "returns wrong type": ("treegp", _set("population[0].returns", 5.0),
                           "population[0].returns"),
    "returns entry wrong type": ("treegp", _set("population[0].returns[0]", "1"),
                                 "population[0].returns[0]"),
    "phenotype wrong type": ("treegp", _set("population[0].phenotype", 3),
                             "population[0].phenotype"),
    "gpdqn trees of another env": ("gpdqn", _set("population[0].trees", ["x0"]), "trees"),
    "program missing": ("lineargp", _set("population[0].program", DELETE), "population[0]"),
    "program of another env": ("lineargp", _set("population[0].program.n_inputs", 8),
                               "population[0]"),
    "program wrong type": ("lineargp", _set("population[0].program", [1]), "program"),
    "unknown field": ("treegp", _set("extra", 1), "extra"),
    "a very deeply nested field": ("treegp", _set("extra", _DEEP), "nested deeper"),
    "sha256 missing": ("treegp", _set("sha256", DELETE), "sha256"),
    "sha256 wrong type": ("treegp", _set("sha256", 5), "sha256"),
}


def _flip_a_constant(data):
    """One digit of one saved return changed, the hash left as written."""
    returns = data["population"][0]["returns"]
    returns[0] = returns[0] + 1.0
    return data


@pytest.mark.parametrize("case", [*CHECKPOINT_CASES, "hash of changed content",
                                  "truncated", "NaN token", "not JSON"])
def test_a_bad_checkpoint_is_refused_whole_and_the_folder_left_byte_identical(case, finished,
                                                                             tmp_path):
    algo, change, needle = CHECKPOINT_CASES.get(case, ("treegp", None, None))
    cfg, reference = finished[algo]
    folder = tmp_path / "run"
    shutil.copytree(reference, folder)
    path = folder / "checkpoint.json"
    text = path.read_text()
    if case == "hash of changed content":
        text, needle = json.dumps(_flip_a_constant(json.loads(text))), "sha256"
    elif case == "truncated":
        text, needle = text[: len(text) // 2], "malformed JSON"
    elif case == "NaN token":
        text, needle = text.replace('"wall_s": ', '"wall_s": NaN, "w": ', 1), "NaN"
    elif case == "not JSON":
        text, needle = "\x80\x04pickle", "checkpoint"
    else:
        data = change(json.loads(text))
        text = json.dumps(data if case.startswith("sha256") else _rehash(data))
    path.write_text(text)
    before = folder_bytes(folder)
    with pytest.raises(ConfigError) as error:
        run(cfg, folder)
    message = str(error.value)
    assert "\n" not in message and needle in message, message
    assert folder_bytes(folder) == before  # nothing modified, stats.csv included


def test_a_rehashed_checkpoint_change_that_fits_is_accepted(finished, tmp_path):
    """The control of the table: a re-hashed checkpoint with a changed (valid) return resumes
    (so the refusals above come from the checks, not from any change at all)."""
    cfg, reference = finished["treegp"]
    folder = tmp_path / "run"
    shutil.copytree(reference, folder)
    path = folder / "checkpoint.json"
    data = _rehash(_flip_a_constant(json.loads(path.read_text())))
    path.write_text(json.dumps(data))
    run(cfg, folder)
    assert json.loads(path.read_text())["population"] == data["population"]


def test_checkpoint_and_outputs_are_strict_json_with_null_for_non_finite(finished, tmp_path):
    def strict(text):
        return json.loads(text, parse_constant=lambda token: pytest.fail(token))

    for _, folder in finished.values():
        for name in ("checkpoint.json", "best.json", "pareto.json"):
            strict((folder / name).read_text())
        assert not (folder / LOCK_NAME).exists()  # (removed when the run ends)
    save_individuals(tmp_path / "best.json", {"return_mean": NAN, "x": [math.inf, 1.0]})
    assert strict((tmp_path / "best.json").read_text()) == {"return_mean": None,
                                                           "x": [None, 1.0]}
    # a NaN return in a checkpoint is written as null and read back as NaN
    cfg, reference = finished["treegp"]
    folder = tmp_path / "run"
    shutil.copytree(reference, folder)
    path = folder / "checkpoint.json"
    data = json.loads(path.read_text())
    data["population"][0]["returns"][0] = None
    path.write_text(json.dumps(_rehash(data)))
    run(cfg, folder)
    strict(path.read_text())


# --- 3. output paths ------------------------------------------------------------------------------
def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"script_{name}", ROOT / "scripts" /
                                                  f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # (its dataclasses look their module up)
    spec.loader.exec_module(module)
    return module


GOOD_ENTRY = {"env": "CartPole-v1", "algo": "gpdqn",
              "primitives": ["add", "sub", "mul", "div", "sin", "dif"],
              "trees": ["0.0", "add(x2, x3)"]}


@pytest.mark.parametrize("case", ["a folder", "parent is a file", "parent missing"])
def test_a_bad_video_path_is_refused_before_any_episode(case, tmp_path, capsys):
    best = tmp_path / "best.json"
    best.write_text(json.dumps(GOOD_ENTRY))
    (tmp_path / "afile").write_text("keep")
    (tmp_path / "v.gif").mkdir()
    video = {"a folder": tmp_path / "v.gif", "parent is a file": tmp_path / "afile" / "v.gif",
             "parent missing": tmp_path / "no" / "v.gif"}[case]
    before = folder_bytes(tmp_path)
    assert _script("evaluate").main([str(best), "episodes=2", f"video={video}"]) == 2
    out, err = capsys.readouterr()
    assert out == ""  # no episode ran (each prints its figures)
    assert len(err.splitlines()) == 1 and err.startswith("error: video="), err
    assert folder_bytes(tmp_path) == before


@pytest.mark.parametrize("case", ["a file", "a file among its parents"])
def test_a_bad_report_folder_is_refused_before_any_figure(case, tmp_path, capsys):
    (tmp_path / "afile").write_text("keep")
    out_dir = {"a file": tmp_path / "afile", "a file among its parents":
               tmp_path / "afile" / "report"}[case]
    before = folder_bytes(tmp_path)
    assert _script("report").main([str(tmp_path), "--out", str(out_dir)]) == 2
    out, err = capsys.readouterr()
    assert len(err.splitlines()) == 1 and err.startswith("error: --out"), err
    assert folder_bytes(tmp_path) == before


# --- 4. end to end: train.py ------------------------------------------------------------------
def _run_files(folder: Path) -> dict[str, bytes]:
    """The run folder's files but Hydra's record of the command (``.hydra/``, ``train.log``),
    which Hydra writes before any code of train.py runs."""
    return {name: data for name, data in folder_bytes(folder).items()
            if not name.startswith(".hydra") and name != "train.log"}


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    """One uninterrupted train.py run of GPDQN_RUN (the reference of the cases below)."""
    folder = tmp_path_factory.mktemp("single") / "run"
    train(folder, GPDQN_RUN)
    return folder


@pytest.mark.slow  # (an end-to-end subprocess run)
@pytest.mark.parametrize("overrides", [["algo.dqn.lr=nan"], ["device=cuda:99"],
                                       [f"seed={2**64}"]], ids=["lr nan", "device", "seed"])
def test_a_bad_value_aimed_at_a_run_folder_is_one_line_and_touches_nothing(overrides, single,
                                                                           tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(single, folder)
    before = _run_files(folder)
    done = train(folder, [*GPDQN_RUN, *overrides], ok=False, timeout=120)
    assert_one_line_error(done, overrides[0].split("=")[0])
    assert _run_files(folder) == before


@pytest.mark.slow  # (an end-to-end subprocess run)
def test_a_corrupted_checkpoint_is_one_line_through_train_py(single, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(single, folder)
    path = folder / "checkpoint.json"
    path.write_text(json.dumps(_flip_a_constant(json.loads(path.read_text()))))
    before = _run_files(folder)
    done = train(folder, GPDQN_RUN, ok=False, timeout=120)
    assert_one_line_error(done, "sha256")
    assert _run_files(folder) == before


@pytest.mark.slow  # (an end-to-end subprocess run)
def test_two_processes_on_one_folder_then_a_sigkilled_holder(single, tmp_path):
    """A holds the folder (stopped mid-run): B gets one error line naming A's pid, exit 2, and
    touches nothing. A is then SIGKILLed; its lock file stays but does not block: C resumes and
    ends exactly as the single uninterrupted run."""
    folder = tmp_path / "run"
    holder = start_train(folder, GPDQN_RUN)
    try:
        deadline = time.monotonic() + 120
        lock = folder / LOCK_NAME
        while not (lock.exists() and lock.read_text().strip() == str(holder.pid)):
            assert holder.poll() is None, holder.stderr_text()[-3000:]
            assert time.monotonic() < deadline, "the first run never took the lock"
            time.sleep(0.002)
        holder.send_signal(signal.SIGSTOP)
        before = _run_files(folder)
        done = train(folder, GPDQN_RUN, ok=False, timeout=120)
        assert_one_line_error(done, f"pid {holder.pid}")
        assert _run_files(folder) == before
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()
    assert (folder / LOCK_NAME).read_text().strip() == str(holder.pid)  # stale, left behind
    train(folder, GPDQN_RUN)
    assert not (folder / LOCK_NAME).exists()
    assert stats_without_wall(folder) == stats_without_wall(single)
    for name in ("pareto.json", "best.json"):
        assert (folder / name).read_bytes() == (single / name).read_bytes(), name


@pytest.mark.slow  # (an end-to-end subprocess run)
def test_evaluate_refuses_a_bad_video_path_in_a_subprocess(tmp_path):
    """The script's own process: one error line, exit 2, no traceback."""
    best = tmp_path / "best.json"
    best.write_text(json.dumps(GOOD_ENTRY))
    (tmp_path / "v.gif").mkdir()
    done = run_script(EVALUATE, [best, f"video={tmp_path}/v.gif"])
    assert_one_line_error(done, "video=")
