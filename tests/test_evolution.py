"""Variation and NSGA-II selection shared by the algorithms."""

import random

import numpy as np
from deap import gp

from gp_torchrl.trees.evolution import (
    Individual,
    gaussian_constant_mutation,
    init_population,
    linear_height,
    linear_population,
    make_toolbox,
    max_height,
    select_nsga2,
    term_mutation,
    vary,
    within_complexity,
)
from gp_torchrl.trees.export import parse_tree
from gp_torchrl.trees.primitives import make_pset


def hand_made(fitnesses):
    pset = make_pset(2)
    population = []
    for ret, comp in fitnesses:
        ind = Individual([gp.PrimitiveTree.from_string("add(x0, x1)", pset)])
        ind.fitness.values = (ret, comp)
        population.append(ind)
    return population


def test_nsga2_keeps_the_pareto_front_of_return_and_complexity():
    # (return, complexity): front = {(100, 10), (50, 3), (10, 1)};
    # dominated: (40, 5), (5, 9), (90, 12)
    fitnesses = [(100, 10), (40, 5), (50, 3), (5, 9), (10, 1), (90, 12)]
    population = hand_made(fitnesses)
    survivors = select_nsga2(population, 3)
    assert sorted(ind.fitness.values for ind in survivors) == [(10, 1), (50, 3), (100, 10)]


def test_nsga2_fills_from_the_next_front_by_crowding():
    fitnesses = [(100, 10), (50, 3), (10, 1), (90, 12), (40, 5), (30, 6)]
    population = hand_made(fitnesses)
    survivors = select_nsga2(population, 4)
    values = {ind.fitness.values for ind in survivors}
    assert {(10, 1), (50, 3), (100, 10)} <= values
    # second front is {(90, 12), (40, 5)} ((30, 6) is dominated by (40, 5)): one of those
    (fourth,) = values - {(10, 1), (50, 3), (100, 10)}
    assert fourth in [(40, 5), (90, 12)]


def test_nsga2_with_distinct_objectives_takes_copies_of_a_point_last():
    # ten copies of the trivial (-200, 3) and of (-120, 20) beside five distinct dominated points
    fitnesses = ([(-200, 3)] * 10 + [(-110, 30)] + [(-120, 20)] * 3
                 + [(-150, 25), (-130, 40), (-160, 35), (-140, 45), (-125, 50)])
    population = hand_made(fitnesses)
    plain = select_nsga2(population, 6)
    # DEAP's NSGA-II: every copy is on the first front, which fills the six places
    assert sorted(ind.fitness.values for ind in plain).count((-200, 3)) >= 3
    survivors = select_nsga2(population, 6, distinct=True)
    values = [ind.fitness.values for ind in survivors]
    assert len(set(values)) == 6  # one of each point first
    assert {(-200, 3), (-110, 30), (-120, 20)} <= set(values)
    # the copy kept is the first one of its point in the pool
    assert survivors[values.index((-200, 3))] is population[0]
    assert survivors[values.index((-120, 20))] is population[11]


def test_nsga2_with_distinct_objectives_fills_with_copies_when_points_run_out():
    fitnesses = [(-200, 3)] * 5 + [(-110, 30), (-120, 20), (-120, 20)]
    population = hand_made(fitnesses)
    survivors = select_nsga2(population, 5, distinct=True)
    values = sorted(ind.fitness.values for ind in survivors)
    assert len(survivors) == len({id(ind) for ind in survivors}) == 5
    # the three points, then two copies chosen by NSGA-II among the copies
    assert {(-200, 3), (-110, 30), (-120, 20)} <= set(values)
    assert population[0] in survivors and population[5] in survivors and population[6] in survivors


