"""Tests of gp_torchrl.trees.export: strings, the safe parser, sympy formulas and JSON files."""

from __future__ import annotations

import builtins
import json
import random
import sys

import numpy as np
import pytest
import sympy
from deap import gp
from hypothesis import given, settings
from hypothesis import strategies as st

from gp_torchrl.run.files import save_individuals
from gp_torchrl.trees.export import (
    MAX_DEPTH,
    MAX_NODES,
    MAX_TEXT_LENGTH,
    TreeParseError,
    formula_strings,
    individual_from_dict,
    individual_to_dict,
    load_individuals,
    parse_tree,
    to_string,
    to_sympy,
)
from gp_torchrl.trees.primitives import DIV_EPS, complexity, make_pset

PSETS = {
    "gpdqn": make_pset(4, "gpdqn"),
    "extended_bool": make_pset(3, "extended", output_type=bool),
    "small": make_pset(5, "small"),
}
GPDQN = PSETS["gpdqn"]
X = sympy.symbols("x0:5")


def random_individuals(pset, n: int, seed: int, n_trees: int = 2) -> list[list[gp.PrimitiveTree]]:
    random.seed(seed)
    return [
        [gp.PrimitiveTree(gp.genHalfAndHalf(pset, 1, 6)) for _ in range(n_trees)] for _ in range(n)
    ]


def constants(tree: gp.PrimitiveTree) -> list[str]:
    """The constants of a tree as float.hex strings (bit-exact, signed zeros included)."""
    return [float(n.value).hex() for n in tree if isinstance(type(n), gp.MetaEphemeral)]


def assert_same_tree(parsed: gp.PrimitiveTree, original: gp.PrimitiveTree) -> None:
    assert str(parsed) == str(original)
    assert [(n.name, n.ret, n.arity) for n in parsed] == [
        (n.name, n.ret, n.arity) for n in original
    ]
    assert constants(parsed) == constants(original)


def const_node(pset, value: float):
    cls = pset.mapping["const"]
    node = cls.__new__(cls)
    node.value = value
    return node


# --- round trips --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(PSETS))
def test_round_trip_exact(name):
    pset = PSETS[name]
    individuals = random_individuals(pset, 100, seed=len(name))
    for individual in individuals:
        texts = to_string(individual)
        assert isinstance(texts, list) and len(texts) == len(individual)
        for text, tree in zip(texts, individual, strict=True):
            assert text == str(tree) == to_string(tree)
            assert_same_tree(parse_tree(text, pset), tree)


def test_round_trip_through_files(tmp_path):
    for name, pset in PSETS.items():
        individuals = random_individuals(pset, 30, seed=7)
        entries = [individual_to_dict(ind, env="CartPole-v1", algo="gpdqn") for ind in individuals]
        save_individuals(tmp_path / f"{name}_pareto.json", entries)
        save_individuals(tmp_path / f"{name}_best.json", entries[0])
        (tmp_path / f"{name}_wrapped.json").write_text(json.dumps({"individuals": entries}))
        for suffix, expected in [
            ("pareto", individuals),
            ("best", individuals[:1]),
            ("wrapped", individuals),
        ]:
            loaded = load_individuals(tmp_path / f"{name}_{suffix}.json", pset, n_outputs=2)
            assert len(loaded) == len(expected)
            for got, want in zip(loaded, expected, strict=True):
                for parsed, tree in zip(got, want, strict=True):
                    assert_same_tree(parsed, tree)


def test_parsed_tree_evaluates_identically():
    rng = np.random.default_rng(0)
    for name, pset in PSETS.items():
        inputs = rng.normal(size=(len(pset.arguments), 64))
        for individual in random_individuals(pset, 20, seed=3):
            for tree in individual:
                parsed = parse_tree(to_string(tree), pset)
                want = gp.compile(tree, pset)(*inputs)
                got = gp.compile(parsed, pset)(*inputs)
                np.testing.assert_array_equal(got, want, err_msg=f"{name}: {tree}")


