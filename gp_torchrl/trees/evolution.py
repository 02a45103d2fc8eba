"""Evolution shared by every algorithm: individuals, initialisation, variation, selection.

An individual is a list of A DEAP trees (one per action or output) with a two-objective fitness
(mean return, maximised; complexity, minimised). Variation is DEAP's: ``varOr`` over per-tree
``cxOnePoint``, subtree mutation (``mutUniform``) and Gaussian constant mutation, all under
``staticLimit`` on the height; survivors are chosen by ``selNSGA2``.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from functools import partial

from deap import algorithms, base, gp, tools

from gp_torchrl.trees.primitives import complexity

__all__ = [
    "Individual",
    "ReturnComplexityFitness",
    "gaussian_constant_mutation",
    "init_population",
    "insert_linear",
    "linear_height",
    "linear_population",
    "make_toolbox",
    "max_height",
    "perturb_constants",
    "perturb_value",
    "scale_output",
    "set_constant",
    "select_nsga2",
    "term_mutation",
    "vary",
    "within_complexity",
]


class ReturnComplexityFitness(base.Fitness):
    """(mean return, complexity): return maximised, complexity minimised."""

    weights = (1.0, -1.0)


class Individual(list):
    """A list of A ``gp.PrimitiveTree`` with a :class:`ReturnComplexityFitness`.

    ``returns`` holds the episode returns of its assessment; ``phenotype`` the trees that were
    assessed when they differ from the genotype (GP-DQN without Lamarckian write-back: the
    trained constants stay out of the genotype), else None.
    """

    def __init__(self, trees: Sequence[gp.PrimitiveTree] = ()):
        super().__init__(trees)
        self.fitness = ReturnComplexityFitness()
        self.returns: list[float] = []
        self.phenotype: list[gp.PrimitiveTree] | None = None

    @property
    def assessed_trees(self) -> list[gp.PrimitiveTree]:
        """The trees whose returns ``returns`` are: the phenotype, or the individual itself."""
        return self if self.phenotype is None else self.phenotype

    @property
    def complexity(self) -> int:
        return complexity(self)


def max_height(individual: Sequence[gp.PrimitiveTree]) -> int:
    """The height of the tallest tree of an individual."""
    return max(tree.height for tree in individual)


def init_population(
    pset, n: int, n_outputs: int, *, min_depth: int, max_depth: int
) -> list[Individual]:
    """``n`` individuals of ``n_outputs`` ramped half-and-half trees (``gp.genHalfAndHalf``)."""
    return [
        Individual(
            gp.PrimitiveTree(gp.genHalfAndHalf(pset, min_depth, max_depth))
            for _ in range(n_outputs)
        )
        for _ in range(n)
    ]


def linear_population(pset, n: int, n_outputs: int, *, terms: Sequence[int]) -> list[Individual]:
    """``n`` individuals of ``n_outputs`` sparse linear trees: each tree a balanced ``add`` of
    ``mul(c, x_i)`` over ``k`` distinct inputs drawn at random (``k`` uniform in ``terms``, a
    ``[least, most]`` pair) and one constant ``c`` (the bias; ``k = 0``: the constant alone);
    constants drawn as initial ones. A start where fitting constants is a convex problem
    (cross-entropy of a linear softmax), for :class:`~gp_torchrl.algorithms.distill.Distill`;
    variation then grows the trees beyond it. Python's ``random`` draws everything."""
    least, most = (int(k) for k in terms)
    prims = {p.name: p for p in pset.primitives.get(float, ())}
    constants = [t for t in pset.terminals.get(float, ()) if isinstance(t, gp.MetaEphemeral)]
    if "add" not in prims or "mul" not in prims or not constants:
        raise ValueError("linear trees need the primitives add and mul and constants")
    inputs = [t for t in pset.terminals[float] if getattr(t, "name", None) in pset.arguments]
    inputs.sort(key=lambda t: pset.arguments.index(t.name))
    if not 0 <= least <= most <= len(inputs):
        raise ValueError(f"terms must be 0 <= least <= most <= {len(inputs)} inputs, got "
                         f"{list(terms)}")
    const = constants[0]

    def balanced_sum(parts: list[list]) -> list:
        if len(parts) == 1:
            return parts[0]
        half = (len(parts) + 1) // 2
        return [prims["add"], *balanced_sum(parts[:half]), *balanced_sum(parts[half:])]

    def tree() -> gp.PrimitiveTree:
        chosen = sorted(random.sample(range(len(inputs)), random.randint(least, most)))
        parts = [[prims["mul"], const(), inputs[i]] for i in chosen] + [[const()]]
        return gp.PrimitiveTree(balanced_sum(parts))

    return [Individual(tree() for _ in range(n_outputs)) for _ in range(n)]