def test_distinct_objectives_is_the_survivor_choice_of_gpdqn_and_treegp_not_lineargp():
    from pathlib import Path

    import pytest
    from hydra import compose, initialize_config_dir

    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.run.experiment import ALGORITHMS, ConfigError, validate

    conf = Path(__file__).resolve().parent.parent / "conf"
    population = hand_made([(-200, 3)] * 6 + [(-110, 30), (-120, 20), (-150, 25)])
    for algo in ("gpdqn", "treegp"):
        chosen = {}
        for distinct in (False, True):
            with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
                cfg = compose("config", overrides=[
                    "env=mountaincar", f"algo={algo}",
                    f"evolution.distinct_objectives={str(distinct).lower()}"])
            validate(cfg)
            algorithm = ALGORITHMS[algo](cfg, RunContext(cfg, 2, 3))
            chosen[distinct] = [ind.fitness.values for ind in algorithm.select(population, 4)]
        assert chosen[False].count((-200, 3)) >= 2, algo  # DEAP's: copies on the first front
        assert len(set(chosen[True])) == 4, algo
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose("config", overrides=["algo=lineargp", "evolution.distinct_objectives=true"])
        assert compose("config", overrides=["env=mountaincar"]).evolution.distinct_objectives
    with pytest.raises(ConfigError, match="distinct_objectives is for NSGA-II"):
        validate(cfg)


def test_vary_makes_lambda_new_individuals_within_the_height_limit():
    random.seed(0)
    pset = make_pset(4)
    population = init_population(pset, 10, 3, min_depth=2, max_depth=6)
    for ind in population:
        ind.fitness.values = (0.0, ind.complexity)
    toolbox = make_toolbox(pset, height_limit=7)
    offspring = vary(population, toolbox, 40, cxpb=0.4, mutpb=0.5)
    assert len(offspring) == 40
    assert all(len(child) == 3 for child in offspring)
    assert all(not child.fitness.valid for child in offspring)
    assert all(max_height(child) <= 7 for child in offspring)
    # the parents are untouched: offspring are clones, never the parents themselves
    assert all(ind.fitness.valid for ind in population)
    assert not {id(child) for child in offspring} & {id(ind) for ind in population}


def test_gaussian_constant_mutation_moves_only_constants():
    random.seed(1)
    pset = make_pset(2)
    ind = Individual([parse_tree("add(mul(x0, 2.0), sub(x1, -1.5))", pset)])
    (ind,) = gaussian_constant_mutation(ind, sigma=0.1)
    names = [node.name for node in ind[0]]
    assert names == ["add", "mul", "x0", "const", "sub", "x1", "const"]
    values = [node.value for node in ind[0] if node.name == "const"]
    assert values[0] != 2.0 and abs(values[0] - 2.0) < 1.0
    assert values[1] != -1.5 and abs(values[1] + 1.5) < 1.0


def test_absolute_constant_mutation_moves_a_zero_constant_relative_does_not():
    random.seed(2)
    pset = make_pset(1)
    relative = Individual([parse_tree("add(x0, 0.0)", pset)])
    (relative,) = gaussian_constant_mutation(relative, sigma=0.1, relative=True)
    assert relative[0][2].value == 0.0  # sigma * |0| = 0: a relative step cannot leave zero
    absolute = Individual([parse_tree("add(x0, 0.0)", pset)])
    (absolute,) = gaussian_constant_mutation(absolute, sigma=0.1, relative=False)
    assert absolute[0][2].value != 0.0 and abs(absolute[0][2].value) < 1.0


