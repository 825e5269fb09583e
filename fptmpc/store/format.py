"""What a study file holds, level by level (schema version 3; docs/hdf5-schema.md).

This module is the single description of the layout: the writer (fptmpc/store/writer.py),
the size estimate (:func:`row_variables`), the reader (analysis/reader.py) and the
upgrade from schema 1 all take names, dimensions, units and dtypes from here.  It
imports neither numba nor the engine, so reading code that needs only the layout
stays light.

Store levels (``[store] level``):

* ``metrics``: the scenario table only (parameters, status, reason, metrics);
* ``summary``: the table, trajectories sampled every ``trajectory_step`` (default the
  scenario's horizon step dt_h), per horizon the final ‖∇Φ‖, iteration count, solver
  status, constraint residual and the extreme eigenvalues of JᵀJ;
* ``full``: every result array at full resolution.

Arrays that are equal for every scenario of a group (the time grid, the horizon start
times, and x_nominal when the nominal trajectory does not vary in the group) are
stored once per group, not once per scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["SCHEMA", "SCHEMA_VERSION", "READABLE_VERSIONS", "LEVELS", "FINISHED", "STATUSES",
           "REASON_BYTES", "STATUS_BYTES", "OPTIONAL_ARRAYS", "METRIC_META", "ARRAY_META",
           "DIM_META",
           "VarSpec", "GroupDims", "group_dims", "row_variables", "group_variables",
           "coordinate_values", "decimation", "TRAJECTORIES", "LEVEL_OF_ARRAY",
           "cf_units", "plant_units", "var_shape", "reduce_result", "var_bytes",
           "reduce_array", "reduce_block", "INTEGER_ARRAYS", "to_stored", "from_stored",
           "absent_optional", "decode_text", "decode_many", "encode_text", "cf_unit_comment",
           "TIME_UNITS",
           "TIME_CALENDAR", "reader_units", "COORD_AXIS", "INPUT_AXIS", "COORD_METRICS",
           "INPUT_METRICS", "per_coord_metric", "var_dims"]

SCHEMA = "fptmpc-study"
SCHEMA_VERSION = 3
#: schema versions the readers of this version understand (1 and 2 are read as they are;
#: ``fptmpc upgrade`` converts them)
READABLE_VERSIONS = (1, 2, 3)
LEVELS = ("metrics", "summary", "full")
STATUSES = ("pending", "ok", "diverged", "failed")
FINISHED = ("ok", "diverged", "failed")
REASON_BYTES = 512
STATUS_BYTES = 8

#: summary metrics (engine.result.METRIC_NAMES order): units, long_name
METRIC_META: dict[str, tuple[str, str]] = {
    "rms_realized_nominal": ("m", "RMS of realized minus nominal position"),
    "rms_optimized_nominal": ("m", "RMS of optimized minus nominal position"),
    "rms_realized_optimized": ("m", "RMS of realized minus optimized position"),
    "max_abs_realized_nominal": ("m", "largest |realized - nominal| position"),
    "max_abs_optimized_nominal": ("m", "largest |optimized - nominal| position"),
    "max_abs_realized_optimized": ("m", "largest |realized - optimized| position"),
    "max_abs_force": ("N", "largest |applied force|"),
    "rms_force": ("N", "RMS of the applied force"),
    "final_grad_norm_median": ("1", "median over horizons of the final norm of grad Phi"),
    "final_grad_norm_max": ("1", "largest over horizons of the final norm of grad Phi"),
    "constraint_residual_max": ("m", "largest constraint residual norm over horizons"),
    "saturation_fraction": ("1", "share of steps whose applied force was clipped"),
    "wall_time_s": ("s", "wall time measured inside the scenario run"),
}

#: every array of engine.result (name -> units, long_name, dimensions after "scenario")
ARRAY_META: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "t": ("s", "controller time grid", ("time",)),
    "x_nominal": ("m", "nominal trajectory x^N(t)", ("time",)),
    "x_optimized": ("m", "tracked optimized trajectory x^O(t)", ("time",)),
    "x_realized": ("m", "realized plant position q(t)", ("time",)),
    "v_realized": ("m/s", "realized plant velocity", ("time",)),
    "force": ("N", "force the plant receives (after the actuator limits)", ("step",)),
    "force_requested": ("N", "force the controller asks for", ("step",)),
    "acc_desired": ("m/s^2", "kinematic-block desired acceleration", ("step",)),
    "acc_deformed": ("m/s^2", "deformed acceleration fed to the model", ("step",)),
    "acc_realized": ("m/s^2", "realized plant acceleration", ("step",)),
    "t_horizon": ("s", "start time of each horizon", ("horizon",)),
    "x_plan": ("m", "optimized grid x_1..x_N of each horizon", ("horizon", "grid_point")),
    "u_plan": ("N", "optimizer's u_1..u_(N-2) of each horizon", ("horizon", "control")),
    "grad_norm": ("1", "norm of grad Phi at every iterate", ("horizon", "iteration")),
    "jtj_eigenvalues": ("1", "eigenvalues of J^T J at the final iterate, ascending",
                        ("horizon", "eigen_index")),
    "constraint_residual": ("m", "2-norm of the constraints at the final iterate",
                            ("horizon",)),
    "solver_status": ("1", "solver status code (-1 past a divergence)", ("horizon",)),
    "solver_iterations": ("1", "solver iterations used", ("horizon",)),
    "contraction_predicted": ("1", "certificate: predicted contraction factor per iteration "
                              "(NaN unless solver.certificate)", ("horizon",)),
    "iterations_to_tol": ("1", "certificate: predicted iterations to solver.certificate_tol",
                          ("horizon",)),
    "contraction_observed": ("1", "observed contraction of the gradient norm per iteration",
                             ("horizon",)),
}

#: per-horizon arrays stored as they are at the summary and full levels
HORIZON_SCALARS = ("constraint_residual", "solver_status", "solver_iterations",
                   "contraction_predicted", "iterations_to_tol", "contraction_observed")

#: per-horizon arrays that a file leaves out when every value would be NaN by
#: construction (the certificate arrays of a group without ``solver.certificate``);
#: readers return NaN of the right shape for them
OPTIONAL_ARRAYS = ("contraction_predicted", "iterations_to_tol")

#: integer-valued per-horizon arrays, stored as integers since schema 3: name -> (dtype,
#: the value stored for NaN).  ``solver_status`` keeps -1 (not solved) as -1 and stores
#: a row not yet written (NaN) as -128; ``solver_iterations`` stores "not solved" (NaN)
#: as -1.  Readers give float64 with NaN for that value, as schema 2 stored them
INTEGER_ARRAYS: dict[str, tuple[str, int]] = {
    "solver_status": ("int8", -128),
    "solver_iterations": ("int32", -1),
}

#: the trajectories (sampled at the summary level, optionally float32)
TRAJECTORIES = ("x_nominal", "x_optimized", "x_realized", "v_realized", "force",
                "force_requested", "acc_desired", "acc_deformed", "acc_realized")

#: dimension -> (units, long_name) of its coordinate variable
DIM_META: dict[str, tuple[str, str]] = {
    "scenario": ("", "scenario name"),
    "time": ("s", "time of the trajectory sample"),
    "step": ("s", "start time of the controller step"),
    "horizon": ("1", "horizon number (0 = first)"),
    "grid_point": ("1", "horizon grid point j of x_j (1..N)"),
    "control": ("1", "horizon control index j of u_j (1..N-2)"),
    "iteration": ("1", "solver iterate number (0 = starting point)"),
    "eigen_index": ("1", "eigenvalue index (1 = smallest)"),
    "run": ("1", "run number (0 = the run that created the file)"),
    "coord": ("", "plant coordinate name (d > 1 only)"),
    "input": ("", "plant input name (d > 1 only)"),
}

#: arrays that get a trailing ``coord`` dimension for a plant of d > 1 coordinates
#: (engine.result.COORD_ARRAYS); a d = 1 file has no ``coord`` dimension
COORD_AXIS = ("x_nominal", "x_optimized", "x_realized", "v_realized", "acc_desired",
              "acc_deformed", "acc_realized", "x_plan")
#: arrays that get a trailing ``input`` dimension for d > 1 (engine.result.INPUT_ARRAYS)
INPUT_AXIS = ("force", "force_requested", "u_plan")
#: metrics with a per-coordinate copy for d > 1 (engine.result.COORD_METRICS), stored in
#: /scenarios/metrics as ``<metric>_per_coord`` of dimensions (scenario, coord)
COORD_METRICS = ("rms_realized_nominal", "rms_optimized_nominal", "rms_realized_optimized",
                 "max_abs_realized_nominal", "max_abs_optimized_nominal",
                 "max_abs_realized_optimized")
#: metrics with a per-input copy (engine.result.INPUT_METRICS): ``<metric>_per_input``,
#: dimensions (scenario, input)
INPUT_METRICS = ("max_abs_force", "rms_force")


def per_coord_metric(metric: str) -> tuple[str, str]:
    """(stored variable name, its second dimension) of the per-coordinate copies of
    ``metric`` (one of COORD_METRICS or INPUT_METRICS)."""
    return (f"{metric}_per_coord", "coord") if metric in COORD_METRICS else \
        (f"{metric}_per_input", "input")


def var_dims(name: str, dims: tuple[str, ...], d: int) -> tuple[str, ...]:
    """``dims`` of array ``name`` (ARRAY_META) for a plant of ``d`` coordinates: a
    trailing ``coord``/``input`` dimension for d > 1, unchanged for d = 1."""
    if d > 1 and name in COORD_AXIS:
        return (*dims, "coord")
    if d > 1 and name in INPUT_AXIS:
        return (*dims, "input")
    return dims

#: the lowest level at which each result array (or its reduction) is stored
LEVEL_OF_ARRAY: dict[str, str] = {
    **{name: "summary" for name in ("t", "t_horizon", *HORIZON_SCALARS, *TRAJECTORIES)},
    **{name: "full" for name in ("x_plan", "u_plan", "grad_norm", "jtj_eigenvalues")},
}


def plant_units(unit: str, units: dict[str, str] | None) -> str:
    """``unit`` written for the Duffing plant (position in m, force in N) in the units of
    the study's plant: ``units`` is its {"x": ..., "u": ...} (None: unchanged)."""
    if not units:
        return unit
    x, u = units.get("x", "m"), units.get("u", "N")
    return {"m": x, "m/s": f"{x}/s", "m/s^2": f"{x}/s^2", "N": u}.get(unit, unit)


