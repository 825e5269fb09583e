"""The public face: every name the packages export and every name the documentation uses.

* Every name in ``__all__`` of :mod:`fptmpc.engine`, :mod:`fptmpc.analysis` and
  :mod:`fptmpc.studies` resolves, and every submodule is an attribute of its package.
* Every ``fptmpc`` name used by the Python code blocks of README.md and docs/*.md, by
  examples/*.py, by the notebook's code cells and by inline code in the Markdown prose
  (``fptmpc.engine.presets.PAPER_SCENARIOS``, ``engine.register_plant(...)``) resolves:
  attribute chains on ``engine``/``analysis``/``studies``/``fptmpc`` and
  ``from fptmpc.X import a, b``.  A synthetic snippet with unknown names shows the check
  fails on them.
* Importing the light modules (``fptmpc.engine.config``, ``fptmpc.engine.presets``,
  ``fptmpc.analysis``, ``fptmpc.studies``) and looking up their names on
  ``fptmpc.engine`` does not import numba (building a config does: it loads the plants).

Names are resolved in a fresh interpreter, so an attribute that only exists because
another test imported its submodule first (``engine.ipopt``) does not pass.  Nothing
compiles a kernel.
"""

from __future__ import annotations

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fptmpc.engine", "fptmpc.analysis", "fptmpc.studies")
#: bare names a documentation snippet may use for a package without importing it first
#: (a later block of the same page reuses an earlier block's import)
DEFAULT_ROOTS = {"fptmpc": "fptmpc", "engine": "fptmpc.engine",
                 "analysis": "fptmpc.analysis", "studies": "fptmpc.studies"}

# --------------------------------------------------------------------------- collection

#: one use of a name: where it is, "attr" (module, [attribute, ...]) or "from" (module, [name])
Ref = dict


def _chain(node: ast.AST) -> tuple[str, list[str]] | None:
    """``a.b.c`` -> ("a", ["b", "c"]); None when the chain does not start at a name."""
    parts: list[str] = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name) and parts:
        return node.id, parts[::-1]
    return None


def python_refs(source: str, rel: str, first_line: int = 1) -> list[Ref]:
    """Every fptmpc name a piece of Python uses; ``rel`` and ``first_line`` (the line of
    the source's first line in that file) label each use ``rel:line``."""
    tree = ast.parse(source)
    #: local name -> (module, attribute path) it stands for
    roots: dict[str, tuple[str, list[str]]] = {k: (v, []) for k, v in DEFAULT_ROOTS.items()}
    refs: list[Ref] = []

    def add(node: ast.AST, kind: str, module: str | None, path: list[str]) -> None:
        refs.append({"where": f"{rel}:{first_line + node.lineno - 1}", "kind": kind,
                     "module": module, "path": path})

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == "fptmpc":
            for alias in node.names:
                if alias.name != "*":
                    add(node, "from", node.module, [alias.name])
                    roots[alias.asname or alias.name] = (node.module, [alias.name])
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "fptmpc":
                    add(node, "from", None, [alias.name])
                    if alias.asname:
                        roots[alias.asname] = (alias.name, [])
    outer = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or id(node) in outer:
            continue
        found = _chain(node)
        if found and found[0] in roots:
            module, prefix = roots[found[0]]
            add(node, "attr", module, prefix + found[1])
    return refs


_FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.S | re.M)
_SPAN = re.compile(r"`([^`\n]+)`")
_PROSE_NAME = re.compile(r"(?<![\w./\\-])((?:fptmpc\.)?(?:engine|analysis|studies)"
                         r"(?:\.[A-Za-z_]\w*)+|fptmpc(?:\.[A-Za-z_]\w*)+)")


def markdown_refs(text: str, rel: str) -> list[Ref]:
    """The fptmpc names of a Markdown page ``rel``: its ```python blocks and its inline
    code (fenced blocks of other languages are skipped)."""
    refs: list[Ref] = []
    prose = text
    for m in _FENCE.finditer(text):
        line = text.count("\n", 0, m.start(2)) + 1
        if m.group(1) == "python":
            refs += python_refs(m.group(2), rel, line)
        prose = prose.replace(m.group(0), "\n" * m.group(0).count("\n"), 1)
    for lineno, line in enumerate(prose.splitlines(), start=1):
        for span in _SPAN.findall(line):
            for name in _PROSE_NAME.findall(span):
                if name.endswith((".py", ".toml", ".md", ".h5")):
                    continue
                head, *rest = name.split(".")
                refs.append({"where": f"{rel}:{lineno}", "kind": "attr",
                             "module": DEFAULT_ROOTS[head], "path": rest})
    return refs


def notebook_refs(path: Path) -> list[Ref]:
    nb = json.loads(path.read_text(encoding="utf-8"))
    refs: list[Ref] = []
    for i, cell in enumerate(nb.get("cells", [])):
        if cell.get("cell_type") == "code":
            src = "".join(cell.get("source", []))
            src = "\n".join(line for line in src.splitlines()
                            if not line.lstrip().startswith(("%", "!")))
            refs += python_refs(src, f"{path.relative_to(ROOT).as_posix()}[cell {i}]")
    return refs