def term_mutation(individual: Individual, pset) -> tuple[Individual]:
    """On one random tree, in place: add a term (the tree or a random argument ``t`` of
    one of its ``add`` nodes becomes ``add(t, mul(c, x_j))``, ``c`` drawn as an initial
    constant), drop one (a random ``add`` replaced by one of its two arguments), or change an
    input (``x_i`` becomes another ``x_j``), each as likely (among those the tree allows). The
    linear trees' own variation (:func:`linear_population`)."""
    prims = {p.name: p for p in pset.primitives.get(float, ())}
    const = next(t for t in pset.terminals[float] if isinstance(t, gp.MetaEphemeral))
    inputs = [t for t in pset.terminals[float] if getattr(t, "name", None) in pset.arguments]
    tree = individual[random.randrange(len(individual))]
    adds = [i for i, node in enumerate(tree) if node.name == "add"]
    reads = [i for i, node in enumerate(tree) if node.name in pset.arguments]
    moves = ["add"] + (["drop"] if adds else []) + (["swap"] if reads and len(inputs) > 1 else [])
    move = random.choice(moves)
    if move == "add":
        summands = [0] + [j for i in adds for j in (i + 1, tree.searchSubtree(i + 1).stop)]
        where = tree.searchSubtree(random.choice(summands))
        tree[where] = [prims["add"], *tree[where], prims["mul"], const(), random.choice(inputs)]
    elif move == "drop":
        i = random.choice(adds)
        first = tree.searchSubtree(i + 1)
        kept = first if random.random() < 0.5 else tree.searchSubtree(first.stop)
        tree[tree.searchSubtree(i)] = tree[kept]
    else:
        i = random.choice(reads)
        tree[i] = random.choice([t for t in inputs if t.name != tree[i].name])
    return (individual,)


def linear_height(most_terms: int) -> int:
    """The height of :func:`linear_population`'s tallest tree (``most_terms`` inputs)."""
    return math.ceil(math.log2(most_terms + 1)) + (1 if most_terms else 0)


def gaussian_constant_mutation(
    individual: Individual, *, sigma: float, relative: bool = False, rate: float = 1.0
) -> tuple[Individual]:
    """Add N(0, sigma) (or N(0, sigma * |c|) when ``relative``) to each constant with
    probability ``rate``; the node is replaced by a copy, as DEAP's ephemerals are immutable."""
    for tree in individual:
        for i, node in enumerate(tree):
            if isinstance(type(node), gp.MetaEphemeral) and random.random() < rate:
                scale = sigma * abs(node.value) if relative else sigma
                set_constant(tree, i, node.value + random.gauss(0.0, scale))
    return (individual,)


def set_constant(tree: gp.PrimitiveTree, i: int, value: float) -> None:
    """Give constant node ``i`` of ``tree`` a new value: a copy of the node, as DEAP's
    ephemerals are shared between trees by reference."""
    new = type(tree[i]).__new__(type(tree[i]))
    new.value = float(value)
    tree[i] = new


