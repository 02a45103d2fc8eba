"""``algo.injection``: ERL's actor injection into GP-DQN and pg (algorithms/injection.py).

An injection puts the learner's copy, greedily assessed, in place of the worst survivor (the
population keeps its size) and restarts the learner from the fittest; the learner trains on the
whole population's transitions; with ``every=0`` a run's outputs are main's (before injection
existed) bit for bit; a SIGKILLed run with injection resumes to the uninterrupted outputs; bad
values of the new keys are one-line errors (and rows of test_guarantees.py's table).
"""

from __future__ import annotations

import csv
import hashlib
import json

import pytest
import torch
from conftest import compose_cfg, stats_rows
from test_reliability import assert_kill_resumes

from gp_torchrl.algorithms import ALGORITHMS
from gp_torchrl.algorithms.algorithm import RunContext
from gp_torchrl.algorithms.injection import fittest, worst
from gp_torchrl.rl.spaces import EnvSpaces
from gp_torchrl.run.config import ConfigError
from gp_torchrl.run.experiment import run, validate
from gp_torchrl.run.reporting import algo_label
from gp_torchrl.trees.evolution import Individual
from gp_torchrl.trees.export import parse_tree, to_string

BASE = [
    "evolution.mu=4", "evolution.lambda_=4", "evolution.generations=4",
    "algo.train_episodes=2", "algo.eval_episodes=1", "algo.lanes_per_individual=2",
    "env.max_episode_steps=40", "final_eval_episodes=3", "progress=false",
]
TINY = {"gpdqn": [*BASE, "buffer=shared", "buffer.warmup=16"],
        # (conf/tuned/cartpole_pg.yaml's final validation off: MAIN_TINY predates it)
        "pg": ["algo=pg", *BASE, "algo.pg.steps_per_batch=8", "final_validation.candidates=0"],
        # Box actions: the learner is a tree actor trained by TD3 (injection.BoxInjector)
        "pg_box": ["algo=pg", "env=pendulum", *BASE, "algo.pg.steps_per_batch=8"]}
INJECTION = ["algo.injection.every=2", "algo.injection.warmup=16", "algo.injection.updates=20"]

# main's outputs of TINY (commit cf375c1, before algo.injection existed; f03ab9e's are the
# same; this machine's torch): SHA-256 of best.json, pareto.json and stats.csv's rows
# without wall_s
MAIN_TINY = {
    "gpdqn": {
        "best.json": "306dfd7c182afe82b714cce848c5a0c20bad9b8cbdc6e65aa3372bf550100f1f",
        "pareto.json": "eec1d46d68b348c4168140303abf12e0a464efe271aa509211a2d885dfdfd2b4",
        "stats": "4fcb90a6f24f66bc0229915429cc6c04939dbbc14be7880cc8cd0800f75fde2e",
    },
    "pg": {
        "best.json": "c1b84d5f9529d667dfc55bc9a248ee5ec4dcd72b70ae8c848651287cb2858e5d",
        "pareto.json": "57d285554de873c7c1742396740d636f66d580b101976e3df57345de4ec5370d",
        "stats": "2bf4f404f67a0fc57a5c7ebe458972bdcf01c87a22aa62099b763f9d5cec69ad",
    },
}
ALGOS = list(TINY)
# the known trees of the learner in test_an_injection_replaces_the_worst_survivor...
KNOWN = {"gpdqn": ("add(x2, 0.5)", "mul(x3, -0.25)"), "pg": ("add(x2, 0.5)", "mul(x3, -0.25)"),
         "pg_box": ("add(mul(x2, -0.25), 0.5)",)}
SPACES = {"pg_box": EnvSpaces(3, "box", 1, (-2.0,), (2.0,))}


def fingerprint(folder) -> dict:
    with open(folder / "stats.csv") as file:
        rows = [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(file)]
    prints = {name: hashlib.sha256((folder / name).read_bytes()).hexdigest()
              for name in ("best.json", "pareto.json")}
    prints["stats"] = hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest()
    return prints


