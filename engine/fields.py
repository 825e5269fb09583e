"""One declaration per configuration field: its check, default, unit, meaning and uses.

A config field is declared once, as a dataclass field made by :func:`declare`::

    A_x: float = declare(0.1, Real(lo=0.0, lo_open=True), unit="[x]", paper=True,
                         slot="C_A_X", doc="tracking cost width")

Everything else derives from the declaration: the validator (:func:`check_fields`; only
rules between fields stay hand-written), the range text of ``fptmpc fields`` and
docs/fields.md (:meth:`Check.describe`), the boundary probes of the tests
(:meth:`Check.boundaries`), the kernels' named slots (``slot``, see
:mod:`fptmpc.engine.slots`) and the keyword options of ``HorizonSolver`` (``methods``,
``api``).  A bad value raises :class:`ConfigError`, which carries the dotted ``path`` of
the field, so no caller has to read the message to know which field it names.

This module is light: it imports neither numba nor numpy.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

__all__ = ["ConfigError", "Check", "Real", "Integer", "Choice", "Flag", "Text", "Reals",
           "Names", "PerCoordinate", "Declaration", "declare", "declaration", "check_fields",
           "slots_of"]


class ConfigError(ValueError):
    """A configuration value that is refused: ``path`` names the field (dotted, e.g.
    ``"cost.A_x"``; ``""`` if no single field), ``problem`` says what is wrong and how to
    fix it.  ``str(err)`` is ``"path: problem"``."""

    def __init__(self, path: str, problem: str) -> None:
        self.path = path
        self.problem = problem
        super().__init__(f"{path}: {problem}" if path else problem)

    def __reduce__(self):  # picklable across Dask workers
        return (type(self), (self.path, self.problem))

    def under(self, prefix: str) -> ConfigError:
        """The same error with ``prefix`` put in front of its path (``"exact"`` + ``"f"``
        -> ``"exact.f"``)."""
        path = f"{prefix}.{self.path}" if self.path else prefix
        return type(self)(path, self.problem)


# ----------------------------------------------------------------------------- values


def is_real(value: Any) -> bool:
    """A real number that is not a bool (Python or NumPy)."""
    if type(value) is float:  # the common case, without the ABC check
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and \
        type(value).__name__ != "bool_"


def is_int(value: Any) -> bool:
    """An integer that is not a bool (Python or NumPy)."""
    if type(value) is int:
        return True
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and \
        type(value).__name__ != "bool_"


def _num(v: float) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


# ----------------------------------------------------------------------------- checks


class Check:
    """What values a field admits: :meth:`check` refuses the others with a ConfigError,
    :meth:`describe` says it in words, :meth:`boundaries` gives probe values."""

    def check(self, path: str, value: Any) -> None:
        raise NotImplementedError

    def describe(self) -> str:
        raise NotImplementedError

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        """(values just inside, values just outside) every documented boundary."""
        raise NotImplementedError


@dataclass(frozen=True)
class Real(Check):
    """A real number, finite unless ``allow_inf``; optional bounds ``lo``/``hi``, each
    open or closed.  NaN is always refused."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    allow_inf: bool = False

    def check(self, path: str, value: Any) -> None:
        if not is_real(value):
            raise ConfigError(path, f"expected a number{' (or inf)' if self.allow_inf else ''}"
                                    f", got {value!r}")
        v = float(value)
        if math.isnan(v) or (not self.allow_inf and not math.isfinite(v)):
            raise ConfigError(path, f"must be finite, got {value!r}" if not self.allow_inf
                              else f"expected a number (or inf), got {value!r}")
        low = self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo)
        high = self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi)
        if low or high:
            raise ConfigError(path, f"must be {self._bounds()}, got {value!r}")

    def _bounds(self) -> str:
        if self.lo is not None and self.hi is not None:
            return (f"in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}"
                    f"{')' if self.hi_open else ']'}")
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {_num(self.hi)}"
        return "finite" if not self.allow_inf else "a number or ±inf"

    def describe(self) -> str:
        text = self._bounds()
        return text[3:] if text.startswith("in ") else text

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        inside: list[Any] = []
        outside: list[Any] = [float("nan"), "1.0", True]
        if not self.allow_inf:
            outside += [math.inf, -math.inf]
        for bound, is_open, sign in ((self.lo, self.lo_open, 1.0), (self.hi, self.hi_open,
                                                                     -1.0)):
            if bound is None:
                continue
            step = max(abs(bound), 1.0) * 1e-6
            inside.append(bound + sign * step if is_open else bound)
            outside.append(bound if is_open else bound - sign * step)
        if not inside:
            inside.append(0.0 if self.lo is None and self.hi is None else
                          (self.lo if self.lo is not None else self.hi))  # pragma: no cover
        return inside, outside