def perturb_value(value: float, *, log_sigma: float, sigma: float) -> float:
    """One step of the constant search: with probability 1/2 a log-scale step
    ``value * exp(N(0, log_sigma))`` (same sign, any magnitude in a few steps), else an additive
    one ``value + N(0, sigma * (|value| + 0.1))`` (can cross zero)."""
    if random.random() < 0.5:
        return float(value * math.exp(random.gauss(0.0, log_sigma)))
    return float(value + random.gauss(0.0, sigma * (abs(value) + 0.1)))


def perturb_constants(
    individual: Individual, *, rate: float, log_sigma: float, sigma: float
) -> bool:
    """Change each constant of ``individual`` with probability ``rate`` (at least one) by
    :func:`perturb_value`, in place; False when it has no constants."""
    places = [(tree, i) for tree in individual for i, node in enumerate(tree)
              if isinstance(type(node), gp.MetaEphemeral)]
    if not places:
        return False
    chosen = [place for place in places if random.random() < rate] or [random.choice(places)]
    for tree, i in chosen:
        set_constant(tree, i, perturb_value(tree[i].value, log_sigma=log_sigma, sigma=sigma))
    return True


def insert_linear(individual: Individual, pset, *, height_limit: int) -> bool:
    """Put ``add(s, c)`` or ``mul(s, c)`` (as often) in place of a random float-valued subtree
    ``s`` that reads an input (uniform over all such subtrees of the individual), ``c`` a new
    constant drawn as an initial one; in place (its place: ``individual.inserted_constant``,
    a (tree, node) pair). A shift or a scale of an existing term: where
    ``s`` matters little to the argmax (a wide range of ``c``) the policy stays the same, and
    the constant search may then tune ``c``. False (nothing changed) when no subtree fits under
    ``height_limit`` or the primitive set lacks ``add``/``mul`` or constants."""
    prims = {p.name: p for p in pset.primitives.get(float, ())
             if p.name in ("add", "mul") and list(p.args) == [float, float]}
    constants = [t for t in pset.terminals.get(float, ()) if isinstance(t, gp.MetaEphemeral)]
    if not prims or not constants:
        return False
    inputs = set(pset.arguments)
    places = [(a, i) for a, tree in enumerate(individual)
              for i, (node, depth) in enumerate(zip(tree, _depths(tree), strict=True))
              if node.ret is float and any(n.name in inputs for n in tree[tree.searchSubtree(i)])
              and depth + _height(tree, i) < height_limit]
    if not places:
        return False
    a, i = random.choice(places)
    prim = prims[random.choice(sorted(prims))]
    tree = individual[a]
    where = tree.searchSubtree(i)
    tree[where] = [prim, *tree[where], random.choice(constants)()]
    individual.inserted_constant = (a, where.stop + 1)  # (tree, node) of c, for a grid
    return True


def scale_output(individual: Individual, pset, factors: Sequence[float], *,
                 height_limit: int) -> list[Individual]:
    """One output tree of ``individual`` times each of ``factors``: the individual changed in
    place by the first factor, and a copy per factor (the first equal to it). The tree is
    drawn at random among those with a float root that read an input. Where its root is
    ``mul`` with a constant argument, that constant is scaled (no node added); elsewhere the
    tree becomes ``mul(tree, c)``, ``c`` the factor, within ``height_limit``. With a clipped
    Box action, how hard the policy pushes; for Q-trees, one action's values against the
    others'. ``[]`` (nothing changed) when no tree can be scaled."""
    prims = {p.name: p for p in pset.primitives.get(float, ())}
    constants = [t for t in pset.terminals.get(float, ()) if isinstance(t, gp.MetaEphemeral)]
    inputs = set(pset.arguments)
    places = []
    for a, tree in enumerate(individual):
        if tree[0].ret is not float or not any(n.name in inputs for n in tree):
            continue
        folded = _root_constant(tree)
        if folded is not None or ("mul" in prims and constants and tree.height < height_limit):
            places.append((a, folded))
    if not places or not factors:
        return []
    a, folded = random.choice(places)
    tree = individual[a]
    if folded is None:  # mul(tree, c), c the factor
        where = tree.searchSubtree(0)
        tree[where] = [prims["mul"], *tree[where], constants[0]()]
        folded, base = len(tree) - 1, 1.0
    else:
        base = tree[folded].value
    copies = []
    for factor in factors:
        copy = Individual(gp.PrimitiveTree(list(t)) for t in individual)
        set_constant(copy[a], folded, base * float(factor))
        copies.append(copy)
    set_constant(tree, folded, base * float(factors[0]))
    return copies