@pytest.mark.parametrize("algo", ["gpdqn", "pg"])
def test_every_0_gives_mains_outputs_bit_for_bit_and_injection_changes_them(algo, tmp_path):
    run(compose_cfg([*TINY[algo], "algo.injection.every=0"]), tmp_path / "off")
    assert fingerprint(tmp_path / "off") == MAIN_TINY[algo]
    assert not list((tmp_path / "off").glob("learner-*.pt"))
    run(compose_cfg([*TINY[algo], *INJECTION]), tmp_path / "on")
    assert fingerprint(tmp_path / "on") != MAIN_TINY[algo]
    assert (tmp_path / "on" / "learner-4.pt").is_file()
    # generation 2 and 4 assess the injected copy on eval_episodes (1) more episodes
    assert [int(row["episodes"]) for row in stats_rows(tmp_path / "on")] == [12, 24, 37, 49, 62]
    # best.json records it, and its rows are tabled and plotted apart (algo+injection)
    on, off = (json.loads((tmp_path / name / "best.json").read_text()) for name in ("on", "off"))
    assert "injection" not in off and on["injection"]["every"] == 2
    assert on["injection"]["learner_updates"] > 0
    assert (algo_label(algo, on), algo_label(algo, off)) == (f"{algo}+injection", algo)


@pytest.mark.parametrize("algo", ALGOS)
def test_an_injection_replaces_the_worst_survivor_and_keeps_the_population_size(algo):
    torch.manual_seed(0)
    cfg = compose_cfg([*TINY[algo], *INJECTION])
    spaces = SPACES.get(algo)
    n_inputs, n_actions = (4, 2) if spaces is None else (spaces.n_inputs, spaces.n_actions)
    algorithm = ALGORITHMS[algo.split("_")[0]](
        cfg, RunContext(cfg, n_inputs=n_inputs, n_actions=n_actions, spaces=spaces))
    population = algorithm.initial_population()
    injector = algorithm.injector
    assert to_string(injector.individual) == to_string(fittest(population))
    stored = len(injector.replay.buffer)
    assert stored > 0  # every counted transition of the population's training
    seen = {}
    select, injected = algorithm.select, injector.injected
    algorithm.select = lambda pool, k: seen.setdefault("survivors", list(select(pool, k)))
    # (the survivors as they were before the injection: inject() replaces one in place)
    injector.injected = lambda: (seen.setdefault("before", list(seen["survivors"])),
                                 seen.setdefault("new", injected()))[1]
    # generation 1: no injection, the learner (here of known trees with constants) trains on
    # the grown replay
    injector.reset_to(Individual(parse_tree(text, algorithm.pset) for text in KNOWN[algo]))
    before = injector.forest.constants.detach().clone()
    assert sorted(before.flatten().tolist()) == [-0.25, 0.5]
    population = algorithm.next_generation(population, 1)
    assert "new" not in seen and population == seen.pop("survivors")
    assert len(injector.replay.buffer) > stored and injector.updates == 20
    assert not torch.equal(before, injector.forest.constants.detach())
    population = algorithm.next_generation(population, 2)
    survivors, (new, diverged) = seen["before"], seen["new"]
    assert len(population) == cfg.evolution.mu == len(survivors)
    out = worst(survivors)
    assert population[out] is new and not diverged
    assert [ind for ind in population if ind is not new] == survivors[:out] + survivors[out + 1:]
    assert len(new.returns) == cfg.algo.eval_episodes and new.fitness.valid
    assert new.fitness.values[0] == sum(new.returns) / len(new.returns)
    # the worst had no better fitness than any survivor; the learner restarts from the fittest
    assert all(survivors[out].fitness.values[0] <= ind.fitness.values[0] for ind in survivors)
    assert to_string(injector.individual) == to_string(fittest(population))


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_a_killed_run_with_injection_resumes_to_the_uninterrupted_outputs(algo, tmp_path):
    overrides = [*TINY[algo], *INJECTION, "evolution.generations=8"]
    killed, reference = assert_kill_resumes(tmp_path, overrides, generations=8)
    # the learner's last state too (its constants, Adam, target and replay), entry by entry
    # (torch.save's bytes of equal contents may differ)
    states = [torch.load(folder / "learner-8.pt", weights_only=True)
              for folder in (killed, reference)]
    assert differences(*states) == []