@dataclass(frozen=True)
class Integer(Check):
    """An integer in ``[lo, hi]`` (``hi`` None: no upper bound)."""

    lo: int
    hi: int | None = None

    def check(self, path: str, value: Any) -> None:
        if not is_int(value):
            raise ConfigError(path, f"expected an integer, got {value!r}")
        if value < self.lo or (self.hi is not None and value > self.hi):
            raise ConfigError(path, f"must be {self._bounds()}, got {value!r}")

    def _bounds(self) -> str:
        return f">= {self.lo}" if self.hi is None else f"in [{self.lo}, {self.hi}]"

    def describe(self) -> str:
        text = self._bounds()
        return text[3:] if text.startswith("in ") else text

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        inside: list[Any] = [self.lo]
        outside: list[Any] = [self.lo - 1, float(self.lo) + 0.5, True, "1"]
        if self.hi is not None:
            inside.append(self.hi)
            outside.append(self.hi + 1)
        return inside, outside


@dataclass(frozen=True)
class Choice(Check):
    """One of a set of strings: ``values``, or ``values_of()`` when the set is only known
    at run time (plant and cost kinds that users register)."""

    values: tuple[str, ...] = ()
    values_of: Callable[[], Iterable[str]] | None = None

    def allowed(self) -> tuple[str, ...]:
        return tuple(self.values_of()) if self.values_of is not None else self.values

    def check(self, path: str, value: Any) -> None:
        allowed = self.allowed()
        if not isinstance(value, str) or value not in allowed:
            raise ConfigError(path, f"must be one of {', '.join(allowed)}; got {value!r}")

    def describe(self) -> str:
        return "one of " + ", ".join(f'"{v}"' for v in self.allowed())

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        allowed = self.allowed()
        return list(allowed), [allowed[0].upper() + "?", "", 1.0]


@dataclass(frozen=True)
class Flag(Check):
    """true or false."""

    def check(self, path: str, value: Any) -> None:
        if not isinstance(value, bool) and type(value).__name__ != "bool_":
            raise ConfigError(path, f"expected true or false, got {value!r}")

    def describe(self) -> str:
        return "true or false"

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        return [True, False], [1, "true", None]


@dataclass(frozen=True)
class Text(Check):
    """A string (non-empty unless ``empty``)."""

    empty: bool = False

    def check(self, path: str, value: Any) -> None:
        if not isinstance(value, str) or (not self.empty and not value):
            raise ConfigError(path, f"must be a {'' if self.empty else 'non-empty '}string, "
                                    f"got {value!r}")

    def describe(self) -> str:
        return "text" if self.empty else "non-empty text"

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        return ["a"], ([] if self.empty else [""]) + [1.0, None]


@dataclass(frozen=True)
class Reals(Check):
    """A list of finite real numbers (possibly empty)."""

    def check(self, path: str, value: Any) -> None:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise ConfigError(path, f"expected a list of numbers, got {value!r}")
        for i, v in enumerate(value):
            Real().check(f"{path}[{i}]", v)

    def describe(self) -> str:
        return "finite numbers"

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        return [(), (0.0, 1.0)], [(0.0, float("nan")), (0.0, math.inf), "0.0"]


_NAME_CHARS = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_"
#: names a coordinate or an input may not take (the SISO variables, the constant pi)
RESERVED_NAMES = ("x", "v", "u", "pi")


@dataclass(frozen=True)
class Names(Check):
    """A list of distinct names (letters, digits and "_", not starting with a digit,
    not x, v, u or pi, not ending in "_dot"), possibly empty: coordinate or input names."""

    def check(self, path: str, value: Any) -> None:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise ConfigError(path, f"expected a list of names, e.g. [\"q1\", \"q2\"], got "
                                    f"{value!r}")
        seen: set[str] = set()
        for i, name in enumerate(value):
            if not isinstance(name, str) or not name or name[0].isdigit() or \
                    any(ch not in _NAME_CHARS for ch in name):
                raise ConfigError(f"{path}[{i}]", f"expected a name (letters, digits, _), got "
                                                  f"{name!r}")
            if name in RESERVED_NAMES or name.endswith("_dot"):
                raise ConfigError(f"{path}[{i}]", f"{name!r} is reserved (x, v, u, pi and "
                                                  f"<name>_dot); choose another name")
            if name in seen:
                raise ConfigError(f"{path}[{i}]", f"{name!r} is given twice; names must be "
                                                  f"distinct")
            seen.add(name)

    def describe(self) -> str:
        return "distinct names"

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        return [()], [("q1", "q1"), ("1q",), ("x",), ("q_dot",), "q1", (1.0,)]


