"""The distribution installs one import package, fptmpc (not top-level engine/studies/analysis),
with its study files, notebook and py.typed marker: a real non-editable install into a
fresh directory, imported from a neutral working directory."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
import importlib.util, json, sys
import fptmpc, fptmpc.engine, fptmpc.store.writer, fptmpc.cli, fptmpc.analysis.reader
out = {"file": fptmpc.__file__, "engine_file": fptmpc.engine.__file__,
       "version": fptmpc.__version__,
       "top_level": [t for t in ("engine", "studies", "analysis")
                     if importlib.util.find_spec(t) is not None]}
print(json.dumps(out))
"""

pytestmark = [pytest.mark.slow, pytest.mark.subprocess]


def test_pip_install_gives_one_namespace(tmp_path):
    target = tmp_path / "site"
    done = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps",
         "--quiet", "--target", str(target), str(ROOT)],
        capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    tops = sorted(p.name for p in target.iterdir() if not p.name.endswith(".dist-info")
                  and p.name != "bin")
    assert tops == ["fptmpc"], tops  # no top-level engine/, studies/, analysis/
    pkg = target / "fptmpc"
    for sub in ("engine", "store", "studies", "analysis", "cli"):
        assert (pkg / sub / "__init__.py").is_file(), sub
    assert (pkg / "py.typed").is_file()
    assert (pkg / "studies" / "paper.toml").is_file()
    assert (pkg / "analysis" / "notebooks" / "paper_figures.ipynb").is_file()
    run = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         cwd=tmp_path, timeout=300,
                         env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, run.stderr
    got = json.loads(run.stdout.strip().splitlines()[-1])
    assert got["file"].startswith(str(target)) and got["engine_file"].startswith(str(target))
    assert got["top_level"] == []  # `import engine` (studies, analysis) fails
    assert got["version"] not in ("", "0+unknown")
