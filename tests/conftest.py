"""Shared fixtures of the test suite (helpers that are plain functions live in
``helpers.py``).

Tiers and markers (registered in pyproject.toml, ``--strict-markers``): ``slow`` is
everything outside the quick check ``python -m pytest -m "not slow"``; ``cluster`` starts a
Dask scheduler and workers; ``subprocess`` starts a Python subprocess or an external tool.
See CONTRIBUTING.md, "Running the tests".
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import write_real_study


@pytest.fixture(scope="session")
def port_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The small real grid study (helpers.PORT_TEXT, first 6 of its rows) written once per
    session at each store level: ``{"metrics" | "summary" | "full": path}``.  Read only."""
    d = tmp_path_factory.mktemp("port")
    return {level: write_real_study(d / f"{level}.h5", level, rows=range(6))
            for level in ("metrics", "summary", "full")}
