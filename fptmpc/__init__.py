"""fptmpc: receding-horizon control whose horizon problems are solved by fixed-point iteration.

Subpackages, in layer order (a layer imports only the layers above it in this list;
tests/test_layers.py checks it):

* :mod:`fptmpc.engine` (folder engine/) — pure numerics: numba kernels, plants, costs,
  solvers, closed loop;
* :mod:`fptmpc.store` (fptmpc/store/) — the HDF5 study file: format, writer, readers,
  checks, upgrade;
* :mod:`fptmpc.studies` (studies/) — study files, Dask execution;
* :mod:`fptmpc.analysis` (analysis/) — reading study files, figures and tables (never
  imports studies);
* :mod:`fptmpc.cli` (fptmpc/cli/) — the ``fptmpc`` command.

``import fptmpc`` is cheap: the subpackages load on first attribute access.
"""

from __future__ import annotations

import importlib
from importlib import metadata

try:
    __version__ = metadata.version("fptmpc")
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["engine", "store", "studies", "analysis", "cli", "__version__"]


def __getattr__(name: str):
    if name in ("engine", "store", "studies", "analysis", "cli"):
        return importlib.import_module(f"fptmpc.{name}")
    raise AttributeError(f"module 'fptmpc' has no attribute {name!r}")