def documented_refs() -> list[Ref]:
    refs: list[Ref] = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        refs += markdown_refs(page.read_text(encoding="utf-8"),
                              page.relative_to(ROOT).as_posix())
    for example in sorted((ROOT / "examples").glob("*.py")):
        refs += python_refs(example.read_text(encoding="utf-8"),
                            example.relative_to(ROOT).as_posix())
    for nb in sorted((ROOT / "analysis" / "notebooks").glob("*.ipynb")):
        refs += notebook_refs(nb)
    return refs


# --------------------------------------------------------------------------- resolution

_RESOLVER = r"""
import importlib, json, sys
missing = []
for ref in json.load(sys.stdin):
    try:
        if ref["kind"] == "from":
            if ref["module"] is None:
                importlib.import_module(ref["path"][0])
            else:
                exec(f"from {ref['module']} import {ref['path'][0]}", {})
        else:
            obj = importlib.import_module(ref["module"])
            for name in ref["path"]:
                obj = getattr(obj, name)
    except Exception as exc:
        missing.append([ref["where"], ref["module"], ref["path"], f"{type(exc).__name__}: {exc}"])
print(json.dumps(missing))
"""


def unresolved(refs: list[Ref]) -> list[list]:
    """The refs that do not resolve in a fresh interpreter: [where, module, path, error]."""
    proc = subprocess.run([sys.executable, "-c", _RESOLVER], input=json.dumps(refs),
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _report(missing: list[list]) -> str:
    return "\n".join(f"{w}: {m or ''}{'.' if m else ''}{'.'.join(p)}  ({e})"
                     for w, m, p, e in missing)


# --------------------------------------------------------------------------- tests


def _exports() -> list[Ref]:
    import importlib

    refs = []
    for pkg in PACKAGES:
        for name in importlib.import_module(pkg).__all__:
            refs.append({"where": f"{pkg}.__all__", "kind": "attr", "module": pkg,
                         "path": [name]})
    return refs


@pytest.mark.slow
def test_every_export_resolves():
    missing = unresolved(_exports())
    assert not missing, "names in __all__ that do not resolve:\n" + _report(missing)


@pytest.mark.parametrize("pkg", PACKAGES)
def test_all_lists_the_exports_and_every_submodule(pkg):
    import importlib

    mod = importlib.import_module(pkg)
    names = mod.__all__
    assert len(names) == len(set(names)), "duplicates in __all__"
    folder = Path(mod.__file__).parent
    modules = {p.stem for p in folder.glob("*.py") if not p.name.startswith("_")}
    modules |= {p.parent.name for p in folder.glob("*/__init__.py")
                if not p.parent.name.startswith("_")}
    assert modules <= set(names), f"submodules missing from {pkg}.__all__: " \
                                  f"{sorted(modules - set(names))}"
    assert set(names) <= set(dir(mod))
    assert not [n for n in dir(mod) if not n.startswith("__") and n not in names], \
        "dir() shows names that __all__ does not export"


def test_engine_exports_what_the_docs_call():
    import fptmpc.engine as engine

    for name in ("run_scenario", "simulate", "paper_scenario", "PAPER_SCENARIOS",
                 "compile_kernels", "kernel_key", "STATUS_NAMES", "STATUS_CONVERGED",
                 "ipopt", "presets", "closed_loop", "random_horizons", "registry"):
        assert name in engine.__all__, name


@pytest.mark.slow
def test_every_documented_name_resolves():
    refs = documented_refs()
    assert len(refs) > 50, "the collection found too little; is the parser broken?"
    assert {"README.md", "docs/plants.md", "examples/expression_plant.py"} <= \
        {r["where"].split(":")[0] for r in refs}
    # self-check: a snippet with unknown names must be reported, its good names not
    bogus = python_refs("from fptmpc import engine\n"
                        "from fptmpc.engine import Duffing, no_such_export\n"
                        "engine.no_such_function(1)\n"
                        "x = engine.presets.NO_SUCH_PRESET\n"
                        "engine.solve_horizon\n", "selfcheck")
    bogus += markdown_refs("run `fptmpc.engine.not_a_name(cfg)` or\n"
                           "`engine.presets.paper_scenario(NAME)`, not `engine/horizon.py`\n"
                           "```python\nengine.ipopt.NoSuchClass\n```\n", "selfcheck.md")
    assert len(bogus) == 9, bogus
    missing = unresolved(refs + bogus)
    caught = sorted(".".join([m[1], *m[2]]) for m in missing if m[0].startswith("selfcheck"))
    assert caught == ["fptmpc.engine.ipopt.NoSuchClass",
                      "fptmpc.engine.no_such_export", "fptmpc.engine.no_such_function",
                      "fptmpc.engine.not_a_name", "fptmpc.engine.presets.NO_SUCH_PRESET"], caught
    missing = [m for m in missing if not m[0].startswith("selfcheck")]
    assert not missing, "the documentation uses names that do not exist:\n" + _report(missing)


def test_light_modules_do_not_import_numba():
    code = ("import sys\n"
            "import fptmpc.engine.config, fptmpc.engine.presets\n"
            "import fptmpc.engine as engine, fptmpc.analysis, fptmpc.studies\n"
            "assert engine.PAPER_SCENARIOS and engine.paper_scenario and engine.ScenarioConfig\n"
            "assert engine.presets and engine.config and dir(engine) and engine.__all__\n"
            "assert 'numba' not in sys.modules, 'numba imported'\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
