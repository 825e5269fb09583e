"""fptmpc analysis: reads study files (HDF5) only: tables, labelled arrays, figures.

``fptmpc.analysis.open_study(path)`` opens a study file; ``.to_dataframe()`` gives the
scenario table (pandas), ``.to_xarray()`` a labelled Dataset.  Figures and summary
tables live in :mod:`fptmpc.analysis.figures` and :mod:`fptmpc.analysis.tables`; every
submodule is also an attribute that loads on first use (``analysis.figures``).
Importing this package loads neither numba nor the engine.
"""

from __future__ import annotations

import importlib

from fptmpc import _submodule_names
from fptmpc.analysis.reader import LevelError, Scenario, Study, open_study

#: every submodule, each an attribute of the package (listed from the folder)
_SUBMODULES: tuple[str, ...] = _submodule_names(__path__)

__all__ = ["open_study", "Study", "Scenario", "LevelError", *_SUBMODULES]


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"fptmpc.analysis.{name}")
    raise AttributeError(f"module 'fptmpc.analysis' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(__all__) | {n for n in globals() if n.startswith("__")})
