"""The memetic constant search of the baselines (``algo.constant_search``): common start states,
constant perturbation, the paired (1+1) step, and runs that use it."""

import json
import random

import pytest
import torch
from conftest import RUNS, TREEGP_RUN, compose_cfg, stats_rows, train
from deap import gp

from gp_torchrl.algorithms.constant_search import ConstantSearch, ConstantSearchSettings
from gp_torchrl.linear import (
    Instruction,
    Program,
    delete_effective,
    effective_instructions,
    insert_input_term,
    make_spec,
    reference_outputs,
)
from gp_torchrl.linear import perturb_constants as perturb_program_constants
from gp_torchrl.rl.envs import lane_seeds, make_lanes, reseed
from gp_torchrl.trees.evolution import (
    Individual,
    insert_linear,
    perturb_constants,
    perturb_value,
    scale_output,
)
from gp_torchrl.trees.export import parse_tree, to_string
from gp_torchrl.trees.primitives import make_pset


# --- common start states --------------------------------------------------------------------------
def first_observations(env) -> torch.Tensor:
    return env.reset()["observation"]


def test_common_reseed_starts_every_individual_from_the_same_states():
    env = make_lanes("MountainCar-v0", 3, 4, seed=0)
    try:
        reseed(env, 7, common=True)
        common = first_observations(env)  # [3, 4, 2]
        reseed(env, 7)
        plain = first_observations(env)
    finally:
        env.close()
    for k in (1, 2):
        assert torch.equal(common[k], common[0])
    assert len(set(common[0, :, 0].tolist())) == 4  # the lanes of one individual differ
    # lane j of every individual has the seed of lane j of the first one in a plain reseed
    assert torch.equal(common[0], plain[0])
    assert not torch.equal(plain[1], plain[0])
    assert lane_seeds(7, 4) == lane_seeds(7, 12)[:4]


# --- perturbation ---------------------------------------------------------------------------------
PSET = make_pset(2, "small", output_type=float, constant_range=(-1.0, 1.0))


def constants_of(ind) -> list[float]:
    return [node.value for tree in ind for node in tree if isinstance(type(node), gp.MetaEphemeral)]


def names_of(ind) -> list[str]:
    return [node.name if not isinstance(type(node), gp.MetaEphemeral) else "c"
            for tree in ind for node in tree]


def test_tree_perturbation_changes_constants_only_and_at_least_one():
    random.seed(3)
    base = Individual([parse_tree("add(x0, 0.8839)", PSET), parse_tree("x1", PSET),
                       parse_tree("div(0.2809, x1)", PSET)])
    for rate in (0.0, 0.7, 1.0):
        ind = Individual([gp.PrimitiveTree(list(tree)) for tree in base])
        assert perturb_constants(ind, rate=rate, log_sigma=0.5, sigma=0.1)
        changed = [a != b for a, b in zip(constants_of(ind), constants_of(base), strict=True)]
        assert names_of(ind) == names_of(base)
        assert sum(changed) >= 1
        if rate == 0.0:
            assert sum(changed) == 1  # none drawn: one is changed anyway
        if rate == 1.0:
            assert all(changed)
    assert to_string(base) == ["add(x0, 0.8839)", "x1", "div(0.2809, x1)"]  # copies changed
    plain = Individual([parse_tree("mul(x0, x1)", PSET)])
    assert not perturb_constants(plain, rate=1.0, log_sigma=0.5, sigma=0.1)
    assert to_string(plain) == ["mul(x0, x1)"]


def test_perturb_value_takes_log_scale_and_additive_steps():
    random.seed(0)
    values = [perturb_value(0.5, log_sigma=0.5, sigma=0.1) for _ in range(2000)]
    same_sign = [v for v in values if v > 0]
    assert len(same_sign) == len(values)  # from 0.5 neither step crosses zero at these sigmas
    ratios = sorted(v / 0.5 for v in values)
    # log-scale steps reach factors of 2 and 1/2 (|N(0, 0.5)| > ln 2 about 17 % of them)
    assert ratios[0] < 0.5 and ratios[-1] > 2.0
    # at zero a log-scale step stays there, an additive one (N(0, sigma * 0.1)) leaves it
    at_zero = [perturb_value(0.0, log_sigma=0.5, sigma=0.1) for _ in range(50)]
    assert 0.0 in at_zero and any(v != 0.0 for v in at_zero)
    assert max(abs(v) for v in at_zero) < 0.1


def test_linear_gp_perturbation_changes_only_the_constants_effective_code_reads():
    random.seed(1)
    spec = make_spec(2, 3, ops="small")
    first = spec.constant_offset
    program = Program([
        Instruction("mul", 3, 1, first + 4),  # intron: r3 is no output and never read
        Instruction("sub", 2, 5, first + 1),  # r2 = x1 - c1 (x0, x1: registers 4, 5)
        Instruction("add", 0, 2, first + 6),  # r0 = r2 + c6
    ], spec)
    assert effective_instructions(program) == [1, 2]
    obs = torch.randn(16, 2).double().numpy()
    before = reference_outputs(program, obs)
    mutant = Program(list(program), spec)
    assert perturb_program_constants(mutant, rate=1.0, log_sigma=0.5, sigma=0.1)
    assert list(mutant) == list(program)
    changed = [i for i, (a, b) in enumerate(zip(mutant.spec.constants, spec.constants,
                                                strict=True)) if a != b]
    assert changed == [1, 6]  # c4 is read only by the intron
    assert not (reference_outputs(mutant, obs) == before).all()
    no_constants = Program([Instruction("add", 0, 4, 5)], spec)
    assert not perturb_program_constants(no_constants, rate=1.0, log_sigma=0.5, sigma=0.1)
    assert no_constants.spec == spec