def cf_units(unit: str) -> str:
    """CF spelling of a unit: dimensionless is "1"; a unit that depends on the term a
    field acts in ("m or N": cost.w softens sgn(e) in both the tracking and the effort
    term) is the first one, the tracking term's (see :func:`cf_unit_comment`)."""
    unit = unit.split(" or ")[0].strip() if unit else unit
    return unit if unit and unit not in ("-", "–") else "1"


#: CF units of the time coordinates (``time``, ``step``, ``t_horizon``): seconds from the
#: start of the scenario.  CF wants a reference date for a variable of standard_name
#: "time"; a scenario has none, so its start is written as the epoch (xarray decodes the
#: coordinates to datetime64 from 1970-01-01 unless ``decode_times=False``)
TIME_UNITS = "s since 1970-01-01 00:00:00"
#: the calendar attribute written with TIME_UNITS
TIME_CALENDAR = "proleptic_gregorian"


def reader_units(units: str) -> str:
    """The units fptmpc's readers report for a stored ``units`` attribute: a time
    coordinate's :data:`TIME_UNITS` as plain seconds ("s"), as schema 2 stored it."""
    return "s" if units.startswith("s since ") else units


def cf_unit_comment(unit: str | None) -> str:
    """The CF ``comment`` that says which unit :func:`cf_units` chose ("" if none)."""
    if not unit or " or " not in unit:
        return ""
    return (f"in {unit.split(' or ')[0].strip()} in the tracking term; the same value "
            f"acts in {' or '.join(p.strip() for p in unit.split(' or ')[1:])} in the "
            f"effort term")