@dataclass(frozen=True)
class PerCoordinate(Check):
    """One value for every coordinate (or input), or a list with one per coordinate: a
    value is ``element``'s, a list is checked element by element (``path[i]``); that its
    length is the plants' d is a rule between fields (fptmpc.engine.config).  For an
    ``element`` that is itself a list (:class:`Reals`), the per-coordinate form is a list
    of such lists."""

    element: Check
    over: str = "coordinate"

    def is_list(self, value: Any) -> bool:
        """True if ``value`` is the per-coordinate (list) form."""
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            return False
        if isinstance(self.element, Reals):
            return bool(value) and all(isinstance(v, (list, tuple)) for v in value)
        return True

    def check(self, path: str, value: Any) -> None:
        if not self.is_list(value):
            self.element.check(path, value)
            return
        if not value:
            raise ConfigError(path, f"an empty list; give one value (every {self.over}) or "
                                    f"one per {self.over}")
        for i, v in enumerate(value):
            self.element.check(f"{path}[{i}]", v)

    def describe(self) -> str:
        return f"{self.element.describe()} (or a list, one per {self.over})"

    def boundaries(self) -> tuple[list[Any], list[Any]]:
        inside, outside = self.element.boundaries()
        one = inside[-1] if isinstance(self.element, Reals) else inside[0]
        bad = outside[0]
        if isinstance(self.element, Reals):
            return inside + [[list(one)]], outside + [[list(one), bad]]
        return inside + [[one]], outside + [[one, bad], []]


# ----------------------------------------------------------------------------- declarations


@dataclass(frozen=True)
class Declaration:
    """Everything about one field besides its name and type.

    check : the values it admits; unit : its unit ("[x]"/"[u]" stand for the plant's
    units); doc : one-line meaning; paper : the paper gives its value; also : a rule
    between fields, in words (checked by hand-written code, e.g. "< u_max");
    methods : the solver methods that use it (None: not a solver option); api : its
    keyword name in ``HorizonSolver(prob, method, **options)`` (None: the field name);
    budget : it is the iteration budget of ``methods``; slot : its named index in a
    kernel's packed vector (e.g. "C_B_X").
    """

    check: Check
    unit: str = ""
    doc: str = ""
    paper: bool = False
    also: str = ""
    methods: tuple[str, ...] | None = None
    api: str | None = None
    budget: bool = False
    slot: str | None = None

    def range_text(self) -> str:
        """The documented range: the check in words, plus the cross-field rule."""
        return self.check.describe() + (f"; {self.also}" if self.also else "")


def declare(default: Any = dataclasses.MISSING, check: Check | None = None, *,
            factory: Any = dataclasses.MISSING, **meta: Any) -> Any:
    """A dataclass field carrying its :class:`Declaration` (``check`` is required; the
    other keywords are Declaration's)."""
    if check is None:
        raise TypeError("declare: every field needs a check")
    md = {"decl": Declaration(check, **meta)}
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=md)
    return dataclasses.field(default=default, metadata=md)


def declaration(f: dataclasses.Field) -> Declaration | None:
    """The Declaration of a dataclass field (None for undeclared ones)."""
    return f.metadata.get("decl")


_DECLARED: dict[type, tuple[tuple[str, Declaration], ...]] = {}


def declared_fields(cls: type) -> tuple[tuple[str, Declaration], ...]:
    """(name, Declaration) of every declared field of the dataclass ``cls``, in order."""
    out = _DECLARED.get(cls)
    if out is None:
        out = _DECLARED[cls] = tuple((f.name, d) for f in dataclasses.fields(cls)
                                     if (d := declaration(f)) is not None)
    return out


def check_fields(obj: Any, prefix: str = "") -> None:
    """Check every declared field of the dataclass instance ``obj`` against its
    declaration; ConfigError naming ``prefix.field`` for the first bad one."""
    for name, decl in declared_fields(type(obj)):
        decl.check.check(f"{prefix}.{name}" if prefix else name, getattr(obj, name))


def slots_of(cls: type) -> dict[str, int]:
    """The kernel slots declared in ``cls``: slot name -> index, in declaration order."""
    names = [d.slot for _, d in declared_fields(cls) if d.slot is not None]
    if len(set(names)) != len(names):
        raise TypeError(f"{cls.__name__}: a kernel slot is declared twice: {names}")
    return {name: i for i, name in enumerate(names)}
