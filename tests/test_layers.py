"""The layers of fptmpc import only downwards: engine <- store <- studies, analysis <- cli.

Every module of the package tree (the folders of pyproject.toml's package-dir, with their
subfolders) is parsed with ``ast``; every import in it (at module level, inside
functions, under ``if TYPE_CHECKING``, and ``importlib.import_module("...")`` with a
constant name) is checked against :data:`ALLOWED`: studies and analysis may use store
and engine but not each other, the store uses only the engine, the engine only itself,
and nothing but the CLI imports the CLI.  The root package ``fptmpc`` (its version) may
be imported from anywhere.  A failure names each offending module, line and import.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: layer -> the layers its modules may import (the root package is always allowed)
ALLOWED: dict[str, frozenset[str]] = {
    "engine": frozenset({"engine"}),
    "store": frozenset({"engine", "store"}),
    "studies": frozenset({"engine", "store", "studies"}),
    "analysis": frozenset({"engine", "store", "analysis"}),
    "cli": frozenset({"engine", "store", "studies", "analysis", "cli"}),
    "": frozenset(),  # fptmpc/__init__.py: its subpackages load lazily, by name
}


def _package_dirs() -> dict[str, Path]:
    """Import name -> folder, from pyproject.toml's [tool.setuptools.package-dir]."""
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return {name: ROOT / folder for name, folder in conf["package-dir"].items()}


def package_modules() -> dict[str, Path]:
    """Dotted module name -> source file, for every .py of the fptmpc package tree."""
    out: dict[str, Path] = {}
    for pkg, folder in _package_dirs().items():
        for path in sorted(folder.rglob("*.py")):
            rel = path.relative_to(folder).with_suffix("")
            if any(p.startswith(".") or p == "__pycache__" for p in rel.parts):
                continue
            parts = [p for p in rel.parts if p != "__init__"]
            out.setdefault(".".join([pkg, *parts]), path)
    return out


def layer_of(module: str) -> str | None:
    """``fptmpc.store.writer`` -> ``store``; the root package -> ``""``; None if not
    fptmpc's."""
    parts = module.split(".")
    if parts[0] != "fptmpc":
        return None
    return parts[1] if len(parts) > 1 else ""


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, dotted name) of every module ``source`` imports, in line order, relative
    imports resolved against ``module``; ``from X import a, b`` counts once, as X (whose
    layer a and b belong to), except ``from fptmpc import engine``: fptmpc.engine."""
    found: list[tuple[int, str]] = []
    base = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                head = base[:len(base) - node.level + 1]
                target = ".".join(head + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "fptmpc":  # from fptmpc import studies: the subpackage counts;
                # from fptmpc import _helper: the root package's own name
                found += [(node.lineno, f"{target}.{a.name}" if a.name in ALLOWED else
                           target) for a in node.names]
            else:
                found.append((node.lineno, target))
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"
                   or isinstance(node.func, ast.Name) and node.func.id == "import_module")):
            found.append((node.lineno, node.args[0].value))
    return sorted(found)


def violations(module: str, source: str, is_package: bool, where: str) -> list[str]:
    """One line per import of ``module`` that reaches a layer it may not use."""
    mine = layer_of(module)
    assert mine in ALLOWED, f"{where}: {module} is in no known layer; add it to ALLOWED"
    out = []
    for line, target in imported_modules(source, module, is_package):
        theirs = layer_of(target)
        if theirs is None or theirs == "" or theirs == mine:
            continue  # a third-party or standard module, the root package, its own layer
        if theirs not in ALLOWED[mine]:
            out.append(f"{where}:{line}: {module} ({mine or 'root'}) imports {target} "
                       f"({theirs})")
    return out


@pytest.mark.slow
def test_no_module_imports_a_layer_above_it() -> None:
    modules = package_modules()
    assert {"fptmpc.cli", "fptmpc.store.writer", "fptmpc.studies.spec",
            "fptmpc.analysis.reader", "fptmpc.engine.config"} <= set(modules)
    bad: list[str] = []
    for module, path in sorted(modules.items()):
        bad += violations(module, path.read_text(), path.name == "__init__.py",
                          str(path.relative_to(ROOT)))
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_every_module_is_in_a_layer() -> None:
    unknown = sorted(m for m in package_modules() if layer_of(m) not in ALLOWED)
    assert not unknown, f"modules in no layer: {unknown}"


def test_the_walker_sees_every_kind_of_import() -> None:
    """The check itself: imports inside functions, relative and by name are all seen."""
    src = ("import fptmpc\n"
           "from fptmpc import engine\n"
           "def f():\n"
           "    from fptmpc.studies.spec import parse_study\n"
           "    from ..cli import main\n"
           "    import importlib\n"
           "    importlib.import_module('fptmpc.studies.runner')\n")
    bad = violations("fptmpc.analysis.reader", src, False, "x.py")
    assert bad == ["x.py:4: fptmpc.analysis.reader (analysis) imports "
                   "fptmpc.studies.spec (studies)",
                   "x.py:5: fptmpc.analysis.reader (analysis) imports fptmpc.cli (cli)",
                   "x.py:7: fptmpc.analysis.reader (analysis) imports "
                   "fptmpc.studies.runner (studies)"], bad
    assert violations("fptmpc.engine.models", "from fptmpc.store.format import LEVELS\n",
                      False, "y.py") == ["y.py:1: fptmpc.engine.models (engine) imports "
                                         "fptmpc.store.format (store)"]
    assert violations("fptmpc.studies.runner", "from fptmpc import analysis\n", False,
                      "w.py") == ["w.py:1: fptmpc.studies.runner (studies) imports "
                                  "fptmpc.analysis (analysis)"]
    assert violations("fptmpc.cli.run", "from fptmpc.studies import runner\n", False,
                      "z.py") == []
