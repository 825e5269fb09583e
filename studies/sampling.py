"""Sampled designs of a study file: the ``[sample]`` table -> a fixed table of draws.

A ``[sample]`` table holds the design (``n``, ``method``, ``seed``) and one distribution per
sampled field, each an inline table::

    [sample]
    n = 1000                 # draws (saltelli: base points, see below)
    method = "lhs"           # random | lhs | sobol | halton | saltelli (default random)
    seed = 7                 # integer >= 0 (default 0)
    "exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }
    "exact.params.k" = { dist = "normal", mean = 100.0, std = 8.0, low = 70.0 }
    "exact.params.b" = { dist = "lognormal", mean = 0.18, std = 0.2 }   # of ln(b)
    "exact.params.l" = { dist = "loguniform", low = 0.25, high = 1.0 }
    "solver.method" = { dist = "choice", values = ["fpt", "fpt-newton"] }

Every method first draws points u in the unit cube [0, 1)^D (D: the number of sampled
fields, in file order), then maps column j through the inverse CDF of field j's
distribution:

* ``random``: ``numpy.random.default_rng(seed).random((n, D))``;
* ``lhs``, ``sobol``, ``halton``: ``scipy.stats.qmc`` (LatinHypercube, scrambled Sobol,
  scrambled Halton) with ``rng=seed``; Sobol sizes that are not a power of two are noted;
* ``saltelli``: the design for Sobol first- and total-order indices: a scrambled Sobol
  sequence of 2D columns, A = its first D and B = its last D columns; for each of the n
  base points j the D + 2 rows A_j, AB_j^(1), …, AB_j^(D), B_j, where AB^(i) is A with
  column i taken from B (SALib's ``calc_second_order=False`` layout): n·(D + 2) rows.

Nothing here uses a global random state, so the draws depend on the file's design and
seed only (not on the machine, the worker count or the order scenarios run in).
Distributions: ``uniform`` (low < high), ``normal`` (mean, std > 0, optional truncation
low and/or high), ``lognormal`` (mean and std > 0 of ln x, optional truncation low/high
of x > 0), ``loguniform`` (0 < low < high), ``choice`` (values = [...], optional weights).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["SampleDesign", "Dist", "SampleError", "SampleWarning", "parse_sample", "METHODS",
           "DISTS", "unit_points", "apply_dists"]

METHODS = ("random", "lhs", "sobol", "halton", "saltelli")
DISTS = ("uniform", "normal", "lognormal", "loguniform", "choice")
_KEYS = {
    "uniform": (("low", "high"), ()),
    "normal": (("mean", "std"), ("low", "high")),
    "lognormal": (("mean", "std"), ("low", "high")),
    "loguniform": (("low", "high"), ()),
    "choice": (("values",), ("weights",)),
}
#: the design keys of [sample] (every other key is a sampled field)
DESIGN_KEYS = ("n", "method", "seed")
#: smallest/largest unit-cube coordinate fed to an inverse CDF (keeps ppf(0) = -inf out)
_U_EPS = 2.0 ** -53


class SampleWarning(UserWarning):
    """A [sample] design that runs but could be better (a Sobol size off a power of two)."""


class SampleError(ValueError):
    """A [sample] entry is invalid; ``.key`` names it (the message has no file name)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key = key
        self.problem = problem


@dataclass(frozen=True)
class Dist:
    """One sampled field's distribution (``kind`` one of :data:`DISTS`); ``args`` its
    keys as written (low, high, mean, std, values, weights)."""

    kind: str
    args: dict[str, Any]

    def describe(self) -> str:
        """One line, e.g. ``uniform(0.8, 1.2)`` or ``normal(mean 100, std 8, >= 70)``."""
        a = self.args
        if self.kind in ("uniform", "loguniform"):
            return f"{self.kind}({a['low']:g}, {a['high']:g})"
        if self.kind == "choice":
            w = f", weights {a['weights']}" if "weights" in a else ""
            return f"choice({', '.join(map(repr, a['values']))}{w})"
        of = " of ln x" if self.kind == "lognormal" else ""
        cut = "".join(f", {op} {a[k]:g}" for k, op in (("low", ">="), ("high", "<="))
                      if k in a)
        return f"{self.kind}(mean {a['mean']:g}, std {a['std']:g}{of}{cut})"