@pytest.mark.parametrize("algo", ["treegp", "lineargp"])
def test_mutation_rate_makes_mutants_by_the_algorithms_own_mutation(algo):
    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.run.experiment import ALGORITHMS

    cfg = compose_cfg([f"algo={algo}", "env=mountaincar"])
    ctx = RunContext(cfg, n_inputs=2, n_actions=3)
    algorithm = ALGORITHMS[algo](cfg, ctx)
    random.seed(5)
    if algo == "treegp":
        ind = Individual([parse_tree(text, algorithm.pset) for text in ("x0", "x1", "x0")])
        shape = lambda i: to_string(i)  # noqa: E731
    else:
        spec = algorithm.spec
        ind = Program([Instruction("add", 0, 4, 5), Instruction("sub", 2, 5, 4)], spec)
        shape = lambda p: (list(p), p.spec)  # noqa: E731
    before = shape(ind)
    assert algorithm.perturbed(ind) is None  # no constants, no mutation
    algorithm.constant_search.settings.mutation_rate = 1.0
    mutants = [algorithm.perturbed(ind) for _ in range(10)]
    assert shape(ind) == before  # the parent is untouched
    assert all(m is not None and m is not ind and not m.returns for m in mutants)
    assert any(shape(m) != before for m in mutants)


def which_insertion(before: gp.PrimitiveTree, after: gp.PrimitiveTree):
    """``(position, primitive name, constant)`` when ``after`` is ``before`` with the subtree at
    ``position`` replaced by ``prim(subtree, constant)``, else None."""
    def same(nodes, others):
        def key(node):
            return node.name, getattr(node, "value", None)
        return [key(n) for n in nodes] == [key(n) for n in others]

    for i in range(len(before)):
        where = before.searchSubtree(i)
        end = where.stop + 1
        head, body, tail = before[:i], before[where], before[where.stop:]
        if (len(after) == len(before) + 2 and after[i].name in ("add", "mul")
                and same(after[:i], head) and same(after[i + 1:end], body)
                and isinstance(type(after[end]), gp.MetaEphemeral)
                and same(after[end + 1:], tail)):
            return i, after[i].name, after[end].value
    return None


def test_insert_linear_shifts_or_scales_a_subtree_that_reads_an_input():
    """insert_linear: add(s, c) or mul(s, c) in place of one random float subtree s that reads an
    input (never above a constant-only subtree, never a bool one), c a new constant in the
    constant range, within the height limit; both kinds and every such place get drawn; False,
    with nothing changed, where no place fits."""
    pset = make_pset(2, "small", constant_range=(-1.0, 1.0))
    texts = ("x0", "add(x1, 0.5)", "if_then_else(gt(x0, 0.25), x1, 2.0)")
    base = [parse_tree(text, pset) for text in texts]
    seen = set()
    random.seed(11)
    for _ in range(300):
        ind = Individual(gp.PrimitiveTree(list(tree)) for tree in base)
        assert insert_linear(ind, pset, height_limit=17)
        changed = [a for a in range(3) if to_string(ind[a]) != to_string(base[a])]
        assert len(changed) == 1
        a = changed[0]
        found = which_insertion(base[a], ind[a])
        assert found is not None, to_string(ind[a])
        i, name, c = found
        assert -1.0 <= c <= 1.0
        seen.add((a, i, name))
    # the float places reading an input: tree 0: x0; tree 1: the add and its x1; tree 2: the
    # root, gt's x0 and the x1 (not gt itself: bool; not the constants: they read nothing)
    places = {(0, 0), (1, 0), (1, 1), (2, 0), (2, 2), (2, 4)}
    assert seen == {(a, i, name) for a, i in places for name in ("add", "mul")}
    ind = Individual([parse_tree("add(x0, x1)", pset)])  # height 1: no place under a limit of 1
    assert not insert_linear(ind, pset, height_limit=1)
    assert to_string(ind) == ["add(x0, x1)"]
    assert insert_linear(ind, pset, height_limit=2)
    assert ind[0].height == 2
    assert not insert_linear(Individual([parse_tree("0.5", pset)]), pset, height_limit=17)


