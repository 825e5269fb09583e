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

``import fptmpc`` is cheap: the subpackages and ``__version__`` load on first attribute
access.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Iterable

__all__ = ["engine", "store", "studies", "analysis", "cli", "__version__"]

_SUBPACKAGES = ("engine", "store", "studies", "analysis", "cli")


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("fptmpc")
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


def _submodule_names(paths: Iterable[str]) -> tuple[str, ...]:
    """Sorted names of the public modules and packages in a package's folders ``paths``
    (its ``__path__``): ``name.py`` files and folders with an ``__init__.py``, no name
    starting with ``_``.  A directory listing, so cheap enough for import time."""
    names = set()
    for folder in paths:
        try:
            entries = os.listdir(folder)
        except OSError:
            continue
        for entry in entries:
            stem, ext = os.path.splitext(entry)
            if entry.startswith(("_", ".")) or not stem.isidentifier():
                continue
            if ext == ".py" or (not ext and os.path.isfile(os.path.join(folder, entry,
                                                                        "__init__.py"))):
                names.add(stem)
    return tuple(sorted(names))


def __getattr__(name: str):
    if name in _SUBPACKAGES:
        return importlib.import_module(f"fptmpc.{name}")
    if name == "__version__":
        value = globals()["__version__"] = _version()
        return value
    raise AttributeError(f"module 'fptmpc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(__all__) | {n for n in globals() if n.startswith("__")})