@dataclass(frozen=True)
class SampleDesign:
    """A validated [sample] table: ``n`` draws (saltelli: base points) by ``method`` with
    ``seed``; ``fields`` maps each sampled dotted path to its :class:`Dist` in file
    order."""

    n: int
    method: str
    seed: int
    fields: dict[str, Dist] = field(default_factory=dict)

    @property
    def size(self) -> int:
        """Rows of the design: n, or n·(D + 2) for saltelli."""
        return self.n * (len(self.fields) + 2) if self.method == "saltelli" else self.n

    def notes(self) -> list[str]:
        """Remarks that do not stop a run (a Sobol size that is not a power of two)."""
        if self.method in ("sobol", "saltelli") and self.n & (self.n - 1):
            lo = 1 << (self.n.bit_length() - 1)
            return [f"[sample] n = {self.n}: a Sobol sequence keeps its balance at powers "
                    f"of two; n = {lo} or {2 * lo} would be better"]
        return []

    def draws(self) -> dict[str, list[Any]]:
        """Column per sampled field: the :attr:`size` drawn values as plain Python values
        (float, or the choice's own values); computed once per design object."""
        cache = self.__dict__.get("_draws")
        if cache is None:
            cols = apply_dists(unit_points(self), list(self.fields.values()))
            cache = {k: c for k, c in zip(self.fields, cols, strict=True)}
            object.__setattr__(self, "_draws", cache)
        return cache

    def row(self, i: int) -> dict[str, Any]:
        """Draw number ``i`` as {field: value}."""
        return {k: col[i] for k, col in self.draws().items()}


def unit_points(design: SampleDesign) -> np.ndarray:
    """The design's points in [0, 1)^D, shape (size, D), from ``design.seed`` only."""
    d, n = len(design.fields), design.n
    if design.method == "random":
        return np.random.default_rng(design.seed).random((n, d))
    import warnings

    from scipy.stats import qmc

    with warnings.catch_warnings():  # scipy's power-of-two warning: see notes()
        warnings.simplefilter("ignore", UserWarning)
        if design.method == "lhs":
            return qmc.LatinHypercube(d=d, rng=design.seed).random(n)
        if design.method == "sobol":
            return qmc.Sobol(d=d, scramble=True, rng=design.seed).random(n)
        if design.method == "halton":
            return qmc.Halton(d=d, scramble=True, rng=design.seed).random(n)
        base = qmc.Sobol(d=2 * d, scramble=True, rng=design.seed).random(n)
    a, b = base[:, :d], base[:, d:]
    out = np.empty((n, d + 2, d))
    out[:, 0] = a
    for i in range(d):
        out[:, 1 + i] = a
        out[:, 1 + i, i] = b[:, i]
    out[:, d + 1] = b
    return out.reshape(n * (d + 2), d)


def _normal_ppf(u: np.ndarray, mean: float, std: float, low: float | None,
                high: float | None) -> np.ndarray:
    from scipy import special, stats

    if low is None and high is None:
        return mean + std * special.ndtri(u)
    a = -np.inf if low is None else (low - mean) / std
    b = np.inf if high is None else (high - mean) / std
    x = stats.truncnorm.ppf(u, a, b, loc=mean, scale=std)
    return np.clip(x, -np.inf if low is None else low, np.inf if high is None else high)


def apply_dists(u: np.ndarray, dists: list[Dist]) -> list[list[Any]]:
    """Map column j of the unit points ``u`` (shape (rows, D)) through ``dists[j]``'s
    inverse CDF; returns one list of plain values per column."""
    u = np.clip(np.asarray(u, dtype=np.float64), _U_EPS, 1.0 - _U_EPS)
    out: list[list[Any]] = []
    for j, dist in enumerate(dists):
        a, col = dist.args, u[:, j]
        if dist.kind == "uniform":
            x = a["low"] + col * (a["high"] - a["low"])
            x = np.minimum(x, a["high"])
        elif dist.kind == "loguniform":
            lo, hi = math.log(a["low"]), math.log(a["high"])
            x = np.clip(np.exp(lo + col * (hi - lo)), a["low"], a["high"])
        elif dist.kind == "normal":
            x = _normal_ppf(col, a["mean"], a["std"], a.get("low"), a.get("high"))
        elif dist.kind == "lognormal":
            lo = math.log(a["low"]) if "low" in a else None
            hi = math.log(a["high"]) if "high" in a else None
            x = np.exp(_normal_ppf(col, a["mean"], a["std"], lo, hi))
            if "low" in a or "high" in a:
                x = np.clip(x, a.get("low", 0.0), a.get("high", np.inf))
        else:  # choice
            values = a["values"]
            w = np.asarray(a.get("weights", [1.0] * len(values)), dtype=np.float64)
            cum = np.cumsum(w) / w.sum()
            idx = np.minimum(np.searchsorted(cum, col, side="right"), len(values) - 1)
            out.append([values[int(i)] for i in idx])
            continue
        out.append([float(v) for v in x])
    return out