def to_stored(spec: VarSpec, values: Any) -> np.ndarray:
    """``values`` (float) in the stored dtype of ``spec``: integer arrays
    (:data:`INTEGER_ARRAYS`) with NaN as their NaN value, others as ``spec.dtype``."""
    dtype = np.dtype(spec.dtype)
    if dtype.kind == "i" and spec.name in INTEGER_ARRAYS:
        a = np.asarray(values, dtype=np.float64)
        return np.ascontiguousarray(np.where(np.isfinite(a), a, INTEGER_ARRAYS[spec.name][1]),
                                    dtype=dtype)
    return np.ascontiguousarray(values, dtype=dtype)


def from_stored(name: str, values: Any) -> np.ndarray:
    """Stored values of array ``name`` as the readers return them: integer arrays as
    float64 with NaN for their NaN value (schema 2 stored them as float64)."""
    a = np.asarray(values)
    if a.dtype.kind in "iu" and name in INTEGER_ARRAYS:
        out = a.astype(np.float64)
        out[a == INTEGER_ARRAYS[name][1]] = np.nan
        return out
    return a


def absent_optional(name: str, horizons: int) -> np.ndarray:
    """What a reader returns for an optional array a group leaves out (one row)."""
    if name not in OPTIONAL_ARRAYS:
        raise KeyError(name)
    return np.full(horizons, np.nan)