def test_constants_print_exactly():
    values = [0.1 + 0.2, -0.0, 5e-324, 1.7976931348623157e308, -1e-05, 3.0, 1e22]
    add, x0 = GPDQN.mapping["add"], GPDQN.mapping["x0"]
    for value in values:
        tree = gp.PrimitiveTree([add, x0, const_node(GPDQN, value)])
        text = to_string(tree)
        assert text == f"add(x0, {value!r})" == str(tree)
        assert constants(parse_tree(text, GPDQN)) == [value.hex()]
    # constants written back as numpy scalars still print as plain float literals
    tree = gp.PrimitiveTree([const_node(GPDQN, np.float32(0.1))])
    assert to_string(tree) == repr(float(np.float32(0.1)))
    assert parse_tree(to_string(tree), GPDQN)[0].value == float(np.float32(0.1))


def test_parser_accepts_whitespace_and_signs():
    tree = parse_tree(" add(\n\tx0 ,+1.5e+2)\r\n", GPDQN)
    assert str(tree) == "add(x0, 150.0)"
    assert str(parse_tree("mul(-0, 2E-3)", GPDQN)) == "mul(-0.0, 0.002)"


def test_to_string_rejects_non_trees():
    with pytest.raises(TypeError, match="item 1"):
        to_string([parse_tree("x0", GPDQN), "x1"])


def test_parse_and_load_never_evaluate(tmp_path, monkeypatch):
    individuals = random_individuals(PSETS["small"], 10, seed=2)
    path = tmp_path / "pareto.json"
    save_individuals(path, [{"trees": to_string(ind)} for ind in individuals])

    def forbidden(*args, **kwargs):
        raise AssertionError("evaluation called")

    for name in ("eval", "exec", "compile"):
        monkeypatch.setattr(builtins, name, forbidden)
    monkeypatch.setattr(gp, "compile", forbidden)
    monkeypatch.setattr(gp.PrimitiveTree, "from_string", forbidden)
    loaded = load_individuals(path, PSETS["small"])
    monkeypatch.undo()
    for got, want in zip(loaded, individuals, strict=True):
        assert to_string(got) == to_string(want)


# --- bad input ------------------------------------------------------------------------------------
BAD_INPUTS = [
    ("9**9**9**9", "unexpected character '*' at position 1"),
    ("__import__('os')", "unknown token '__import__' at position 0"),
    ("x0.__class__", "unexpected character '.' at position 2"),
    ("add(x0)", "'add' at position 0 takes 2 arguments, got 1"),
    ("add(x0, x1, x2)", "'add' at position 0 takes 2 arguments, got more (',' at position 10)"),
    ("x99", "unknown token 'x99' at position 0"),
    ("x4", "unknown token 'x4' at position 0"),
    ("1e999", "constant '1e999' at position 0 is not a finite float"),
    ("-1e999", "constant '-1e999' at position 0"),
    ("nan", "unknown token 'nan' at position 0"),
    ("inf", "unknown token 'inf' at position 0"),
    ("", "unexpected end of input at position 0"),
    ("   ", "unexpected end of input at position 3"),
    ("add(x0, x1) junk", "unexpected token 'junk' at position 12"),
    ("add", "expected '(' after 'add' at position 0"),
    ("add(", "unexpected end of input at position 4"),
    ("add()", "unexpected token ')' at position 4"),
    ("add(x0 x1)", "unexpected token 'x1' at position 7"),
    ("add(x0,,x1)", "unexpected token ',' at position 7"),
    ("sin(x0", "unexpected end of input at position 6"),
    ("x0(x1)", "'x0' at position 0 takes no arguments"),
    ("(x0)", "unexpected token '(' at position 0"),
    ("const", "unknown token 'const' at position 0"),
    ("True", "unknown token 'True' at position 0"),
    ("gt(x0, x1)", "unknown token 'gt' at position 0"),
    ("-x0", "unexpected character '-' at position 0"),
    (".5", "unexpected character '.' at position 0"),
    ("1.5.3", "unexpected character '.' at position 3"),
    ("1_000", "unexpected token '_000' at position 1"),
    ("0x10", "unexpected token 'x10' at position 1"),
    ("\u0661\u0662", "unexpected character '\u0661' at position 0"),
    ("sin(x0)\x00", "unexpected character '\\x00' at position 7"),
    ("lambda: 0", "unknown token 'lambda' at position 0"),
]