def test_linear_population_is_sums_of_scaled_distinct_inputs_and_one_bias():
    """Each tree: a balanced add of mul(c, x_i) over k distinct inputs (k within terms) and
    one constant; its height is linear_height(k) at most; the same seed, the same trees."""
    pset = make_pset(8, "gpdqn")
    random.seed(3)
    population = linear_population(pset, 50, 4, terms=[0, 5])
    random.seed(3)
    assert [[str(t) for t in ind] for ind in linear_population(pset, 50, 4, terms=[0, 5])] == \
        [[str(t) for t in ind] for ind in population]
    seen_k = set()
    for ind in population:
        assert len(ind) == 4
        for tree in ind:
            names = [node.name for node in tree if isinstance(node, gp.Primitive)]
            inputs = [node.name for node in tree if node.name in pset.arguments]
            constants = [n for n in tree if isinstance(type(n), gp.MetaEphemeral)]
            k = len(inputs)
            seen_k.add(k)
            assert 0 <= k <= 5 and len(set(inputs)) == k
            assert names.count("mul") == k and names.count("add") == k
            assert len(constants) == k + 1 and len(tree) == 4 * k + 1
            assert tree.height <= linear_height(k)
            for i, node in enumerate(tree):  # every input is scaled by a constant
                if node.name in pset.arguments:
                    assert tree[i - 2].name == "mul" and isinstance(type(tree[i - 1]),
                                                                    gp.MetaEphemeral)
    assert seen_k == {0, 1, 2, 3, 4, 5}
    x = np.random.default_rng(0).normal(size=(8, 16))
    for tree in population[0]:  # the value is sum c_i x_i + c (numpy reference compile)
        value = gp.compile(tree, pset)(*x)
        coefficients = dict.fromkeys(pset.arguments, 0.0)
        nodes = list(tree)
        for i, node in enumerate(nodes):
            if node.name in pset.arguments:
                coefficients[node.name] = nodes[i - 1].value
        bias = [n.value for i, n in enumerate(nodes) if isinstance(type(n), gp.MetaEphemeral)
                and not (i + 1 < len(nodes) and nodes[i + 1].name in pset.arguments)]
        expected = sum(coefficients[f"x{j}"] * x[j] for j in range(8)) + bias[0]
        np.testing.assert_allclose(np.broadcast_to(value, (16,)), expected, rtol=1e-12)


def test_linear_population_refuses_what_it_cannot_build():
    import pytest

    with pytest.raises(ValueError, match="terms"):
        linear_population(make_pset(3, "gpdqn"), 2, 2, terms=[1, 4])
    with pytest.raises(ValueError, match="add and mul"):
        linear_population(make_pset(3, ["sub", "div"]), 2, 2, terms=[1, 2])


def test_term_mutation_adds_drops_or_changes_one_linear_term_and_stays_linear():
    """Every move keeps a linear tree a sum of mul(c, x_i) and constants; over many draws it
    adds a term, drops one and changes an input, on one tree at a time."""
    pset = make_pset(8, "gpdqn")
    random.seed(5)
    (ind,) = linear_population(pset, 1, 3, terms=[2, 3])
    moves = set()
    for _ in range(300):
        before = [list(tree) for tree in ind]
        term_mutation(ind, pset)
        changed = [a for a in range(3) if list(ind[a]) != before[a]]
        assert len(changed) <= 1
        for tree in ind:
            for i, node in enumerate(tree):
                if node.name in pset.arguments:  # an input is always scaled by a constant
                    assert tree[i - 2].name == "mul"
                assert node.name in ("add", "mul", *pset.arguments) or isinstance(
                    type(node), gp.MetaEphemeral)
        if changed:
            old, new = before[changed[0]], ind[changed[0]]
            reads = (sum(n.name in pset.arguments for n in old),
                     sum(n.name in pset.arguments for n in new))
            moves.add("add" if reads[1] > reads[0] else "drop" if reads[1] < reads[0]
                      else "swap")
    assert moves == {"add", "drop", "swap"}


def test_complexity_limit_keeps_offspring_and_initial_individuals_within_it():
    pset = make_pset(4, "gpdqn")
    random.seed(2)
    toolbox = make_toolbox(pset, height_limit=8, complexity_limit=12)
    population = within_complexity(
        lambda n: init_population(pset, n, 2, min_depth=1, max_depth=4), 30, 12)
    assert all(ind.complexity <= 12 for ind in population)
    for ind in population:
        ind.fitness.values = (0.0, ind.complexity)
    for _ in range(5):
        offspring = vary(population, toolbox, 30, 0.3, 0.6)
        assert all(ind.complexity <= 12 for ind in offspring)
    # without a limit the same draws grow past it
    random.seed(2)
    free = init_population(pset, 30, 2, min_depth=1, max_depth=4)
    assert max(ind.complexity for ind in free) > 12