def encode_text(values: Any, width: int) -> np.ndarray:
    """UTF-8 text as a netCDF char array: (n, width) of one-byte chars (numpy dtype
    "c"), each value clipped to ``width`` bytes and NUL-padded."""
    raw = np.array([str(v).encode()[:width] for v in values], dtype=f"S{max(width, 1)}")
    return raw.view("S1").reshape(len(raw), max(width, 1))


def decode_text(values: np.ndarray) -> Any:
    """Text from a char array (..., width) of one-byte chars (trailing NULs dropped): a
    str for one row, else an object array of str; other arrays (fixed or variable length
    strings) are decoded element by element."""
    a = np.asarray(values)
    if a.dtype == np.dtype("S1") and a.ndim >= 1:
        width = a.shape[-1]
        flat = np.ascontiguousarray(a).view(f"S{width}") if width else \
            np.zeros(a.shape[:-1] + (1,), "S1")
        flat = flat.reshape(a.shape[:-1])
        if flat.ndim == 0:
            return flat.item().decode(errors="replace")
        return decode_many(flat.ravel()).reshape(flat.shape)
    if a.ndim == 0:
        v = a.item()
        return v.decode(errors="replace") if isinstance(v, bytes) else str(v)
    return decode_many(a.ravel()).reshape(a.shape)


def decode_many(values: Any) -> np.ndarray:
    """A 1-D object array of str from bytes (UTF-8, errors replaced; trailing NULs
    dropped) or other values (``str``).  Each distinct value is decoded once, found by a
    sort in C: table columns repeat a few values, and 100,000 Python decodes per column
    were most of the time a large file's table took."""
    a = np.asarray(values)
    if a.dtype.kind == "O" and a.size:
        try:  # bytes as they are, ASCII str and numbers as their text
            a = a.astype("S")
        except (ValueError, TypeError, UnicodeEncodeError):
            pass
    if a.dtype.kind == "S" and a.size:
        a = a.ravel()
        out = np.full(a.size, "", dtype=object)
        filled = np.flatnonzero(a != b"")  # e.g. the reasons of ok rows: no sort for them
        if filled.size:
            uniq, inverse = np.unique(a[filled], return_inverse=True)
            decoded = np.empty(len(uniq), dtype=object)
            decoded[:] = [v.decode(errors="replace") for v in uniq]
            out[filled] = decoded[inverse.ravel()]
        return out
    out = np.empty(a.size, dtype=object)
    out[:] = [v.decode(errors="replace") if isinstance(v, bytes) else str(v)
              for v in a.ravel()]
    return out


@dataclass(frozen=True)
class VarSpec:
    """One stored variable of an /arrays group.

    ``source`` is the engine.result array it comes from and ``reduce`` how:
    "all" (as is), "sample" (every k-th entry along its time axis), "last" (last
    finite entry per horizon), "min"/"max" (per horizon).  ``per_row`` is False for
    variables stored once per group (no scenario dimension).
    """

    name: str
    dims: tuple[str, ...]
    units: str
    long_name: str
    dtype: str
    source: str
    reduce: str = "all"
    per_row: bool = True


@dataclass(frozen=True)
class GroupDims:
    """Dimension sizes of one array group and the sampling step k of its trajectories."""

    time: int
    step: int
    horizon: int
    grid_point: int
    control: int
    iteration: int
    eigen_index: int
    k: int
    #: number of plant coordinates / inputs for d > 1 (0: a d = 1 group, no such dimension)
    coord: int = 0
    input: int = 0

    @property
    def d(self) -> int:
        """Number of plant coordinates (1 for a group without a ``coord`` dimension)."""
        return self.coord or 1

    def size(self, dim: str) -> int:
        return int(getattr(self, dim))


def decimation(dt: float, trajectory_step: float | None, dt_h: float) -> int:
    """Samples kept at the summary level: every k-th controller step, k = round(step/dt)
    (at least 1) with step = ``trajectory_step`` or, if None, the horizon step dt_h."""
    step = dt_h if trajectory_step is None else float(trajectory_step)
    return max(1, int(round(step / dt)))