def calls_while_parsing(text: str, pset) -> tuple[TreeParseError, list]:
    """Parse ``text``, which must be refused: the error and every function the parse called
    (Python functions by code name, C functions themselves; ``sys.setprofile``'s call events).
    The count measures the parser's work on any machine, loaded or not, as a clock cannot."""
    calls = []

    def profile(frame, event, arg):
        if event == "call":
            calls.append(frame.f_code.co_name)
        elif event == "c_call":
            calls.append(arg)

    sys.setprofile(profile)
    try:
        parse_tree(text, pset)
    except TreeParseError as err:
        return err, calls
    finally:
        sys.setprofile(None)
    raise AssertionError(f"{text!r} was not refused")


@pytest.mark.parametrize(("text", "message"), BAD_INPUTS)
def test_bad_input_rejected_at_once(text, message):
    error, calls = calls_while_parsing(text, GPDQN)
    # at once: a few dozen calls for these short texts (107 at most, on "add(x0, x1) junk"),
    # none of them one that evaluates text
    assert len(calls) < 200, (len(calls), text)
    assert not [c for c in calls if any(c is f for f in (builtins.eval, builtins.exec,
                                                          builtins.compile))], text
    assert message in str(error)
    assert "\n" not in str(error)
    assert isinstance(error, ValueError)


@pytest.mark.parametrize(
    ("pset", "text", "message"),
    [
        (PSETS["small"], "add(x0, gt(x0, x1))", "type error: 'gt' at position 8 gives bool"),
        (PSETS["small"], "if_then_else(x0, x1, x2)", "type error: 'x0' at position 13"),
        (PSETS["small"], "if_then_else(1.0, x1, x2)", "type error: '1.0' at position 13"),
        (PSETS["small"], "and_(True, False)", "'and_' at position 0 gives bool, float expected"),
        (PSETS["extended_bool"], "add(x0, x1)", "'add' at position 0 gives float, bool expected"),
        (PSETS["extended_bool"], "x0", "'x0' at position 0 gives float, bool expected"),
        (make_pset(2, constants=False), "add(x0, 2.5)", "constant '2.5' at position 8"),
        (make_pset(2), "x2", "unknown token 'x2' at position 0"),
    ],
)
def test_type_and_set_errors(pset, text, message):
    with pytest.raises(TreeParseError, match=message.replace("(", r"\(")):
        parse_tree(text, pset)


def test_parse_rejects_non_str():
    with pytest.raises(TreeParseError, match="must be a str"):
        parse_tree(b"x0", GPDQN)


def _balanced(depth: int) -> str:
    return "x0" if depth == 0 else f"add({_balanced(depth - 1)}, {_balanced(depth - 1)})"


def calls_made(fn) -> int:
    """How many Python and C function calls ``fn()`` makes (``sys.setprofile``): a measure of
    its work that does not depend on the machine's speed or load."""
    count = [0]

    def profile(_frame, event, _arg):
        if event in ("call", "c_call"):
            count[0] += 1

    previous = sys.getprofile()
    sys.setprofile(profile)
    try:
        fn()
    finally:
        sys.setprofile(previous)
    return count[0]


def test_calls_made_counts_the_work():
    assert calls_made(lambda: None) < 5
    assert calls_made(lambda: [abs(i) for i in range(1000)]) >= 1000


