"""One registry for plants and costs, keyed by ``kind``.

Every place that turns configuration into a plant or a cost goes through here:
the closed loop, the Dask workers, the study store's parameter table and the
figure labels.  Built-in kinds are always present (plants ``duffing``,
``vanderpol`` and ``expression`` -- :class:`fptmpc.engine.ExpressionPlant`, any
f given as text -- and costs ``tamed`` and ``power``); user plants are added
with :func:`register_plant`.

A registered plant class declares its parameters (:class:`Param`: name,
default, unit, meaning, lower bound) and the units of its position ``x`` and
input ``u``.  Registration lives in the process that made it.  For Dask
workers the kinds a study uses travel with each task as a snapshot
(:func:`snapshot`) that is active only while that task runs (:func:`scope`),
so nothing a study registers outlives it in a long-lived worker.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from fptmpc.engine.fields import ConfigError

__all__ = [
    "Param",
    "register_plant",
    "unregister_plant",
    "plant_class",
    "plant_kinds",
    "cost_class",
    "cost_kinds",
    "snapshot",
    "scope",
    "BUILTIN_PLANTS",
]

_KIND_RE = re.compile(r"^[a-z][a-z0-9_-]*$")


@dataclass(frozen=True)
class Param:
    """One plant parameter: name, default value, unit, one-line meaning and bounds.

    ``lo`` is a lower bound (``lo_open``: strict), ``None`` for none.
    """

    name: str
    default: float
    unit: str = ""
    doc: str = ""
    lo: float | None = None
    lo_open: bool = False

    def check(self, where: str, value: Any) -> float:
        """``value`` as a float; ValueError naming ``where`` if not a finite number in range."""
        if isinstance(value, bool) or not _is_number(value):
            raise ConfigError(f"{where}", f"expected a number, got {value!r}")
        try:
            v = float(value)
        except OverflowError:  # an int beyond the float range
            v = math.inf
        if not math.isfinite(v):
            raise ConfigError(f"{where}", f"must be finite, got {value!r}")
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            op = ">" if self.lo_open else ">="
            raise ConfigError(f"{where}", f"must be {op} {self.lo:g}, got {value!r}")
        return v


def _is_number(value: Any) -> bool:
    import numbers

    return isinstance(value, numbers.Real)


#: kind -> plant class; filled by fptmpc.engine.models (built-ins) and register_plant
_PLANTS: dict[str, type] = {}
#: kinds that ship with the package (never replaced or removed)
BUILTIN_PLANTS: tuple[str, ...] = ("duffing", "vanderpol", "expression", "arm2")
#: kind -> cost class; filled by fptmpc.engine.costs
_COSTS: dict[str, type] = {}
#: the snapshot of the running task (workers), consulted before _PLANTS
_SCOPE: contextvars.ContextVar[Mapping[str, type] | None] = contextvars.ContextVar(
    "fptmpc_plant_scope", default=None)


def _builtin(kind: str, cls: type) -> None:
    """Register a built-in plant class (used by the engine's own modules)."""
    _PLANTS[kind] = cls


def _builtin_cost(kind: str, cls: type) -> None:
    _COSTS[kind] = cls


def _check_plant_class(kind: str, cls: type) -> None:
    from fptmpc.engine.models import Plant

    if not (isinstance(cls, type) and issubclass(cls, Plant)):
        raise ConfigError(f"{kind}", f"expected a subclass of fptmpc.engine.Plant, got {cls!r}")
    if getattr(cls, "d", 1) != 1:
        import inspect

        for name in ("vf", "vderivs") + (("affine",) if cls.is_affine else ()):
            if inspect.getattr_static(cls, name, None) is None:
                raise ConfigError(f"{kind}", f"{cls.__name__} has d = {cls.d} coordinates but "
                                 f"no jitted {name} (see fptmpc.engine.vector_plants)")
        if len(cls.INPUTS) != cls.d:
            raise ConfigError(f"{kind}", f"{cls.__name__} has {cls.d} coordinates and "
                             f"{len(cls.INPUTS)} inputs; underactuated plants are not "
                             f"supported (yet)")
    elif getattr(cls, "derivs", None) is None:
        raise ConfigError(f"{kind}", f"{cls.__name__} has no jitted derivs(x, v, u, theta)")
    names = [p.name for p in cls.param_specs()]
    if len(set(names)) != len(names):
        raise ConfigError(f"{kind}", f"{cls.__name__} declares a parameter twice: {names}")


def register_plant(kind: str, cls: type, *, replace: bool = False) -> None:
    """Make plant class ``cls`` available as ``kind`` in configs and study files.

    ``cls`` is a :class:`fptmpc.engine.Plant` subclass with a jitted ``derivs`` and
    its parameters declared in ``PARAMS`` (or as keyword defaults of ``__init__``).
    Re-registering a kind needs ``replace=True``; built-in kinds cannot be replaced.
    """
    if not isinstance(kind, str) or not _KIND_RE.match(kind):
        raise ConfigError("kind", f"use lower-case letters, digits, '-' or '_' starting with a "
                         f"letter, got {kind!r}")
    if kind in BUILTIN_PLANTS:
        raise ConfigError("kind", f"{kind!r} is a built-in plant and cannot be replaced; "
                         f"register your plant under another name")
    if kind in _PLANTS and not replace and _PLANTS[kind] is not cls:
        raise ConfigError("kind", f"{kind!r} is already registered ({_PLANTS[kind].__name__}); "
                         f"pass replace=True to replace it")
    _check_plant_class(kind, cls)
    _PLANTS[kind] = cls


def unregister_plant(kind: str) -> None:
    """Remove a user-registered plant kind (built-ins stay)."""
    if kind in BUILTIN_PLANTS:
        raise ConfigError("kind", f"{kind!r} is built in and cannot be removed")
    _PLANTS.pop(kind, None)


_LOADED: list[bool] = []


def _ensure_builtins() -> None:
    """Import the modules that register the built-in kinds (once per process)."""
    if _LOADED:
        return
    import fptmpc.engine.costs  # noqa: F401  (registers the built-in costs)
    import fptmpc.engine.models  # noqa: F401  (registers the built-in plants)

    with contextlib.suppress(ImportError):
        import fptmpc.engine.expression  # noqa: F401
    import fptmpc.engine.arm  # noqa: F401  (registers the two-link arm, kind "arm2")
    _LOADED.append(True)


def plant_kinds() -> list[str]:
    """Every plant kind known in this process (and the running task's snapshot)."""
    _ensure_builtins()
    kinds = dict(_PLANTS)
    kinds.update(_SCOPE.get() or {})
    return sorted(kinds)


def plant_class(kind: str) -> type:
    """The plant class of ``kind``; ValueError listing the known kinds."""
    _ensure_builtins()
    scoped = _SCOPE.get()
    if scoped and kind in scoped:
        return scoped[kind]
    if kind in _PLANTS:
        return _PLANTS[kind]
    raise ConfigError("kind", f"unknown plant {kind!r}; known plants are "
                     f"{', '.join(plant_kinds())} (register your own with "
                     f"fptmpc.engine.register_plant)")


def cost_kinds() -> list[str]:
    _ensure_builtins()
    return sorted(_COSTS)


def cost_class(kind: str) -> type:
    """The cost class of ``kind`` (``tamed`` or ``power``)."""
    _ensure_builtins()
    if kind not in _COSTS:
        raise ConfigError("kind", f"unknown cost {kind!r}; use one of {', '.join(cost_kinds())}")
    return _COSTS[kind]


def snapshot(kinds: Iterator[str] | list[str] | set[str]) -> dict[str, type]:
    """The user-registered classes among ``kinds`` (built-ins are left out: every
    process has them).  This is what a Dask task carries to its worker."""
    out: dict[str, type] = {}
    for kind in kinds:
        if kind in BUILTIN_PLANTS:
            continue
        out[kind] = plant_class(kind)
    return out


@contextlib.contextmanager
def scope(plants: Mapping[str, type] | None) -> Iterator[None]:
    """Make the snapshot ``plants`` visible to :func:`plant_class` inside the block only."""
    token = _SCOPE.set(dict(plants or {}))
    try:
        yield
    finally:
        _SCOPE.reset(token)