def group_dims(shapes: dict[str, tuple[int, ...]], level: str, k: int) -> GroupDims:
    """Dimension sizes from engine.result.result_shapes(cfg) at ``level`` (sampling k)."""
    S1 = shapes["t"][0]
    S = shapes["force"][0]
    H, N = shapes["x_plan"][:2]
    if level == "summary":
        S1, S = -(-S1 // k), -(-S // k)
    xr, force = shapes["x_realized"], shapes["force"]
    return GroupDims(time=S1, step=S, horizon=H, grid_point=N, control=shapes["u_plan"][1],
                     iteration=shapes["grad_norm"][1], eigen_index=shapes["jtj_eigenvalues"][1],
                     k=k if level == "summary" else 1,
                     coord=xr[1] if len(xr) > 1 else 0, input=force[1] if len(force) > 1 else 0)


def _traj_dtype(float32: bool) -> str:
    return "float32" if float32 else "float64"


def row_variables(level: str, float32: bool = False, nominal_per_row: bool = False,
                  d: int = 1) -> list[VarSpec]:
    """Variables stored per scenario row in an /arrays group at ``level`` (empty for
    "metrics").  ``nominal_per_row``: the group's scenarios differ in their nominal, so
    x_nominal is stored per row instead of once per group.  ``d``: the plant's number of
    coordinates (d > 1: a trailing ``coord``/``input`` dimension, see :func:`var_dims`)."""
    if level == "metrics":
        return []
    out: list[VarSpec] = []
    traj = _traj_dtype(float32)
    for name in TRAJECTORIES:
        if name == "x_nominal" and not nominal_per_row:
            continue
        units, long_name, dims = ARRAY_META[name]
        dims = var_dims(name, dims, d)
        if level == "summary":
            out.append(VarSpec(name, dims, units, f"{long_name}, sampled", traj, name, "sample"))
        else:
            out.append(VarSpec(name, dims, units, long_name, traj, name))
    if level == "full":
        for name in ("x_plan", "u_plan", "grad_norm", "jtj_eigenvalues", *HORIZON_SCALARS):
            units, long_name, dims = ARRAY_META[name]
            out.append(VarSpec(name, var_dims(name, dims, d), units, long_name,
                               _stored_dtype(name), name))
        return out
    out += [
        VarSpec("final_grad_norm", ("horizon",), "1",
                "norm of grad Phi at the final iterate of each horizon", "float64",
                "grad_norm", "last"),
        VarSpec("jtj_eigenvalue_min", ("horizon",), "1",
                "smallest eigenvalue of J^T J at the final iterate", "float64",
                "jtj_eigenvalues", "min"),
        VarSpec("jtj_eigenvalue_max", ("horizon",), "1",
                "largest eigenvalue of J^T J at the final iterate", "float64",
                "jtj_eigenvalues", "max"),
    ]
    for name in HORIZON_SCALARS:
        units, long_name, dims = ARRAY_META[name]
        out.append(VarSpec(name, dims, units, long_name, _stored_dtype(name), name))
    return out


def _stored_dtype(name: str) -> str:
    return INTEGER_ARRAYS[name][0] if name in INTEGER_ARRAYS else "float64"


def group_variables(level: str, float32: bool = False, nominal_per_row: bool = False,
                    d: int = 1) -> list[VarSpec]:
    """Variables stored once per /arrays group (no scenario dimension); ``d`` as for
    :func:`row_variables`."""
    if level == "metrics":
        return []
    out = [VarSpec("t_horizon", ("horizon",), *ARRAY_META["t_horizon"][:2], "float64",
                   "t_horizon", per_row=False)]
    if not nominal_per_row:
        units, long_name, dims = ARRAY_META["x_nominal"]
        out.append(VarSpec("x_nominal", var_dims("x_nominal", dims, d), units,
                           f"{long_name}, equal for every scenario of the group"
                           + (", sampled" if level == "summary" else ""),
                           _traj_dtype(float32), "x_nominal",
                           "sample" if level == "summary" else "all", per_row=False))
    return out


def coordinate_values(dims: GroupDims, dt: float) -> dict[str, np.ndarray]:
    """Values of the coordinate variables of an /arrays group (scenario excluded):
    time and step in seconds, the index dimensions as integers."""
    k = dims.k
    return {
        "time": np.arange(dims.time, dtype=np.float64) * k * dt,  # = t[::k] exactly
        "step": np.arange(dims.step, dtype=np.float64) * k * dt,
        "horizon": np.arange(dims.horizon, dtype=np.int32),
        "grid_point": np.arange(1, dims.grid_point + 1, dtype=np.int32),
        "control": np.arange(1, dims.control + 1, dtype=np.int32),
        "iteration": np.arange(dims.iteration, dtype=np.int32),
        "eigen_index": np.arange(1, dims.eigen_index + 1, dtype=np.int32),
    }


def var_shape(spec: VarSpec, dims: GroupDims) -> tuple[int, ...]:
    """Shape of one row (per-row variables) or of the group variable."""
    return tuple(dims.size(d) for d in spec.dims)


def var_bytes(spec: VarSpec, dims: GroupDims) -> int:
    """Bytes of one row of ``spec`` before compression."""
    return int(np.dtype(spec.dtype).itemsize * math.prod(var_shape(spec, dims)))


def reduce_array(spec: VarSpec, value: Any, k: int) -> np.ndarray:
    """The stored form of result array ``value`` for ``spec`` (sampling step ``k``)."""
    a = np.asarray(value, dtype=np.float64)
    if spec.reduce == "all":
        return a
    if spec.reduce == "sample":
        return a[::k]
    if a.ndim != 2:
        raise ValueError(f"{spec.source}: expected (horizons, n), got shape {a.shape}")
    finite = np.isfinite(a)
    if spec.reduce == "last":
        any_f = finite.any(axis=1)
        last = a.shape[1] - 1 - np.argmax(finite[:, ::-1], axis=1) if a.shape[1] else \
            np.zeros(a.shape[0], int)
        out = a[np.arange(a.shape[0]), last] if a.shape[1] else np.full(a.shape[0], np.nan)
        return np.where(any_f, out, np.nan)
    with np.errstate(all="ignore"):
        masked = np.where(finite, a, np.inf if spec.reduce == "min" else -np.inf)
        out = masked.min(axis=1) if spec.reduce == "min" else masked.max(axis=1)
    return np.where(finite.any(axis=1), out, np.nan)


def reduce_result(res: Any, cfg: Any, options: Any) -> Any:
    """``res`` (a ScenarioResult of config ``cfg``) reduced to what a file at
    ``options`` (StoreOptions) keeps, so a Dask worker sends only that to the client: the
    per-row variables by their stored names (x_nominal included; the store decides
    whether its group shares it), ``t`` sampled and ``t_horizon`` for the group checks,
    ``stored_as`` = (level, k).  The full level, and results whose arrays do not have
    the config's shapes (failed runs), come back unchanged: the store handles them."""
    from fptmpc.engine.result import ScenarioResult, result_shapes

    if options is None or options.level == "full":
        return res
    if options.level == "metrics":
        return ScenarioResult(res.status, res.reason, res.diverged_step, {},
                              dict(res.metrics), stored_as=("metrics", 1))
    shapes = result_shapes(cfg)
    if any(np.shape(res.arrays.get(n)) != s for n, s in shapes.items()):
        return res
    k = decimation(cfg.dt, options.trajectory_step, cfg.dt_h)
    arrays = {spec.name: to_stored(spec, reduce_array(spec, res.arrays[spec.source], k))
              for spec in row_variables(options.level, options.float32, nominal_per_row=True,
                                        d=int(getattr(cfg, "d", 1)))}
    arrays["t"] = np.asarray(res.arrays["t"], dtype=np.float64)[::k].copy()
    arrays["t_horizon"] = np.asarray(res.arrays["t_horizon"], dtype=np.float64).copy()
    return ScenarioResult(res.status, res.reason, res.diverged_step, arrays, dict(res.metrics),
                          stored_as=(options.level, k))


def reduce_block(spec: VarSpec, block: np.ndarray, k: int) -> np.ndarray:
    """:func:`reduce_array` of every row of ``block`` (rows, *source shape) at once,
    as a contiguous array of ``spec.dtype``."""
    if spec.reduce == "all":
        out = block
    elif spec.reduce == "sample":
        out = block[:, ::k]
    else:
        finite = np.isfinite(block)
        any_f = finite.any(axis=2)
        if spec.reduce == "last":
            n = block.shape[2]
            last = n - 1 - np.argmax(finite[:, :, ::-1], axis=2)
            out = np.take_along_axis(block, last[..., None], axis=2)[..., 0]
        else:
            with np.errstate(all="ignore"):
                fill = np.inf if spec.reduce == "min" else -np.inf
                masked = np.where(finite, block, fill)
                out = masked.min(axis=2) if spec.reduce == "min" else masked.max(axis=2)
        out = np.where(any_f, out, np.nan)
    return to_stored(spec, out)