def test_size_limits():
    chain = "sin(" * MAX_DEPTH + "x0" + ")" * MAX_DEPTH
    assert len(parse_tree(chain, GPDQN)) == MAX_DEPTH + 1
    with pytest.raises(TreeParseError, match=f"nesting deeper than {MAX_DEPTH}"):
        parse_tree("sin(" + chain + ")", GPDQN)
    deep = "sin(" * 20_000  # far beyond Python's recursion limit, rejected without recursing
    with pytest.raises(TreeParseError, match="nesting deeper"):
        parse_tree(deep, GPDQN)
    assert len(parse_tree(_balanced(12), GPDQN)) == 2**13 - 1 <= MAX_NODES
    with pytest.raises(TreeParseError, match=f"more than {MAX_NODES} nodes"):
        parse_tree(_balanced(13), GPDQN)
    with pytest.raises(TreeParseError, match="characters"):
        parse_tree(" " * MAX_TEXT_LENGTH + "x0", GPDQN)
    def longest_number():
        with pytest.raises(TreeParseError, match="not a finite float"):
            parse_tree("9" * (MAX_TEXT_LENGTH - 1) + "*", GPDQN)

    # one token, one float(): no scan per character (that would be 100,000 calls and more)
    assert calls_made(longest_number) < 1_000


# --- files ----------------------------------------------------------------------------------------
def test_load_rejects_bad_trees_naming_file_and_entry(tmp_path):
    good = {"trees": ["add(x0, 1.5)", "x1"]}
    path = tmp_path / "pareto.json"
    for bad_tree in ["__import__('os')", "add(x0)", "x99", "1e999", "add(x0, x1) junk"]:
        path.write_text(json.dumps([good, {"trees": ["x0", bad_tree]}]))
        with pytest.raises(TreeParseError) as info:
            load_individuals(path, GPDQN)
        message = str(info.value)
        assert str(path) in message and "entry 1" in message and "tree 1" in message


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('{"trees": ["x0"', "malformed JSON"),
        ("", "malformed JSON"),
        ("NaN garbage", "malformed JSON"),
        ("[" * 100_000, "malformed JSON"),
        ("42", "expected an entry or a list of entries"),
        ('"add(x0, x1)"', "expected an entry or a list of entries"),
        ('{"individuals": {"trees": ["x0"]}}', "expected an entry or a list of entries"),
        ('[{"trees": ["x0"]}, 3]', "entry 1: an entry must be a JSON object"),
        ('{"program": []}', "entry 0: an entry needs 'trees'"),
        ('{"trees": "x0"}', "entry 0: an entry needs 'trees'"),
        ('{"trees": []}', "entry 0: an entry needs 'trees'"),
        ('{"trees": ["x0", 1]}', "entry 0: an entry needs 'trees'"),
    ],
)
def test_load_rejects_malformed_files(tmp_path, content, message):
    path = tmp_path / "best.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        load_individuals(path, GPDQN)
    assert str(path) in str(info.value)


def test_load_rejects_invalid_utf8(tmp_path):
    path = tmp_path / "best.json"
    path.write_bytes(b'{"trees": ["\xff"]}')
    with pytest.raises(ValueError, match="malformed JSON"):
        load_individuals(path, GPDQN)


def test_wrong_number_of_outputs_rejected(tmp_path):
    path = tmp_path / "best.json"
    save_individuals(path, {"trees": ["x0", "x1"]})
    assert len(load_individuals(path, GPDQN, n_outputs=2)[0]) == 2
    with pytest.raises(ValueError, match="entry 0: entry has 2 trees, 3 expected"):
        load_individuals(path, GPDQN, n_outputs=3)
    with pytest.raises(ValueError, match="2 trees, 1 expected"):
        individual_from_dict({"trees": ["x0", "x1"]}, GPDQN, n_outputs=1)


def test_individual_to_dict_schema():
    individual = [parse_tree("add(mul(x2, 3.0125), x3)", GPDQN), parse_tree("sin(x0)", GPDQN)]
    entry = individual_to_dict(
        individual,
        env="LunarLander-v3",
        algo="gpdqn",
        return_mean=np.float64(200.5),
        return_std=3.0,
        episodes=100,
    )
    assert entry["trees"] == ["add(mul(x2, 3.0125), x3)", "sin(x0)"]
    assert entry["complexity"] == complexity(individual) == 5 + 5
    assert entry["formula"] == ["3.013*x2 + x3", "sin(x0)"]
    assert entry["env"] == "LunarLander-v3" and entry["episodes"] == 100
    with pytest.raises(ValueError, match="computed"):
        individual_to_dict(individual, trees=["x0"])
    with pytest.raises(ValueError, match="non-finite"):
        individual_to_dict([gp.PrimitiveTree([const_node(GPDQN, float("nan"))])])


