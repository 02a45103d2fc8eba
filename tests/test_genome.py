"""The genome interface (gp_torchrl.genome.Genome): every algorithm's genome provides all of it,
and what it provides fits together (compile, key, complexity, smaller variants, the checkpoint
form and the JSON entry)."""

import json
import random

import numpy as np
import pytest
import torch
from conftest import compose_cfg

from gp_torchrl.algorithms.algorithm import RunContext
from gp_torchrl.genome import Genome
from gp_torchrl.linear import ProgramGenome
from gp_torchrl.trees.trees import TreeGenome

MEMBERS = [name for name in dir(Genome) if not name.startswith("_")] + [
    "toolbox", "state_keys", "state_required"]

# (overrides, n_inputs, n_actions, the genome class)
ALGORITHMS = {
    "gpdqn": (["algo=gpdqn", "env=mountaincar"], 2, 3, TreeGenome),
    "treegp": (["algo=treegp", "env=cartpole"], 4, 2, TreeGenome),
    "lineargp": (["algo=lineargp", "env=mountaincar"], 2, 3, ProgramGenome),
    "pg": (["algo=pg", "env=cartpole"], 4, 2, TreeGenome),
}


def algorithm_for(name):
    from gp_torchrl.run.experiment import ALGORITHMS as BUILT

    overrides, n_inputs, n_actions, _ = ALGORITHMS[name]
    cfg = compose_cfg(overrides)
    return BUILT[name](cfg, RunContext(cfg, n_inputs=n_inputs, n_actions=n_actions))


def test_the_protocol_names_what_algorithm_uses():
    assert {"compile", "vary", "smaller_variants", "key", "complexity", "to_entry", "save",
            "load", "check_loaded"} <= set(MEMBERS)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_each_algorithms_genome_provides_every_member(name):
    algorithm = algorithm_for(name)
    genome = algorithm.genome
    assert type(genome) is ALGORITHMS[name][3]
    assert isinstance(genome, Genome)
    missing = [member for member in MEMBERS if not hasattr(genome, member)]
    assert missing == []
    # a checkpoint is checked before an algorithm is built: on the class, the genome's keys
    assert type(algorithm).state_keys == genome.state_keys
    assert type(algorithm).state_required == genome.state_required


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_a_genomes_forms_fit_together(name):
    """On a random population: the compiled module gives [K, B, A] outputs, save/load keeps the
    key and the compiled outputs, every smaller variant is smaller and another entry, and the
    JSON entry names the complexity the genome gives."""
    random.seed(3)
    torch.manual_seed(3)
    algorithm = algorithm_for(name)
    genome = algorithm.genome
    population = (algorithm.initial_trees(6) if name in ("gpdqn", "pg")
                  else algorithm.new_individuals(6))
    _, n_inputs, n_actions, _ = ALGORITHMS[name]
    outputs = 1 if name == "treegp" else n_actions  # Tree GP: one bool tree for two actions
    obs = torch.randn(len(population), 5, n_inputs)
    with torch.no_grad():
        out = genome.compile(population)(obs)
    assert out.shape == (len(population), 5, outputs)
    # one edit smaller: a tree node fewer (so less complex), or one effective instruction fewer
    # (which may make an intron before it effective: not always less complex)
    size = len if name == "lineargp" else genome.complexity
    n_variants = 0
    for ind in population:
        ind.fitness.values = (1.0, float(genome.complexity(ind)))
        ind.returns = [1.0, np.nan]
        state = json.loads(json.dumps(genome.save(ind), allow_nan=True))
        assert set(state) <= set(genome.state_keys) and set(genome.state_required) <= set(state)
        loaded = genome.load(state)
        genome.check_loaded(loaded)
        assert genome.key(loaded) == genome.key(ind)
        assert genome.complexity(loaded) == genome.complexity(ind)
        for variant in genome.smaller_variants(ind):
            assert size(variant) < size(ind)
            assert genome.key(variant) != genome.key(ind)
            n_variants += 1
        entry = genome.to_entry(ind, env="E", algo=name, return_mean=1.0)
        assert entry["complexity"] == genome.complexity(ind) and entry["algo"] == name
    assert n_variants > 0
    loaded = [genome.load(genome.save(ind)) for ind in population]
    with torch.no_grad():
        assert torch.equal(genome.compile(loaded)(obs), out)


def test_every_algorithm_class_carries_its_genomes_checkpoint_keys():
    """experiment checks a checkpoint's individuals with the class's keys, before it builds the
    algorithm: they must be its genome's."""
    from gp_torchrl.run.experiment import ALGORITHMS as BUILT

    genomes = {"gpdqn": TreeGenome, "treegp": TreeGenome, "distill": TreeGenome,
               "pg": TreeGenome, "lineargp": ProgramGenome}
    assert set(BUILT) == set(genomes)
    for name, algorithm in BUILT.items():
        genome = genomes[name]
        assert (algorithm.state_keys, algorithm.state_required) == (
            genome.state_keys, genome.state_required), name
