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