def test_save_is_atomic(tmp_path):
    path = tmp_path / "best.json"
    entry = individual_to_dict([parse_tree("x0", GPDQN)], return_mean=np.float32(1.5))
    save_individuals(path, entry)
    saved = path.read_text()
    assert json.loads(saved)["return_mean"] == 1.5
    with pytest.raises(TypeError):
        save_individuals(path, {"trees": ["x1"], "bad": object()})
    with pytest.raises(TypeError, match="entry 1"):
        save_individuals(path, [entry, "x1"])
    assert path.read_text() == saved  # left untouched
    save_individuals(path, [entry, entry])
    assert len(load_individuals(path, GPDQN)) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.json"]  # no temporary left


# --- sympy ----------------------------------------------------------------------------------------
x0, x1, x2, x3 = X[:4]
EXTENDED = make_pset(4, "extended")
LOGIC = make_pset(3, ["add", "gt", "lt", "and_", "or_"], output_type=bool)
SYMPY_CASES = [
    (GPDQN, "add(mul(x2, 3.0), x3)", 3.0 * x2 + x3),
    (GPDQN, "sub(x0, x1)", x0 - x1),
    (GPDQN, "mul(x0, x0)", x0**2),
    (GPDQN, "div(x0, x1)", x0 / x1),
    (GPDQN, "div(x0, sub(x1, x1))", sympy.Float(1.0)),  # the guard, applied where b is a number
    (GPDQN, "div(x0, 1e-07)", sympy.Float(1.0)),
    (GPDQN, "sin(x0)", sympy.sin(x0)),
    (GPDQN, "dif(x0, x1, x2)", x2 + (x1 - x2) / (1 + sympy.exp(-x0))),
    (GPDQN, "dif(x0, x1, x1)", x1),
    (GPDQN, "add(x0, 0.5)", x0 + sympy.Float(0.5)),
    (EXTENDED, "log(x0)", sympy.log(sympy.Abs(x0))),
    (EXTENDED, "log(sub(x0, x0))", sympy.Float(0.0)),
    (EXTENDED, "exp(x1)", sympy.exp(x1)),
    (EXTENDED, "exp(25.0)", sympy.exp(sympy.Float(20.0))),
    (EXTENDED, "if_then_else(gt(x0, 0.5), x1, x2)", sympy.Piecewise((x1, x0 > 0.5), (x2, True))),
    (EXTENDED, "if_then_else(True, x1, x2)", x1),
    (EXTENDED, "if_then_else(False, x1, x2)", x2),
    (EXTENDED, "if_then_else(gt(x0, x1), x2, x2)", x2),
    (LOGIC, "gt(x0, x1)", x0 > x1),
    (LOGIC, "lt(x0, add(x1, 1.5))", x0 < x1 + 1.5),
    (LOGIC, "and_(gt(x0, x1), lt(x2, 1.5))", sympy.And(x0 > x1, x2 < 1.5)),
    (LOGIC, "or_(gt(x0, x1), False)", x0 > x1),
    (LOGIC, "and_(gt(x0, x1), True)", x0 > x1),
    (LOGIC, "or_(lt(x0, x1), True)", sympy.true),
    (LOGIC, "False", sympy.false),
]


@pytest.mark.parametrize(("pset", "text", "expected"), SYMPY_CASES)
def test_to_sympy_exact(pset, text, expected):
    tree = parse_tree(text, pset)
    assert to_sympy(tree, simplify=False) == expected
    assert to_sympy(tree) == expected