def differences(a, b, where: str = "") -> list[str]:
    """Where two loaded states differ (nested dicts and lists of tensors and plain values)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where}: keys {sorted(map(str, set(a) ^ set(b)))}"]
        return [d for k in a for d in differences(a[k], b[k], f"{where}/{k}")]
    if isinstance(a, list | tuple) and isinstance(b, list | tuple) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True))
                for d in differences(x, y, f"{where}[{i}]")]
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        same = a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
        return [] if same else [where]
    return [] if type(a) is type(b) and a == b else [where]


BAD_VALUES = {
    "algo.injection.every=-1": "algo.injection.every",
    "algo.injection.updates=0": "algo.injection.updates",
    "algo.injection.lr=0": "algo.injection.lr",
    "algo.injection.warmup=100": "algo.injection.warmup (100) must be at most",
    "algo.injection.critic_hidden=0": "algo.injection.critic_hidden",
    "algo.injection.critic_lr=0": "algo.injection.critic_lr",
    "algo.injection.tau=1.5": "algo.injection.tau",
    "algo.injection.policy_delay=0": "algo.injection.policy_delay",
    "algo.injection.policy_noise=-0.1": "algo.injection.policy_noise",
    "algo.injection.noise_clip=-1": "algo.injection.noise_clip",
    "algo.injection.grad_clip=0": "algo.injection.grad_clip",
}


@pytest.mark.parametrize("override", list(BAD_VALUES))
def test_bad_values_of_the_new_keys_are_refused_in_one_line(override):
    overrides = [*TINY["gpdqn"], *INJECTION, override]
    if "warmup" in override:
        overrides.append("algo.injection.capacity=50")
    with pytest.raises(ConfigError) as error:
        validate(compose_cfg(overrides))
    message = str(error.value)
    assert BAD_VALUES[override] in message and "\n" not in message, message


def test_the_box_learner_stores_the_actions_clipped_and_keeps_its_critics_across_injections():
    """pg on a Box env: the shared replay holds the population's actions as the env took
    them (clipped to the bounds, where pg's Gaussian samples are not); an injection restarts
    the actor from the fittest and keeps the critics (TD3's, trained on all the experience)."""
    torch.manual_seed(0)
    cfg = compose_cfg([*TINY["pg_box"], *INJECTION, "algo.pg.init_std=2"])
    spaces = SPACES["pg_box"]
    algorithm = ALGORITHMS["pg"](cfg, RunContext(cfg, n_inputs=3, n_actions=1, spaces=spaces))
    population = algorithm.initial_population()
    injector = algorithm.injector
    stored = injector.replay.buffer[:]
    actions = stored["action"]
    assert actions.abs().max() == 2.0 and (actions.abs() == 2.0).any()  # clipped samples
    assert actions.dtype == torch.float32 and actions.shape[-1] == 1
    population = algorithm.next_generation(population, 1)  # trains the critics and the actor
    assert injector.learner_updates == 20
    critics = lambda: {k: v.clone() for k, v in injector.loss.state_dict().items()  # noqa: E731
                       if "qvalue" in k}
    seen, reset_to = {}, injector.reset_to
    injector.reset_to = lambda ind: (seen.setdefault("before", critics()), reset_to(ind))
    population = algorithm.next_generation(population, 2)  # an injection, then the reset
    assert seen["before"] and to_string(injector.individual) == to_string(fittest(population))
    assert differences(seen["before"], critics()) == []
    assert len(population) == cfg.evolution.mu
