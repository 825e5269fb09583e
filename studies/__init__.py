"""fptmpc studies: study files, Dask execution, the HDF5 store, the ``fptmpc`` command.

Every submodule is an attribute that loads on first use (``studies.runner``,
``studies.spec``, …); importing the package itself loads none of them.
"""

from __future__ import annotations

import importlib

from fptmpc import _submodule_names

#: every submodule, each an attribute of the package (listed from the folder)
_SUBMODULES: tuple[str, ...] = _submodule_names(__path__)

__all__ = list(_SUBMODULES)


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"fptmpc.studies.{name}")
    raise AttributeError(f"module 'fptmpc.studies' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(__all__) | {n for n in globals() if n.startswith("__")})