def test_insert_input_term_adds_a_shifted_or_scaled_input_that_reaches_an_output():
    """insert_input_term: one new instruction r[d] = x_i + c or x_i * c, d live at its place
    (so it is effective), never right after a branch, c a constant register no effective
    instruction read, set uniform on the range; every place, input, op and free constant gets
    drawn; nothing else changes. False, with nothing changed, where nothing fits."""
    spec = make_spec(2, 3, ops="small", max_length=6)
    first, x0 = spec.constant_offset, spec.input_offset
    program = Program([
        Instruction("mul", 3, x0, first + 4),      # intron: r3 is never read
        Instruction("if_gt", 0, x0 + 1, first),    # guards the next one
        Instruction("sub", 2, x0 + 1, first + 1),  # r2 = x1 - c1 (if x1 > c0)
        Instruction("add", 0, 2, first + 6),       # r0 = r2 + c6
    ], spec)
    free = {c for c in range(spec.n_constants) if c not in (0, 1, 6)}  # c4: the intron's
    seen = set()
    random.seed(5)
    for _ in range(600):
        mutant = Program(list(program), spec)
        assert insert_input_term(mutant, (2.0, 3.0))
        assert len(mutant) == len(program) + 1
        index = next(i for i in range(len(mutant))
                     if i == len(program) or mutant[i] != program[i])
        assert list(mutant[:index]) + list(mutant[index + 1:]) == list(program)
        ins = mutant[index]
        assert index != 2  # right after the branch
        assert ins.op in ("add", "mul") and ins.a in (x0, x0 + 1)
        c = ins.b - first
        assert c in free
        assert 2.0 <= mutant.spec.constants[c] <= 3.0
        assert [v for i, v in enumerate(mutant.spec.constants) if i != c] == \
            [v for i, v in enumerate(spec.constants) if i != c]
        assert index in effective_instructions(mutant)
        seen.add((index, ins.dest, ins.op, ins.a, c))
    # the calculation registers live at the places 0, 1, 3 and 4: r0 is written by the last
    # instruction, r2 only under the branch (so it stays live before it)
    expected_dests = {0: {1, 2}, 1: {1, 2}, 3: {1, 2}, 4: {0, 1, 2}}
    assert {(i, d) for i, d, *_ in seen} == {(i, d) for i, ds in expected_dests.items()
                                             for d in ds}
    assert {(op, a, c) for *_, op, a, c in seen} == {
        (op, a, c) for op in ("add", "mul") for a in (x0, x0 + 1) for c in free}
    full = Program(list(program) + [Instruction("add", 1, x0, first)] * 2, spec)  # length 6
    assert not insert_input_term(full, (2.0, 3.0))
    assert list(full) == list(program) + [Instruction("add", 1, x0, first)] * 2
    small = make_spec(2, 3, ops="small", constants=(1.0, 2.0))
    x0, first = small.input_offset, small.constant_offset
    busy = Program([Instruction("add", 0, x0, first), Instruction("mul", 1, x0, first + 1)],
                   small)
    assert not insert_input_term(busy, (2.0, 3.0))  # every constant is read
    assert len(busy) == 2 and busy.spec == small
    no_add = make_spec(2, 3, ops=("sub", "div"))
    x0 = no_add.input_offset
    assert not insert_input_term(Program([Instruction("sub", 0, x0, x0 + 1)], no_add),
                                 (2.0, 3.0))