def _number(key: str, name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SampleError(key, f"{name} must be a finite number, got {v!r}")
    return float(v)


def _dist(key: str, table: Any, choice_only: bool) -> Dist:
    """One field's validated distribution table."""
    if not isinstance(table, dict):
        raise SampleError(key, f'expected a distribution table such as {{ dist = "uniform", '
                               f"low = 0.8, high = 1.2 }}, got {table!r}")
    kind = table.get("dist")
    if kind not in DISTS:
        import difflib

        close = difflib.get_close_matches(str(kind), DISTS, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        what = "missing dist" if kind is None else f"unknown distribution {kind!r}{hint}"
        raise SampleError(key, f"{what}; use dist = one of {', '.join(DISTS)}")
    need, optional = _KEYS[kind]
    for k in table:
        if k != "dist" and k not in need + optional:
            raise SampleError(key, f"{kind} takes {', '.join(need + optional)}; unknown "
                                   f"key {k!r}")
    for k in need:
        if k not in table:
            raise SampleError(key, f"{kind} needs {' and '.join(need)}; {k} is missing")
    if choice_only and kind != "choice":
        raise SampleError(key, f'a field that is not a real number takes dist = "choice", '
                               f'e.g. {{ dist = "choice", values = [...] }}; got {kind!r}')
    args: dict[str, Any] = {}
    if kind == "choice":
        values = table["values"]
        if not isinstance(values, list) or not values:
            raise SampleError(key, f"values must be a non-empty list, got {values!r}")
        args["values"] = list(values)
        if "weights" in table:
            w = table["weights"]
            if not isinstance(w, list) or len(w) != len(values):
                raise SampleError(key, f"weights must be a list of {len(values)} numbers "
                                       f"(one per value), got {w!r}")
            ws = [_number(key, "each weight", x) for x in w]
            if any(x < 0 for x in ws) or sum(ws) <= 0:
                raise SampleError(key, f"weights must be >= 0 with a positive sum, "
                                       f"got {w!r}")
            args["weights"] = ws
        return Dist(kind, args)
    for k in need + optional:
        if k in table:
            args[k] = _number(key, k, table[k])
    if "std" in args and not args["std"] > 0:
        raise SampleError(key, f"std must be > 0, got {args['std']:g}")
    if "low" in args and "high" in args and not args["low"] < args["high"]:
        raise SampleError(key, f"low must be < high, got low = {args['low']:g}, "
                               f"high = {args['high']:g}")
    if kind in ("loguniform", "lognormal") and args.get("low", 1.0) <= 0:
        raise SampleError(key, f"{kind} takes values > 0: low must be > 0, got "
                               f"{args['low']:g}")
    if kind == "lognormal" and args.get("high", 1.0) <= 0:
        raise SampleError(key, f"high must be > 0, got {args['high']:g}")
    if kind == "normal" and ("low" in args or "high" in args):
        from scipy import stats

        a = (args.get("low", -np.inf) - args["mean"]) / args["std"]
        b = (args.get("high", np.inf) - args["mean"]) / args["std"]
        if stats.norm.cdf(b) - stats.norm.cdf(a) < 1e-12:
            raise SampleError(key, "the truncation [low, high] holds no probability for "
                                   "this mean and std; widen it")
    return Dist(kind, args)


def _sampled_entries(table: dict[str, Any]) -> dict[str, Any]:
    """The non-design keys of [sample], dotted keys and nested tables flattened down to
    the tables that hold ``dist``."""
    out: dict[str, Any] = {}

    def walk(sub: dict[str, Any], parts: list[str]) -> None:
        for k, v in sub.items():
            here = parts + [k]
            if isinstance(v, dict) and "dist" not in v and v and all(
                    isinstance(x, dict) for x in v.values()):
                walk(v, here)
            else:
                out[".".join(here)] = v

    walk({k: v for k, v in table.items() if k not in DESIGN_KEYS}, [])
    return out


def parse_sample(table: Any, field_kind: Any, max_rows: int) -> SampleDesign:
    """Validate a [sample] table.  ``field_kind(path)`` returns "real" for a field that
    takes a number, "other" for one that only takes dist = "choice", and raises for an
    unknown path; ``max_rows`` is the study size limit the design's rows must keep to.
    Raises :class:`SampleError`."""
    if not isinstance(table, dict):
        raise SampleError("[sample]", "must be a table with n, method, seed and one "
                                      "distribution per sampled field")
    n = table.get("n")
    if n is None:
        raise SampleError("n", "missing; give the number of draws, e.g. n = 1000")
    if isinstance(n, bool) or not isinstance(n, int) or n <= 0:
        raise SampleError("n", f"must be a whole number > 0, got {n!r}")
    method = table.get("method", "random")
    if method not in METHODS:
        raise SampleError("method", f"unknown method {method!r}; use one of "
                                    f"{', '.join(METHODS)}")
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SampleError("seed", f"must be a whole number >= 0 (no decimal point), "
                                  f"got {seed!r}")
    entries = _sampled_entries(table)
    if not entries:
        raise SampleError("[sample]", 'samples no field; add one, e.g. "exact.params.m" = '
                                      '{ dist = "uniform", low = 0.8, high = 1.2 }')
    fields: dict[str, Dist] = {}
    for key, spec in entries.items():
        kind = field_kind(key)
        fields[key] = _dist(key, spec, choice_only=kind != "real")
        if method == "saltelli" and fields[key].kind == "choice":
            raise SampleError(key, 'a saltelli design (Sobol indices) needs continuous '
                                   'distributions; make this field a [grid] axis, or use '
                                   'another method')
    design = SampleDesign(n=n, method=method, seed=seed, fields=fields)
    if design.size > max_rows:
        rows = f" ({design.size:,} rows = n x (D + 2))" if method == "saltelli" else ""
        raise SampleError("n", f"{n:,} draws{rows} exceed the study size limit of "
                               f"{max_rows:,} scenarios; lower n")
    return design