def _root_constant(tree: gp.PrimitiveTree) -> int | None:
    """The index of a constant argument of ``tree``'s root when the root is ``mul``, else
    None."""
    if tree[0].name != "mul" or tree[0].arity != 2:
        return None
    second = tree.searchSubtree(1).stop
    for i, end in ((1, second), (second, len(tree))):
        if end == i + 1 and isinstance(type(tree[i]), gp.MetaEphemeral):
            return i
    return None


def _height(tree: gp.PrimitiveTree, i: int) -> int:
    """Height of the subtree at node ``i``."""
    return gp.PrimitiveTree(tree[tree.searchSubtree(i)]).height


def _depths(tree: gp.PrimitiveTree) -> list[int]:
    """The depth of every node (the root: 0), in the tree's prefix order."""
    depths, pending = [], []  # pending: children still to come of each open ancestor
    for node in tree:
        depths.append(len(pending))
        pending.append(node.arity)
        while pending and pending[-1] == 0:
            pending.pop()
            if pending:
                pending[-1] -= 1
    return depths


def _crossover(ind1: Individual, ind2: Individual) -> tuple[Individual, Individual]:
    """One-point crossover (``gp.cxOnePoint``) between the trees of one random output."""
    a = random.randrange(len(ind1))
    ind1[a], ind2[a] = gp.cxOnePoint(ind1[a], ind2[a])
    return ind1, ind2


def _mutation(
    individual: Individual, *, pset, subtree_expr, constant_rate: float, constant_sigma: float,
    constant_relative: bool, node_replacement_rate: float = 0.0, term_rate: float = 0.0,
) -> tuple[Individual]:
    """With probability ``constant_rate`` Gaussian constant mutation (when the individual has
    constants), else with probability ``term_rate`` :func:`term_mutation`, else, on one random
    tree, node replacement (``gp.mutNodeReplacement``) with probability
    ``node_replacement_rate`` or subtree mutation (``gp.mutUniform``)."""
    has_constants = any(isinstance(type(n), gp.MetaEphemeral) for tree in individual for n in tree)
    if has_constants and random.random() < constant_rate:
        return gaussian_constant_mutation(
            individual, sigma=constant_sigma, relative=constant_relative
        )
    if term_rate > 0 and random.random() < term_rate:
        return term_mutation(individual, pset)
    a = random.randrange(len(individual))
    if node_replacement_rate > 0 and random.random() < node_replacement_rate:
        (individual[a],) = gp.mutNodeReplacement(individual[a], pset=pset)
    else:
        (individual[a],) = gp.mutUniform(individual[a], expr=subtree_expr, pset=pset)
    return (individual,)