def test_insert_rate_makes_mutants_by_insertion():
    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.run.experiment import ALGORITHMS, validate

    cfg = compose_cfg(["algo=gpdqn", "env=mountaincar"])
    algorithm = ALGORITHMS["gpdqn"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    ind = Individual([parse_tree(text, algorithm.pset) for text in ("x0", "x1", "x0")])
    settings = algorithm.constant_search.settings  # (the tuned MountainCar search's, changed)
    settings.mutation_rate = settings.insert_rate = settings.shrink_rate = 0.0
    assert algorithm.perturbed(ind) is None  # no constants, no insertion
    settings.insert_rate = 1.0
    random.seed(2)
    mutants = [algorithm.perturbed(ind) for _ in range(10)]
    assert to_string(ind) == ["x0", "x1", "x0"]  # the parent is untouched
    assert all(sum(map(len, m)) == 5 for m in mutants)
    cfg = compose_cfg(["algo=lineargp", "env=mountaincar",
                       "++algo.constant_search.insert_rate=1.0",
                       "algo.constant_search.mutation_rate=0.0", "algo.constants=[4.0,50.0]",
                       "algo.constant_search.insert_grid=0"])
    validate(cfg)  # (Linear GP's insertion: insert_input_term, its range that of the constants)
    algorithm = ALGORITHMS["lineargp"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    spec = algorithm.spec
    x0 = spec.input_offset
    program = Program([Instruction("add", 0, x0, x0 + 1)], spec)  # reads no constant
    for _ in range(10):
        mutant = algorithm.perturbed(program)
        assert len(mutant) == 2
        new = next(ins for ins in mutant if ins != program[0])
        changed = [c for c in range(2) if mutant.spec.constants[c] != spec.constants[c]]
        assert [spec.constant_offset + c for c in changed] == [new.b]
        assert 4.0 <= mutant.spec.constants[changed[0]] <= 50.0
    assert list(program) == [Instruction("add", 0, x0, x0 + 1)] and program.spec == spec


def test_insert_grid_gives_an_insertion_as_copies_at_evenly_spaced_constants():
    """Linear GP: the new instruction's constant register over algo.constants; trees: the
    new constant over algo.constant_range."""
    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.run.experiment import ALGORITHMS, validate

    cfg = compose_cfg(["algo=lineargp", "env=mountaincar",
                       "++algo.constant_search.insert_rate=1.0",
                       "algo.constant_search.mutation_rate=0.0", "algo.constants=[1.0,3.0]",
                       "algo.constant_search.insert_grid=5"])
    validate(cfg)
    algorithm = ALGORITHMS["lineargp"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    spec = algorithm.spec
    x0 = spec.input_offset
    program = Program([Instruction("add", 0, x0, x0 + 1)], spec)  # reads no constant
    random.seed(4)
    for _ in range(5):
        mutant = algorithm.perturbed(program)
        assert len(mutant.grid) == 5
        register = mutant.inserted_constant
        for copy, value in zip(mutant.grid, [1.0, 1.5, 2.0, 2.5, 3.0], strict=True):
            assert list(copy) == list(mutant)  # the same instructions, the new one included
            assert copy.spec.constants[register] == value
            others = [c for i, c in enumerate(copy.spec.constants) if i != register]
            assert others == [c for i, c in enumerate(spec.constants) if i != register]
            assert not hasattr(copy, "grid")
    assert list(program) == [Instruction("add", 0, x0, x0 + 1)] and program.spec == spec
    # trees: the inserted constant (add(s, c) or mul(s, c)) over algo.constant_range
    cfg = compose_cfg(["algo=gpdqn", "env=mountaincar", "algo.constant_search.insert_rate=1.0",
                       "algo.constant_search.mutation_rate=0.0", "algo.constant_range=[-2.0,2.0]",
                       "++algo.constant_search.insert_grid=5"])
    validate(cfg)
    algorithm = ALGORITHMS["gpdqn"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    ind = Individual([parse_tree(t, algorithm.pset) for t in ("x0", "mul(x1, x0)", "x1")])
    for _ in range(5):
        mutant = algorithm.perturbed(ind)
        a, i = mutant.inserted_constant
        assert len(mutant.grid) == 5
        for copy, value in zip(mutant.grid, [-2.0, -1.0, 0.0, 1.0, 2.0], strict=True):
            assert copy[a][i].value == value
            assert [to_string([t]) for t in copy] == [to_string([t]) for t in mutant][:a] + [
                to_string([copy[a]])] + [to_string([t]) for t in mutant][a + 1:]
            assert copy[a][0].name in ("add", "mul") and not hasattr(copy, "grid")
    assert to_string(ind) == ["x0", "mul(x1, x0)", "x1"]


def test_scale_output_gives_one_output_tree_times_each_factor():
    """scale_output: one output tree (a float root reading an input) times each factor, the
    individual changed by the first; a root mul(c, s) has c scaled (no node added), any other
    tree becomes mul(tree, c) (2 nodes more) within the height limit; [] where none can be."""
    from gp_torchrl.trees.forest import Forest

    pset = make_pset(3, ["add", "sub", "mul", "div", "dif"])
    obs = torch.linspace(-2.0, 2.0, 30).reshape(10, 3)
    for text, grows in (("mul(-0.98, add(x0, 0.25))", 0), ("mul(add(x1, x2), 3.0)", 0),
                        ("add(x0, mul(x1, 2.0))", 2), ("dif(x0, 0.5, x2)", 2)):
        # (a constant output is never scaled)
        ind = Individual([parse_tree("0.5", pset), parse_tree(text, pset)])
        before = Forest([ind], pset)(obs, shared=True)
        random.seed(0)
        copies = scale_output(ind, pset, [0.5, 2.0, 8.0], height_limit=8)
        assert to_string(ind) == to_string(copies[0]) and len(copies) == 3
        for copy, factor in zip(copies, [0.5, 2.0, 8.0], strict=True):
            assert to_string(copy)[0] == "0.5"
            assert copy.complexity == Individual([parse_tree("0.5", pset),
                                                  parse_tree(text, pset)]).complexity + grows
            after = Forest([copy], pset)(obs, shared=True)
            assert torch.allclose(after[..., 1], factor * before[..., 1], atol=1e-5)
            assert torch.equal(after[..., 0], before[..., 0])
    # the height limit, and trees that read no input: nothing to scale
    tall = Individual([parse_tree("add(x0, mul(x1, 2.0))", pset)])
    assert scale_output(tall, pset, [2.0], height_limit=2) == []
    assert to_string(tall) == ["add(x0, mul(x1, 2.0))"]
    assert scale_output(Individual([parse_tree("0.5", pset)]), pset, [2.0], height_limit=8) == []


def test_scale_rate_makes_a_family_of_scaled_mutants_searched_in_one_step():
    """scale_rate 1: every mutant is a scaling, its family one copy per factor of
    scale_grid, all of them assessed in the step (episodes_at_most counts the family), and
    Linear GP refuses the key in one line."""
    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.run.experiment import ALGORITHMS, ConfigError, validate

    cfg = compose_cfg(["algo=treegp", "env=mountaincar", "algo.constant_search.scale_rate=1.0",
                       "algo.constant_search.mutation_rate=0.0",
                       "algo.constant_search.scale_grid=[0.25,4.0,16.0]"])
    validate(cfg)
    algorithm = ALGORITHMS["treegp"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    ind = Individual([parse_tree(t, algorithm.pset) for t in ("x0", "mul(2.0, x1)", "0.1")])
    random.seed(1)
    for _ in range(5):
        mutant = algorithm.perturbed(ind)
        assert [to_string(m) for m in mutant.grid][0] == to_string(mutant)
        scaled = [next(t for t, o in zip(to_string(m), to_string(ind), strict=True) if t != o)
                  for m in mutant.grid]
        assert scaled in (["mul(x0, 0.25)", "mul(x0, 4.0)", "mul(x0, 16.0)"],
                          ["mul(0.5, x1)", "mul(8.0, x1)", "mul(32.0, x1)"])
    assert to_string(ind) == ["x0", "mul(2.0, x1)", "0.1"]
    settings = ConstantSearchSettings(top=2, steps=1, episodes=2, scale_rate=0.5,
                                      scale_grid=[2.0, 4.0, 8.0])
    assert settings.episodes_at_most(2) == (1 + 3) * 2 * 2
    for bad in ("[]", "[2.0,0.0]", "[-1.0]"):
        with pytest.raises(ConfigError, match="scale_grid must be "):
            validate(compose_cfg(["algo=treegp", f"algo.constant_search.scale_grid={bad}"]))
    for key in ("algo.constant_search.scale_rate=0.5", "++final_search.scale_rate=0.5"):
        with pytest.raises(ConfigError, match="scale_rate is the trees'"):
            validate(compose_cfg(["algo=lineargp", key]))


def test_shrink_rate_makes_smaller_mutants():
    """shrink_rate: trees by DEAP's mutShrink (a non-root branch replaced by one of its
    arguments) on a tree that can shrink; Linear GP by deleting an effective instruction (never
    an intron, never below min_length); None where nothing can shrink and nothing else is left."""
    from gp_torchrl.algorithms.algorithm import RunContext
    from gp_torchrl.run.experiment import ALGORITHMS

    cfg = compose_cfg(["algo=gpdqn", "env=mountaincar", "algo.constant_search.shrink_rate=1.0",
                       "algo.constant_search.mutation_rate=0.0",
                       "algo.constant_search.insert_rate=0.0"])
    algorithm = ALGORITHMS["gpdqn"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    texts = ["x0", "add(mul(x0, x1), x1)", "sub(x1, x0)"]  # only the mul can go
    ind = Individual([parse_tree(text, algorithm.pset) for text in texts])
    random.seed(3)
    shrunk = {tuple(to_string(algorithm.perturbed(ind))) for _ in range(40)}
    assert shrunk == {("x0", "add(x0, x1)", "sub(x1, x0)"), ("x0", "add(x1, x1)", "sub(x1, x0)")}
    assert to_string(ind) == texts
    assert algorithm.perturbed(Individual([parse_tree("add(x0, x1)", algorithm.pset)])) is None

    spec = make_spec(2, 3, ops="small", min_length=2)
    first, x0 = spec.constant_offset, spec.input_offset
    program = Program([
        Instruction("mul", 3, x0, first + 4),   # intron
        Instruction("sub", 2, x0 + 1, first),   # r2 = x1 - c0
        Instruction("add", 0, 2, first + 1),    # r0 = r2 + c1
    ], spec)
    deleted = set()
    for _ in range(40):
        mutant = Program(list(program), spec)
        assert delete_effective(mutant)
        assert len(mutant) == 2 and mutant[0] == program[0]
        deleted.update(set(program[1:]) - set(mutant))
    assert deleted == set(program[1:])
    at_min = Program(list(program[1:]), spec)
    assert not delete_effective(at_min) and len(at_min) == 2
    no_effect = Program([Instruction("mul", 3, x0, first)] * 3, spec)
    assert not delete_effective(no_effect) and len(no_effect) == 3
    cfg = compose_cfg(["algo=lineargp", "env=mountaincar", "algo.constant_search.shrink_rate=1.0",
                       "algo.constant_search.mutation_rate=0.0",
                       "algo.constant_search.insert_rate=0.0"])
    algorithm = ALGORITHMS["lineargp"](cfg, RunContext(cfg, n_inputs=2, n_actions=3))
    program = Program(list(program), algorithm.spec)
    assert all(len(algorithm.perturbed(program)) == 2 for _ in range(5))
    assert len(program) == 3


# --- the paired step on hand-made individuals -----------------------------------------------------
class Knob(Individual):
    """An individual with one constant ``c`` (or none); every episode returns ``-|c - 3|``."""

    def __init__(self, c: float | None):
        super().__init__([])
        self.c = c


def scripted(steps: list[float]):
    """``perturbed``: adds the next of ``steps`` to the constant (None without one)."""
    queue = list(steps)

    def perturbed(ind):
        return None if ind.c is None else Knob(ind.c + queue.pop(0))

    return perturbed


def paired(log):
    def assess(individuals, episodes):
        log.append(([ind.c for ind in individuals], episodes))
        return [[-abs(ind.c - 3.0)] * episodes for ind in individuals]

    return assess


def set_mean(ind):
    ind.fitness.values = (sum(ind.returns) / len(ind.returns), 1.0)


def make_pool(values, fitnesses):
    pool = [Knob(c) for c in values]
    for ind, fitness in zip(pool, fitnesses, strict=True):
        ind.returns = [fitness]
        set_mean(ind)
    return pool


def test_the_search_takes_the_fittest_with_constants_and_keeps_mutants_at_least_as_good():
    log = []
    # fitness order: no-constant (10), c=0 (5), c=6 (4), c=2 (1): the top 2 with constants are
    # c=0 and c=6
    pool = make_pool([None, 0.0, 2.0, 6.0], [10.0, 5.0, 1.0, 4.0])
    # step 1: 0 -> 1 (better), 6 -> 9 (worse); step 2: 1 -> 5 (equal: |5-3| = |1-3|, kept),
    # 6 -> 3 (better)
    search = ConstantSearch(ConstantSearchSettings(top=2, steps=2, episodes=3),
                            scripted([1.0, 3.0, 4.0, -3.0]), paired(log))
    originals = list(pool)
    episodes = search.run(pool, set_mean)
    assert episodes == 2 * 2 * 3 * 2
    # one batch per step: the parents, then their mutants, 3 paired episodes each
    assert log == [([0.0, 6.0, 1.0, 9.0], 3), ([1.0, 6.0, 5.0, 3.0], 3)]
    assert pool[0] is originals[0] and pool[2] is originals[2]  # not searched
    assert [ind.c for ind in pool] == [None, 5.0, 2.0, 3.0]
    assert pool[1].returns == [-2.0] * 3  # a kept mutant has its own paired returns only
    assert pool[3].returns == [0.0] * 3
    assert pool[3].fitness.values == (0.0, 1.0)
    # the parent c=6 stayed after step 1: its paired episodes were added to its returns
    assert originals[3].returns == [4.0, -3.0, -3.0, -3.0]


def test_several_mutants_per_place_compete_and_the_best_stands_for_them():
    """mutants=3: each place's first mutant, then its other two, all in the step's one batch;
    the best of the three (the first of the best) is compared with the parent."""
    log = []
    pool = make_pool([0.0, 6.0], [5.0, 4.0])
    # each step draws every place's first mutant, then each place's others. Step 1: c=0 -> 0.5,
    # c=6 -> 5, then 2.5 and 3.5 for c=0 (tied at |c - 3| = 0.5: the first, 2.5, stands and is
    # kept), 7 and 8 for c=6 (5 stands and is kept). Step 2: from 2.5 -> 3, 1, 2 (3 is kept);
    # from 5 -> 9, 9, 9 (worse: 5 stays)
    search = ConstantSearch(ConstantSearchSettings(top=2, steps=2, episodes=2, mutants=3),
                            scripted([0.5, -1.0, 2.5, 3.5, 1.0, 2.0,
                                      0.5, 4.0, -1.5, -0.5, 4.0, 4.0]), paired(log))
    episodes = search.run(pool, set_mean)
    assert log == [([0.0, 6.0, 0.5, 2.5, 3.5, 5.0, 7.0, 8.0], 2),
                   ([2.5, 5.0, 3.0, 1.0, 2.0, 9.0, 9.0, 9.0], 2)]
    assert episodes == (2 + 6) * 2 * 2
    assert episodes == ConstantSearchSettings(top=2, steps=2, episodes=2,
                                              mutants=3).episodes_at_most(2)
    assert [ind.c for ind in pool] == [3.0, 5.0]
    assert pool[0].returns == [0.0, 0.0]
    assert pool[1].returns == [-2.0] * 4  # the mutant of step 1's, then its stay's


def test_max_episodes_stops_the_search_before_a_step_that_would_pass_it():
    """max_episodes: a step runs only when its episodes (parents, mutants and whole families)
    keep the total within the cap; the first that would not ends the search, and
    episodes_at_most is capped alike."""
    for cap, runs in ((None, 3), (24, 3), (23, 2), (16, 2), (15, 1), (7, 0)):
        log = []
        pool = make_pool([0.0, 6.0], [5.0, 4.0])
        settings = ConstantSearchSettings(top=2, steps=3, episodes=2, max_episodes=cap)
        search = ConstantSearch(settings, scripted([0.5, -1.0] * 3), paired(log))
        episodes = search.run(pool, set_mean)
        assert len(log) == runs and episodes == runs * 4 * 2, cap  # 2 parents + 2 mutants
        assert episodes <= settings.episodes_at_most(2) == min(24, cap or 24)


def test_an_insertion_grid_runs_in_the_steps_batch_and_its_best_member_stands_for_it():
    """A drawn mutant with a ``grid`` stands for the grid's members: they all run in the step's
    batch beside the other mutants, and the best of the place's mutants is compared with the
    parent; the episodes count every member."""
    log = []
    pool = make_pool([0.0, 6.0], [5.0, 4.0])
    queue = [0.5, 1.0, 4.0, 5.0]

    def perturbed(ind):
        mutant = Knob(ind.c + queue.pop(0))
        if ind.c == 0.0:  # c=0's mutant comes with a grid over [2, 4]
            mutant.grid = [Knob(2.0), Knob(2.9), Knob(4.0)]
        return mutant

    settings = ConstantSearchSettings(top=2, steps=1, episodes=2, mutants=2, insert_grid=3)
    search = ConstantSearch(settings, perturbed, paired(log))
    episodes = search.run(pool, set_mean)
    # the first mutants (c=0: a grid of 2, 2.9, 4; c=6: 7), then the second ones (c=0: a grid
    # again; c=6: 11)
    assert log == [([0.0, 6.0, 2.0, 2.9, 4.0, 2.0, 2.9, 4.0, 7.0, 11.0], 2)]
    assert episodes == (2 + 8) * 2
    assert episodes <= settings.episodes_at_most(2) == (1 + 2 * 3) * 2 * 2
    assert [ind.c for ind in pool] == [2.9, 6.0]


@pytest.mark.parametrize("ties", ["accept", "simpler"])
def test_ties_are_accepted_or_only_from_a_mutant_not_more_complex(ties):
    """ties="simpler": a mutant as good as its parent replaces it only if its complexity (here
    |c|) is not higher; a better one always does. ties="accept" (the default) keeps every tie."""
    def set_fitness(ind):
        ind.fitness.values = (sum(ind.returns) / len(ind.returns), abs(ind.c))

    pool = [Knob(1.0), Knob(5.0)]  # both 2 from c = 3
    for ind in pool:
        ind.returns = [-2.0]
        set_fitness(ind)
    # step 1: 1 -> 5 (a tie, more complex), 5 -> 1 (a tie, simpler); step 2: from 1 (simpler) or
    # 5 (accept) +2.5 -> 3.5 (better) or 7.5 (worse), and 1 -> 1 (a tie, as complex)
    search = ConstantSearch(ConstantSearchSettings(top=2, steps=2, episodes=2, ties=ties),
                            scripted([4.0, -4.0, 2.5, 0.0]), paired([]))
    search.run(pool, set_fitness)
    if ties == "simpler":
        assert [ind.c for ind in pool] == [3.5, 1.0]
    else:
        assert [ind.c for ind in pool] == [5.0, 1.0]
    assert pool[0].fitness.values[1] == abs(pool[0].c)


def test_the_search_is_off_at_top_zero_and_skips_a_pool_without_constants():
    log = []
    pool = make_pool([0.0, 1.0], [1.0, 2.0])
    off = ConstantSearch(ConstantSearchSettings(top=0), scripted([]), paired(log))
    assert off.run(pool, set_mean) == 0 and log == []
    none = make_pool([None, None], [1.0, 2.0])
    search = ConstantSearch(ConstantSearchSettings(top=3, steps=2), scripted([]), paired(log))
    assert search.run(none, set_mean) == 0 and log == []


def test_a_kept_mutant_without_constants_leaves_the_search_for_later_steps():
    """A mutant of the algorithm's mutation may have no constants: once kept, later steps have
    nothing to perturb there, and the search goes on with the other places."""
    log = []
    pool = make_pool([0.0, 6.0], [5.0, 4.0])

    def perturbed(ind):
        if getattr(ind, "frozen", False):
            return None
        mutant = Knob(ind.c + 1.0)
        mutant.frozen = ind.c == 0.0  # the first place's mutant has no constants
        return mutant

    search = ConstantSearch(ConstantSearchSettings(top=2, steps=3, episodes=2), perturbed,
                            paired(log))
    assert search.run(pool, set_mean) == 2 * 2 * 2 + 2 * 1 * 2 * 2
    assert [len(batch) for batch, _ in log] == [4, 2, 2]
    assert [ind.c for ind in pool] == [1.0, 6.0]  # 0 -> 1 kept; 6 -> 7 never better


class SizedKnob(Knob):
    """A Knob whose complexity is |c|."""

    @property
    def complexity(self) -> float:
        return abs(self.c)


def test_max_complexity_redraws_mutants_that_grow_past_it_or_past_their_parent():
    """max_complexity=4 (complexity |c|): c=0 -> 6 is drawn again (6 > 4) and -> 2 is assessed;
    c=6, already above the limit, may not grow (-> 7 is drawn again) but may move to 5."""
    log = []
    pool = [SizedKnob(0.0), SizedKnob(6.0)]
    for ind in pool:
        ind.returns = [-abs(ind.c - 3.0)]
        set_mean(ind)

    def perturbed(ind):
        return SizedKnob(ind.c + queue.pop(0))

    queue = [6.0, 2.0, 1.0, -1.0]
    search = ConstantSearch(ConstantSearchSettings(top=2, steps=1, episodes=1, max_complexity=4),
                            perturbed, paired(log))
    search.run(pool, set_mean)
    assert log == [([0.0, 6.0, 2.0, 5.0], 1)]
    assert [ind.c for ind in pool] == [2.0, 5.0] and queue == []
    unlimited = [SizedKnob(0.0)]
    unlimited[0].returns = [-3.0]
    set_mean(unlimited[0])
    queue = [6.0]
    ConstantSearch(ConstantSearchSettings(top=1, steps=1, episodes=1), perturbed,
                   paired(log)).run(unlimited, set_mean)
    assert log[-1] == ([0.0, 6.0], 1)  # without the limit, 6 is assessed (and as good: kept)
    assert unlimited[0].c == 6.0


@pytest.mark.parametrize("bad", [dict(top=-1), dict(steps=0), dict(episodes=0), dict(rate=1.5),
                                 dict(log_sigma=-0.1), dict(sigma=-1.0), dict(mutation_rate=1.1),
                                 dict(insert_rate=-0.5), dict(shrink_rate=2.0), dict(mutants=0),
                                 dict(ties="never"), dict(max_complexity=0),
                                 dict(max_complexity=2.5), dict(max_complexity=True),
                                 dict(insert_grid=1), dict(insert_grid=-2),
                                 dict(insert_grid=2.5), dict(insert_grid=True)])
def test_search_settings_reject_impossible_values(bad):
    with pytest.raises(ValueError):
        ConstantSearchSettings(**bad)


# --- runs -----------------------------------------------------------------------------------------
SEARCH = ["algo.constant_search.top=2", "algo.constant_search.steps=2",
          "algo.constant_search.episodes=3"]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["gpdqn", "treegp", "lineargp"])
def test_a_run_with_the_search_counts_its_episodes_and_replays_exactly(algo, tmp_path):
    from gp_torchrl.run.experiment import ALGORITHMS

    base = [o for o in RUNS[algo] if "generations" not in o]
    run = [*base, "evolution.generations=4", *SEARCH]
    needed = ALGORITHMS[algo].episodes_needed
    cfg = compose_cfg(run)
    train(tmp_path / "search", run)
    train(tmp_path / "plain", [*base, "evolution.generations=4"])
    with_search = [int(row["episodes"]) for row in stats_rows(tmp_path / "search")]
    without = [int(row["episodes"]) for row in stats_rows(tmp_path / "plain")]
    per_generation = [b - a for a, b in zip([0, *with_search], with_search, strict=False)]
    for generation, episodes in enumerate(per_generation):
        # at most the bound; below it by whole searches (2 x 3 paired episodes x 2 steps) of
        # individuals without constants
        shortfall = needed(cfg, generation) - episodes
        assert shortfall >= 0 and shortfall % (2 * 3 * 2) == 0, (generation, shortfall)
    assert with_search[-1] > without[-1]  # the search ran
    assert json.loads((tmp_path / "search" / "best.json").read_text())["algo"] == algo
    # the same run again, and as 2 generations extended to 4: identical
    train(tmp_path / "again", run)
    train(tmp_path / "extended", [*base, "evolution.generations=2", *SEARCH])
    train(tmp_path / "extended", run)
    for other in ("again", "extended"):
        for name in ("pareto.json", "best.json"):
            assert ((tmp_path / other / name).read_bytes()
                    == (tmp_path / "search" / name).read_bytes()), (other, name)


def test_a_checkpoint_from_before_the_search_existed_resumes_only_with_it_off():
    from omegaconf import OmegaConf

    from gp_torchrl.run.checkpoint import run_config as _run_config

    cfg = compose_cfg(TREEGP_RUN)
    assert cfg.algo.constant_search.top == 0
    old = OmegaConf.to_container(cfg, resolve=True)
    del old["algo"]["constant_search"]
    assert _run_config(old) == _run_config(cfg)
    cfg.algo.constant_search.top = 2
    assert _run_config(old) != _run_config(cfg)


@pytest.mark.parametrize(("key", "before", "other"),
                         [("insert_rate", 0.0, 0.5), ("shrink_rate", 0.0, 0.5),
                          ("mutants", 1, 4), ("ties", "accept", "simpler"),
                          ("max_complexity", None, 30), ("scale_rate", 0.0, 0.5),
                          ("scale_grid", [0.5, 2.0, 4.0, 8.0], [2.0, 16.0]),
                          ("max_episodes", None, 400)])
def test_a_search_from_before_a_later_key_resumes_only_with_its_old_behaviour(key, before, other):
    """A checkpoint whose constant search had no insert_rate, shrink_rate, mutants, ties,
    max_complexity, scale_rate, scale_grid or max_episodes (on or off) resumes under
    insert_rate 0, shrink_rate 0, mutants 1, ties accept, no complexity limit, no scaling and
    no episode cap, and only under them."""
    from omegaconf import OmegaConf

    from gp_torchrl.run.checkpoint import run_config as _run_config

    for top in (0, 8):
        cfg = compose_cfg([*TREEGP_RUN, f"algo.constant_search.top={top}"])
        assert cfg.algo.constant_search[key] == before
        old = OmegaConf.to_container(cfg, resolve=True)
        del old["algo"]["constant_search"][key]
        assert _run_config(old) == _run_config(cfg)
        cfg.algo.constant_search[key] = other
        assert _run_config(old) != _run_config(cfg)


def test_a_linear_gp_search_from_before_insert_grid_resumes_only_without_the_grid():
    from omegaconf import OmegaConf

    from gp_torchrl.run.checkpoint import run_config as _run_config

    cfg = compose_cfg([*RUNS["lineargp"], "algo.constant_search.top=8"])
    assert cfg.algo.constant_search.insert_grid == 0
    old = OmegaConf.to_container(cfg, resolve=True)
    del old["algo"]["constant_search"]["insert_grid"]
    assert _run_config(old) == _run_config(cfg)
    cfg.algo.constant_search.insert_grid = 32
    assert _run_config(old) != _run_config(cfg)
