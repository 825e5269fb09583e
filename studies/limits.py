"""Resource limits checked before a run does any work (no expansion, no cluster).

From the study spec alone: the scenario count (:meth:`Study.n_scenarios`), the memory
of the largest scenario's results (from ``result_shapes``), the file size at the store
level, and the free disk space of the output's file system.  Beyond a limit the run is
refused with the numbers and the flag that raises it:

=====================  ===========================================  ==================
limit                  default                                      flag
=====================  ===========================================  ==================
scenarios              10^6                                         --max-scenarios
result memory of one   1 GB (also the largest row the store keeps)  --max-scenario-bytes
scenario
file size (estimate)   the free space on the output's file system   --max-file-bytes
=====================  ===========================================  ==================

Sizes are estimates before compression (``estimate_scenario_bytes`` of fptmpc/store/writer.py
for one scenario); arrays stored once per group are not counted.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from fptmpc.store.format import (
    LEVELS,
    METRIC_META,
    REASON_BYTES,
    STATUS_BYTES,
    decimation,
    group_dims,
    row_variables,
    var_bytes,
)

__all__ = ["Limits", "LimitError", "StudySize", "study_size", "check_limits",
           "add_run_limit_arguments", "limits_from_args", "parse_bytes"]

#: config fields that change the shapes of a scenario's results
SHAPE_KEYS = ("T", "dt", "dt_h", "N", "chaining", "solver.method", "solver.iterations",
              "solver.newton_max_iter", "solver.ipopt_max_iter")
#: largest number of shape-relevant combinations enumerated exactly
MAX_COMBOS = 20_000


class LimitError(ValueError):
    """A study exceeds a resource limit (message: the numbers and the flag)."""


@dataclass(frozen=True)
class Limits:
    """Limits of one run; ``max_file_bytes`` None means the free disk space."""

    max_scenarios: int = 10**6
    max_scenario_bytes: int = 10**9
    max_file_bytes: int | None = None


@dataclass(frozen=True)
class StudySize:
    """Size of a study from its spec: scenario count, result memory of the largest
    scenario, mean file bytes per scenario at the store level, whole-file estimate."""

    n_scenarios: int
    max_scenario_memory: int
    mean_file_bytes: float
    file_bytes: int
    exact: bool  # False: shapes bounded per field instead of enumerated


def _fmt(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if abs(n) >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def parse_bytes(text: str) -> int:
    """``"2G"``, ``"500M"``, ``"1.5e9"``, ``"64k"`` -> bytes (decimal units)."""
    s = text.strip().lower().removesuffix("b")
    mult = {"k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12}.get(s[-1:], 1.0)
    if s[-1:] in "kmgt":
        s = s[:-1]
    try:
        value = float(s) * mult
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 2G, 500M or 1e9, got "
                                         f"{text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a size > 0, got {text!r}")
    return int(value)


def _positive_int(text: str) -> int:
    try:
        value = int(float(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {text!r}")
    return value


def add_run_limit_arguments(run: argparse.ArgumentParser) -> None:
    """Add ``--store`` and the limit flags to the ``fptmpc run`` parser."""
    run.add_argument("--store", choices=LEVELS, metavar="LEVEL",
                     help="what the file keeps: metrics (the table only), summary "
                          "(default: + sampled trajectories and per-horizon summaries) or "
                          "full (every array); overrides [store] level of the study file")
    run.add_argument("--max-scenarios", type=_positive_int, default=Limits.max_scenarios,
                     metavar="N", help="refuse studies with more scenarios (default 10^6)")
    run.add_argument("--max-scenario-bytes", type=parse_bytes,
                     default=Limits.max_scenario_bytes, metavar="SIZE",
                     help="refuse studies whose largest scenario needs more memory for its "
                          "results, e.g. 4G (default 1G); also the largest scenario the "
                          "file stores")
    run.add_argument("--max-file-bytes", type=parse_bytes, default=None, metavar="SIZE",
                     help="refuse studies whose file would be larger (estimate before "
                          "compression; default: the free space of the output's disk)")


def limits_from_args(args: argparse.Namespace) -> Limits:
    return Limits(max_scenarios=getattr(args, "max_scenarios", Limits.max_scenarios),
                  max_scenario_bytes=getattr(args, "max_scenario_bytes",
                                             Limits.max_scenario_bytes),
                  max_file_bytes=getattr(args, "max_file_bytes", None))


# --------------------------------------------------------------------- the estimate


def _get(cfg: Any, key: str) -> Any:
    obj = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def _axis_values(study: Any) -> list[list[dict[str, Any]]]:
    """The study's variation restricted to SHAPE_KEYS: one list of alternatives per
    independent axis (named scenarios, each grid axis, the zip)."""
    axes: list[list[dict[str, Any]]] = []
    if study.named:
        axes.append([{k: v for k, v in over.items() if k in SHAPE_KEYS}
                     for _, over in study.named])
    for key, values in study.grid.items():
        if key in SHAPE_KEYS:
            axes.append([{key: v} for v in values])
    zkeys = [k for k in study.zip if k in SHAPE_KEYS]
    if zkeys:
        n = len(study.zip[zkeys[0]])
        axes.append([{k: study.zip[k][i] for k in zkeys} for i in range(n)])
    sample = getattr(study, "sample", None)
    for key, dist in (sample.fields.items() if sample is not None else ()):
        if key in SHAPE_KEYS:  # a sampled shape field: its choices, or its range's ends
            ends = dist.args.get("values") or [dist.args[k] for k in ("low", "high")
                                               if k in dist.args]
            if ends:
                axes.append([{key: v} for v in ends])
    return axes


def _shapes(values: dict[str, Any]) -> dict[str, tuple[int, ...]] | None:
    """result_shapes for raw field values (None for values the config would refuse)."""
    from fptmpc.engine.result import result_shapes

    try:
        dt, dt_h, T, N = (float(values["dt"]), float(values["dt_h"]), float(values["T"]),
                          int(values["N"]))
        if not (dt > 0 and dt_h > 0 and T > 0) or N < 4:
            return None
        n_steps = int(round(T / dt))
        spi = max(1, int(round(dt_h / dt)))
    except (TypeError, ValueError, OverflowError, ZeroDivisionError):
        return None
    from fptmpc.engine.config import ConfigError, budget_field

    method = values["solver.method"]
    try:
        iters = int(values["solver." + budget_field(method)])
    except (KeyError, TypeError, ValueError, ConfigError):
        return None
    cfg = SimpleNamespace(
        n_steps=n_steps, steps_per_interval=spi, N=N, chaining=values["chaining"],
        solver=SimpleNamespace(method=method, budget=iters))
    return result_shapes(cfg)


def _memory(shapes: dict[str, tuple[int, ...]]) -> int:
    return sum(8 * math.prod(s) for s in shapes.values())


def _file_bytes(shapes: dict, values: dict, options: Any, table: int) -> int:
    if options.level == "metrics":
        return table
    k = decimation(float(values["dt"]), options.trajectory_step, float(values["dt_h"])) \
        if options.level == "summary" else 1
    dims = group_dims(shapes, options.level, k)
    return table + sum(var_bytes(v, dims) for v in row_variables(options.level,
                                                                  options.float32,
                                                                  d=dims.d))


def study_size(study: Any, options: Any = None) -> StudySize:
    """Size of ``study`` at ``options`` (default ``study.store``) from its spec, without
    expanding it: shape-relevant combinations are enumerated (or, beyond MAX_COMBOS,
    bounded field by field)."""
    from fptmpc.engine.config import ScenarioConfig, config_replace, config_to_flat

    options = options or study.store
    n = study.n_scenarios()
    try:
        base = config_replace(ScenarioConfig(), study.base)
    except ValueError:
        base = ScenarioConfig()
    flat = config_to_flat(base)
    table = (8 * (len(flat) + len(METRIC_META) + 6) + REASON_BYTES + STATUS_BYTES
             + 2 * len(json.dumps(flat)) + 64)
    base_values = {k: _get(base, k) for k in SHAPE_KEYS}
    axes = _axis_values(study)
    n_combos = math.prod(len(a) for a in axes) if axes else 1
    combos: list[dict[str, Any]] = []
    exact = n_combos <= MAX_COMBOS
    if exact:
        for pick in itertools.product(*axes):
            values = dict(base_values)
            for part in pick:
                values.update(part)
            combos.append(values)
    else:  # a bound: the largest numbers of steps, horizons and iterations of any axis
        values = dict(base_values)
        pool: dict[str, list[Any]] = {k: [v] for k, v in base_values.items()}
        for axis in axes:
            for part in axis:
                for k, v in part.items():
                    pool[k].append(v)
        values.update(T=max(pool["T"]), dt=min(pool["dt"]), dt_h=min(pool["dt_h"]),
                      N=max(pool["N"]), chaining="first-interval" if "first-interval" in
                      pool["chaining"] else pool["chaining"][0],
                      **{"solver.iterations": max(pool["solver.iterations"]),
                         "solver.newton_max_iter": max(pool["solver.newton_max_iter"])})
        combos = [dict(values, **{"solver.method": m}) for m in set(pool["solver.method"])]
    mem, fbytes = 0, []
    for values in combos:
        shapes = _shapes(values)
        if shapes is None:
            continue
        mem = max(mem, _memory(shapes))
        fbytes.append(_file_bytes(shapes, values, options, table))
    mean = (max(fbytes) if not exact else sum(fbytes) / len(fbytes)) if fbytes else table
    return StudySize(n, mem, mean, int(mean * n), exact)


def _existing_dir(out: Path) -> Path:
    here = Path(out).resolve().parent
    while not here.exists() and here != here.parent:
        here = here.parent
    return here


def _writable(here: Path) -> bool:
    """False on a read-only file system or a directory we cannot write (the store then
    says so; a free-space figure would only mislead)."""
    try:
        ro = bool(os.statvfs(here).f_flag & os.ST_RDONLY)
    except OSError:
        ro = False
    return not ro and os.access(here, os.W_OK)


def check_limits(study: Any, out: str | Path, options: Any = None,
                 limits: Limits | None = None) -> StudySize:
    """Refuse (raise :class:`LimitError`) a study beyond ``limits`` before any work;
    returns the :class:`StudySize` it measured."""
    limits = limits or Limits()
    n = study.n_scenarios()
    if n > limits.max_scenarios:
        raise LimitError(f"{study.source}: the study has {n:,} scenarios, more than the "
                         f"limit of {limits.max_scenarios:,}; shrink the grid or raise the "
                         f"limit with --max-scenarios {n}")
    size = study_size(study, options)
    if size.max_scenario_memory > limits.max_scenario_bytes:
        raise LimitError(
            f"{study.source}: its largest scenario needs {_fmt(size.max_scenario_memory)} "
            f"of memory for its results, more than the limit of "
            f"{_fmt(limits.max_scenario_bytes)}; shorten T, coarsen dt or lower N, or raise "
            f"the limit with --max-scenario-bytes {_fmt_flag(size.max_scenario_memory)}")
    out = Path(out)
    have = out.stat().st_size if out.exists() else 0
    need = max(0, size.file_bytes - have)
    cap = limits.max_file_bytes
    where = "the limit"
    here = _existing_dir(out)
    if cap is None:
        if not _writable(here):
            return size
        cap, where = shutil.disk_usage(here).free, f"the free space on {here}"
    if need > cap:
        raise LimitError(
            f"{study.source}: the file {out} would need about {_fmt(need)} more (estimate "
            f"before compression, {_fmt(size.mean_file_bytes)} per scenario at store level "
            f"{(options or study.store).level!r}), more than {where} ({_fmt(cap)}); choose "
            f"a coarser level with --store, free space, or raise the limit with "
            f"--max-file-bytes {_fmt_flag(need)}")
    return size


def _fmt_flag(n: float) -> str:
    return f"{math.ceil(n / 1e6 * 1.01)}M" if n < 1e9 else f"{math.ceil(n / 1e9 * 1.01)}G"
