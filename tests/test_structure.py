"""The package's structure rules, checked on the source (ast), not by importing it.

No module of ``gp_torchrl/`` or ``scripts/`` reaches into another gp_torchrl module's private
names: no ``from gp_torchrl.X import _name``, no ``import gp_torchrl._x`` /
``from gp_torchrl import _x``, no ``name._private`` on a name imported from gp_torchrl (dunder
names are fine). What one module needs from another is public there (in its ``__all__``, with a
docstring) or lives in the module that uses it. Tests may look inside (they hold the internals
to their references).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _absolute(node: ast.ImportFrom, path: Path) -> str | None:
    """The module an ``from ... import`` names, relative imports resolved."""
    if not node.level:
        return node.module
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package.pop()
    base = package[: len(package) - node.level + 1]
    return ".".join([*base, node.module] if node.module else base)


def private_uses(path: Path) -> list[tuple[int, str]]:
    """(line, what) for each use of another gp_torchrl module's private name in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    own = _module_name(path)
    found: list[tuple[int, str]] = []
    imported: set[str] = set()  # local names bound to gp_torchrl modules or their members
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = _absolute(node, path) or ""
            if module != "gp_torchrl" and not module.startswith("gp_torchrl."):
                continue
            if any(_private(part) for part in module.split(".")) and module != own:
                found.append((node.lineno, f"from {module} import ..."))
                continue
            for alias in node.names:
                if _private(alias.name) and module != own:
                    found.append((node.lineno, f"from {module} import {alias.name}"))
                else:
                    imported.add(alias.asname or alias.name)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name != "gp_torchrl" and not alias.name.startswith("gp_torchrl."):
                    continue
                if any(_private(part) for part in alias.name.split(".")):
                    found.append((node.lineno, f"import {alias.name}"))
                imported.add(alias.asname or alias.name.split(".")[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            while isinstance(base, ast.Attribute) and not _private(base.attr):
                base = base.value  # gp_torchrl.rl.envs._x: the chain's root is the imported name
            if isinstance(base, ast.Name) and base.id in imported:
                found.append((node.lineno, f"{ast.unparse(node)}"))
    return sorted(set(found))


def sources() -> list[Path]:
    return sorted([*ROOT.glob("gp_torchrl/**/*.py"), *ROOT.glob("scripts/**/*.py")])


def test_no_private_names_across_modules():
    findings = {(str(path.relative_to(ROOT)), line, what)
                for path in sources() for line, what in private_uses(path)}
    report = [f"{f}:{line}: {what}" for f, line, what in sorted(findings)]
    assert not report, f"{len(report)} private name(s) used across modules:\n" + "\n".join(report)


def test_the_check_finds_each_kind_of_private_use(tmp_path, monkeypatch):
    # the checker itself, on a module written for it: every kind of private use is named
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    (tmp_path / "gp_torchrl").mkdir()
    module = tmp_path / "gp_torchrl" / "probe.py"
    module.write_text(
        "import gp_torchrl._hidden\n"
        "import gp_torchrl.rl.envs as envs\n"
        "from gp_torchrl import _native, forest\n"
        "from gp_torchrl.algorithms.gpdqn import _set_fitness, GPDQN\n"
        "from . import _sibling\n"
        "from gp_torchrl.probe import _own\n"  # its own private names: fine
        "envs._quota(1, 2)\n"
        "forest.Forest.__init__\n"  # dunder: fine
        "GPDQN._private_method\n"
        "gp_torchrl.rl.envs._LaneAccounts\n"
        "other._x\n"  # not imported from gp_torchrl: not ours to judge
    )
    assert [what for _line, what in private_uses(module)] == [
        "import gp_torchrl._hidden",
        "from gp_torchrl import _native",
        "from gp_torchrl.algorithms.gpdqn import _set_fitness",
        "from gp_torchrl import _sibling",
        "envs._quota",
        "GPDQN._private_method",
        "gp_torchrl.rl.envs._LaneAccounts",
    ]
    assert [line for line, _what in private_uses(module)] == [1, 3, 4, 5, 7, 9, 10]


# --- layers: who may import whom ----------------------------------------------------------------
# the order of the layers, lowest first: a module imports only its own layer or those below
LAYERS = (
    ("gp_torchrl.genome", "gp_torchrl.bounds", "gp_torchrl.native", "gp_torchrl.trees",
     "gp_torchrl.linear"),
    ("gp_torchrl.rl",),
    ("gp_torchrl.algorithms",),
    ("gp_torchrl.run",),
    ("gp_torchrl",),  # the package's own __init__: the public API, above everything
)
# the exceptions, each a leaf (it imports nothing of gp_torchrl, so it cannot close a circle),
# importable from every layer:
LEAVES = {
    # the schema engine (key, Schema, check_config): every layer's settings are made with it
    "gp_torchrl.run.config",
    # the run folder's writers (atomic files, strict JSON): the teacher (rl/) and distill's
    # dataset (algorithms/) write into the run folder as run/ does
    "gp_torchrl.run.files",
}
# the upward imports that stay, each with its reason (at most two)
UPWARD = {
    # random_forest(env) builds a population for a TorchRL env: it reads the env's action spec
    # with the actors' spec helpers (the drop-in's factory; trees/ has no other TorchRL part)
    "gp_torchrl.trees.population -> gp_torchrl.rl.actors",
}


def _layer(module: str) -> int:
    best, index = -1, -1
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, index = len(prefix), i
    return index


def _resolve(name: str, modules: set[str]) -> str | None:
    """The gp_torchrl module an import names (``from a.b import c``: ``a.b.c`` when that is a
    module, else ``a.b``)."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """{module: the gp_torchrl modules it imports}, every import (module level or in a function)
    of ``gp_torchrl/``; ``from X import name`` imports ``X.name`` when that is a module."""
    paths = sorted((root / "gp_torchrl").rglob("*.py"))
    modules = {_module_name_in(p, root) for p in paths}
    graph: dict[str, set[str]] = {}
    for path in paths:
        own = _module_name_in(path, root)
        edges = graph.setdefault(own, set())
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            names = []
            if isinstance(node, ast.ImportFrom):
                base = _absolute_in(node, path, root) or ""
                names = [f"{base}.{alias.name}" for alias in node.names] + [base]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            for name in names:
                if name == "gp_torchrl" or name.startswith("gp_torchrl."):
                    target = _resolve(name, modules)
                    if target and target != own:
                        edges.add(target)
    return graph


def _module_name_in(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _absolute_in(node: ast.ImportFrom, path: Path, root: Path) -> str | None:
    if not node.level:
        return node.module
    package = _module_name_in(path, root).split(".")
    if path.name != "__init__.py":
        package.pop()
    base = package[: len(package) - node.level + 1]
    return ".".join([*base, node.module] if node.module else base)


def _packages_of(module: str) -> set[str]:
    """A package's ``__init__`` runs before any of its modules: ``a.b.c`` needs ``a.b``, ``a``."""
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph`` (strongly connected components of more than one module),
    a package's ``__init__`` not counted as imported by its own modules."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w in _packages_of(v):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for each import of a module ``b`` of a higher layer than ``a``'s (the leaves
    aside)."""
    return sorted(edge for a, targets in graph.items() for b in targets
                  if b not in LEAVES and b not in _packages_of(a) and _layer(b) > _layer(a)
                  and (edge := f"{a} -> {b}"))


def test_no_import_circle_in_the_package():
    found = circles(import_graph())
    assert not found, "import circles: " + "; ".join(" <-> ".join(c) for c in found)


def test_modules_import_only_downward_or_a_leaf():
    graph = import_graph()
    assert all(_layer(m) >= 0 for m in graph), [m for m in graph if _layer(m) < 0]
    assert len(UPWARD) <= 2
    assert set(upward_imports(graph)) == UPWARD, upward_imports(graph)
    for leaf in LEAVES:  # a leaf stays one
        assert not graph[leaf], f"{leaf} imports {sorted(graph[leaf])}"


def test_the_layer_checks_find_a_circle_and_an_upward_import(tmp_path):
    # the checks themselves, on a package written for them
    package = tmp_path / "gp_torchrl"
    for sub in ("trees", "rl", "run"):
        (package / sub).mkdir(parents=True)
        (package / sub / "__init__.py").write_text("")
    (package / "__init__.py").write_text("")
    (package / "trees" / "a.py").write_text("from gp_torchrl.rl.b import x\n")
    (package / "rl" / "b.py").write_text("def f():\n    from gp_torchrl.trees import a\n")
    (package / "run" / "config.py").write_text("import json\n")
    (package / "rl" / "c.py").write_text("from gp_torchrl.run.config import Schema\n")
    graph = import_graph(tmp_path)
    assert circles(graph) == [["gp_torchrl.rl.b", "gp_torchrl.trees.a"]]
    assert upward_imports(graph) == ["gp_torchrl.trees.a -> gp_torchrl.rl.b"]  # (c: a leaf)