def test_to_sympy_of_individual_is_a_list():
    individual = [parse_tree("x0", GPDQN), parse_tree("mul(x1, 2.0)", GPDQN)]
    assert to_sympy(individual) == [x0, 2.0 * x1]
    assert formula_strings(individual, digits=2) == ["x0", "2*x1"]
    assert formula_strings(parse_tree("mul(x1, 0.123456)", GPDQN), digits=3) == ["0.123*x1"]


def test_simplify_pulls_out_common_factors():
    tree = parse_tree("add(mul(x0, x1), mul(x0, x2))", GPDQN)
    assert to_sympy(tree, simplify=False) == x0 * x1 + x0 * x2
    assert to_sympy(tree) == x0 * (x1 + x2)


def _div_denominators(tree: gp.PrimitiveTree, pset, inputs) -> list[np.ndarray]:
    """Values of the second argument of every div node of ``tree`` on ``inputs``."""
    values = []
    for i, node in enumerate(tree):
        if node.name == "div":
            numerator = tree.searchSubtree(i + 1)
            denominator = gp.PrimitiveTree(tree[tree.searchSubtree(numerator.stop)])
            values.append(np.broadcast_to(gp.compile(denominator, pset)(*inputs), inputs[0].shape))
    return values


def test_to_sympy_matches_compile():
    rng = np.random.default_rng(1)
    inputs = rng.normal(size=(4, 200))
    random.seed(11)
    trees = [gp.PrimitiveTree(gp.genHalfAndHalf(GPDQN, 1, 6)) for _ in range(50)]
    for tree in trees:
        expr = to_sympy(tree)
        away = np.ones(inputs.shape[1], dtype=bool)  # points away from div's guard
        for b in _div_denominators(tree, GPDQN, inputs):
            away &= np.abs(b) > 1e3 * DIV_EPS
        with np.errstate(all="ignore"):
            want = np.broadcast_to(gp.compile(tree, GPDQN)(*inputs), away.shape)
            got = np.broadcast_to(sympy.lambdify(X[:4], expr, "numpy")(*inputs), away.shape)
        np.testing.assert_allclose(got[away], want[away], rtol=1e-6, atol=1e-9, err_msg=str(tree))


def test_to_sympy_is_cheap_on_deep_trees():
    # bounded work per node: the formulas of these trees take 500 to 4,100 function calls per
    # node; sympy.simplify on the first of them did not end within 10 minutes
    for name in ("gpdqn", "small"):
        random.seed(5)
        for _ in range(5):
            tree = gp.PrimitiveTree(gp.genFull(PSETS[name], 6, 6))
            calls = calls_made(lambda tree=tree: formula_strings([tree]))
            assert calls <= 20_000 * len(tree), (calls, str(tree))


# --- fuzzing --------------------------------------------------------------------------------------
def _parse_or_reject(text: str, pset) -> None:
    def check() -> None:
        try:
            tree = parse_tree(text, pset)
        except TreeParseError as err:
            assert "\n" not in str(err)
        else:
            assert to_string(tree) == str(tree)
            assert tree[0].ret == pset.ret and len(tree) == len(tree[: tree.searchSubtree(0).stop])
            assert_same_tree(parse_tree(to_string(tree), pset), tree)

    # no blow-up: work linear in the text (at most 39 calls per character seen, with the
    # round trip through to_string)
    calls = calls_made(check)
    assert calls <= 200 + 100 * len(text), f"parsing {text!r} made {calls} calls"


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.text())
def test_arbitrary_text_parses_or_raises(text):
    _parse_or_reject(text, GPDQN)


TOKENS = [
    "add",
    "sin",
    "dif",
    "div",
    "x0",
    "x3",
    "x9",
    "1.5",
    "-2e-3",
    "1e400",
    "True",
    "gt",
    "(",
    ")",
    ",",
    " ",
    "",
    "*",
    ".",
]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(TOKENS), max_size=40), st.sampled_from(sorted(PSETS)))
def test_token_soup_parses_or_raises(tokens, name):
    _parse_or_reject("".join(tokens), PSETS[name])