def make_toolbox(
    pset,
    *,
    height_limit: int = 17,
    mutation_min_depth: int = 0,
    mutation_max_depth: int = 2,
    constant_mutation_rate: float = 0.2,
    constant_sigma: float = 0.1,
    constant_relative: bool = True,
    node_replacement_rate: float = 0.0,
    complexity_limit: int | None = None,
    term_rate: float = 0.0,
) -> base.Toolbox:
    """A DEAP toolbox with ``clone``, ``mate`` and ``mutate`` under a static height limit (and,
    with ``complexity_limit``, a static limit on the individual's complexity: an offspring over
    either is replaced by its parent, DEAP's ``staticLimit``).

    GP-DQN uses constant or subtree mutation; Videau's Tree GP also node replacement
    (``node_replacement_rate`` of the non-constant mutations; 0.4 in their code); distillation's
    linear trees :func:`term_mutation` (``term_rate`` of them)."""
    toolbox = base.Toolbox()
    toolbox.register(
        "mate",
        _crossover,
    )
    toolbox.register(
        "mutate",
        _mutation,
        pset=pset,
        subtree_expr=partial(gp.genFull, min_=mutation_min_depth, max_=mutation_max_depth),
        constant_rate=constant_mutation_rate,
        constant_sigma=constant_sigma,
        constant_relative=constant_relative,
        node_replacement_rate=node_replacement_rate,
        term_rate=term_rate,
    )
    limit = gp.staticLimit(key=max_height, max_value=height_limit)
    toolbox.decorate("mate", limit)
    toolbox.decorate("mutate", limit)
    if complexity_limit is not None:
        size = gp.staticLimit(key=complexity, max_value=complexity_limit)
        toolbox.decorate("mate", size)
        toolbox.decorate("mutate", size)
    return toolbox


def within_complexity(draw, n: int, limit: int | None, tries: int = 1000) -> list[Individual]:
    """``n`` individuals of ``draw(1)`` (a function of a count returning that many), each drawn
    again until its complexity is at most ``limit`` (None: any); ValueError after ``tries``
    draws of one individual."""
    if limit is None:
        return draw(n)
    kept = []
    while len(kept) < n:
        for _ in range(tries):
            (ind,) = draw(1)
            if ind.complexity <= limit:
                kept.append(ind)
                break
        else:
            raise ValueError(f"no initial individual within complexity {limit} in {tries} draws")
    return kept


def vary(
    population: Sequence[Individual], toolbox: base.Toolbox, lambda_: int, cxpb: float,
    mutpb: float,
) -> list[Individual]:
    """``lambda_`` offspring by DEAP's ``varOr`` (crossover, mutation or reproduction).

    DEAP 1.4's ``varOr`` appends reproduced parents themselves (not clones, despite its
    docstring): they are cloned here, so offspring never alias the population. Reproduced
    offspring are new work too (trained and assessed again), so their fitness is invalidated.
    """
    parents = {id(ind) for ind in population}
    offspring = [
        toolbox.clone(child) if id(child) in parents else child
        for child in algorithms.varOr(list(population), toolbox, lambda_, cxpb, mutpb)
    ]
    for child in offspring:
        if child.fitness.valid:
            del child.fitness.values
        child.returns = []
        child.phenotype = None
    return offspring


def select_nsga2(individuals: Sequence[Individual], k: int, *,
                 distinct: bool = False) -> list[Individual]:
    """``k`` survivors by NSGA-II on (mean return, complexity) (``tools.selNSGA2``).

    ``distinct`` (``evolution.distinct_objectives``): an individual whose fitness equals that of
    one before it in ``individuals`` is a duplicate, chosen only when the distinct ones are
    fewer than ``k`` (then by NSGA-II among the duplicates), as pymoo's ``eliminate_duplicates``
    does. Without it, copies of one point (say many trivial policies at the worst return and the
    least complexity) are all on the first front and can fill the population.
    """
    individuals = list(individuals)
    if not distinct:
        return tools.selNSGA2(individuals, k)
    seen, firsts, duplicates = set(), [], []
    for ind in individuals:
        values = ind.fitness.values
        (duplicates if values in seen else firsts).append(ind)
        seen.add(values)
    if len(firsts) >= k:
        return tools.selNSGA2(firsts, k)
    return firsts + tools.selNSGA2(duplicates, k - len(firsts))
