"""Creating the objects of a study file from plain data (no engine objects).

Used by the writer (fptmpc/store/writer.py) when it creates a file and by the schema 1
upgrade (fptmpc/store/upgrade.py).  Every variable gets CF ``units`` (numeric ones)
and ``long_name``, and its dimensions as HDF5 dimension scales, which netCDF-4 reads as
named dimensions with coordinate variables.

Text columns of the scenario table and the run record are netCDF char arrays: one-byte
chars (numpy dtype "c") of shape (rows, width) with a string-length dimension ``strlen<width>`` (a
dimension without a coordinate variable) and ``_Encoding = "utf-8"``, the string
convention every netCDF reader knows.  They are fixed-size, so the columns rewritten
during an SWMR run (``status``, ``reason``, the run record) are written in place, which
SWMR requires; netCDF-C 4.9.0 (Debian 12), which crashes on HDF5 fixed-length string
datasets, reads them.  Coordinate variables (the scenario names, which must be 1-D) and
string parameters are written once, before SWMR starts, as variable-length UTF-8.
Compression is never applied to variable-length strings (netCDF-C cannot read that).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from fptmpc.store.format import (
    COORD_METRICS,
    DIM_META,
    INPUT_METRICS,
    INTEGER_ARRAYS,
    METRIC_META,
    REASON_BYTES,
    STATUS_BYTES,
    TIME_CALENDAR,
    TIME_UNITS,
    GroupDims,
    cf_unit_comment,
    cf_units,
    coordinate_values,
    encode_text,
    group_variables,
    per_coord_metric,
    plant_units,
    row_variables,
    var_shape,
)

__all__ = ["LIBVER", "GZIP", "CHUNK_TARGET", "CHUNK_MAX", "AUTO_COMPRESSED", "VLEN",
           "CONVENTIONS", "Text", "ParamColumn", "RUN_FIELDS", "create_table", "create_group",
           "create_runs", "chunks_for", "is_strlen", "text_column", "PlantAxes",
           "plant_axes"]

#: the root attribute ``Conventions``
CONVENTIONS = "CF-1.8"

#: HDF5 file-format bounds: readable by HDF5 >= 1.10 and still allowing SWMR
LIBVER = ("v110", "v110")
#: the deflate level and shuffle used wherever a dataset is compressed
#: (benchmarks/RESULTS.md, "Store": level 1 with shuffle compresses as well as 4-6 at
#: less cost; without shuffle it is both larger and slower)
GZIP = dict(compression="gzip", compression_opts=1, shuffle=True)
#: target bytes per chunk of a per-scenario array (small rows are grouped up to this)
CHUNK_TARGET = 64 * 1024
#: largest chunk: a row bigger than this is split along its first inner axis
CHUNK_MAX = 4 * 1024 * 1024
#: per-row arrays compressed with compression="auto", per level (None: all); measured in
#: benchmarks/RESULTS.md, "Store".  At the full level (one row per chunk) the
#: integer-valued codes shrink to ~2 %, the dense float64 trajectories only to ~75 % at
#: ~7x the write time, so only the codes are compressed.  At the summary level rows
#: share chunks that the runner's grouped writes fill in several steps; each step
#: rewrites the compressed chunk elsewhere in the file, which cost more space than
#: compression saved (21.5 vs 20.8 kB per scenario), so nothing is compressed
AUTO_COMPRESSED: dict[str, frozenset[str] | None] = {
    "full": frozenset({"solver_status", "solver_iterations", "force_requested"}),
    "summary": frozenset(),
}
VLEN = h5py.string_dtype("utf-8")


@dataclass(frozen=True)
class Text:
    """A text column stored as a char array of ``width`` bytes (UTF-8)."""

    width: int


#: the /runs table: name -> (numpy dtype or Text(width), units, long_name)
RUN_FIELDS: dict[str, tuple[Any, str, str]] = {
    "start": (Text(32), "", "start of the run (ISO 8601, UTC)"),
    "end": (Text(32), "", "end of the run (ISO 8601, UTC); empty while running or if it "
                          "was killed"),
    "mode": (Text(8), "", "fresh (created the file) or resumed"),
    "outcome": (Text(16), "", "running, finished, interrupted, disk-full or failed"),
    "pending_at_start": (np.int64, "1", "scenarios pending when the run started"),
    "completed": (np.int64, "1", "scenarios this run finished and stored"),
    "store_level": (Text(8), "", "store level of the run"),
    "pid": (np.int64, "1", "process id of the writer"),
    "host": (Text(64), "", "host name of the writer"),
    "cpu_count": (np.int32, "1", "CPUs of the writer's host"),
    "command": (Text(256), "", "command line of the writer"),
    "git_commit": (Text(48), "", "git commit of the fptmpc checkout"),
    "git_dirty": (np.int8, "1", "checkout had uncommitted changes: 1 yes, 0 no, -1 unknown"),
    **{f"{k}_version": (Text(32), "", f"{k} version") for k in
       ("fptmpc", "python", "numpy", "scipy", "numba", "h5py", "hdf5", "dask", "distributed")},
}

#: NAME of a netCDF dimension that has no coordinate variable (netCDF-C's own text)
_DIM_ONLY = "This is a netCDF dimension but not a netCDF variable."


def is_strlen(name: str) -> bool:
    """Whether a dataset name is a string-length dimension (``strlen<width>``), which
    readers skip: it holds no data."""
    return name.startswith("strlen") and name[6:].isdigit()


def _strlen(grp: h5py.Group, width: int) -> h5py.Dataset:
    """The group's string-length dimension ``strlen<width>`` (made on first use)."""
    name = f"strlen{width}"
    if name in grp:
        return grp[name]
    ds = grp.create_dataset(name, shape=(width,), dtype="f4")
    ds.make_scale(f"{_DIM_ONLY}{width:10d}")
    return ds


def text_column(grp: h5py.Group, name: str, values: Any, width: int, row_scale: h5py.Dataset,
                row_dim: str, long_name: str, *, chunks: tuple[int, ...] | None,
                compress: bool = False, maxrows: int | None = -1) -> h5py.Dataset:
    """A char-array text column (rows, width) of ``grp``: dimensions ``row_dim`` and
    ``strlen<width>``, ``_Encoding`` utf-8.  ``maxrows`` None: extendible rows."""
    width = max(1, int(width))
    data = encode_text(values, width)
    extra = GZIP if compress and data.shape[0] else {}
    shape = (data.shape[0], width)
    ds = grp.create_dataset(name, shape=shape, dtype="S1", data=data if shape[0] else None,
                            chunks=(*chunks[:1], width) if chunks else None,
                            maxshape=(None, width) if maxrows is None else None, **extra)
    _attach(ds, [row_scale, _strlen(grp, width)], (row_dim, f"strlen{width}"))
    ds.attrs["_Encoding"] = np.bytes_(b"utf-8")
    ds.attrs["long_name"] = long_name
    return ds


@dataclass(frozen=True)
class ParamColumn:
    """One parameter column: dotted path, values (one per scenario), units, meaning."""

    name: str
    values: np.ndarray
    units: str | None
    long_name: str
    is_bool: bool = False


def _attach(ds: h5py.Dataset, scales: Sequence[h5py.Dataset], dims: Sequence[str]) -> None:
    for d, (scale, label) in enumerate(zip(scales, dims, strict=True)):
        ds.dims[d].attach_scale(scale)
        ds.dims[d].label = label


def _describe(ds: h5py.Dataset, units: str | None, long_name: str) -> None:
    """CF ``units`` (numeric variables; a term-dependent unit gets a ``comment`` naming
    the choice) and ``long_name``."""
    if units is not None:
        ds.attrs["units"] = cf_units(units)
        comment = cf_unit_comment(units)
        if comment:
            ds.attrs["comment"] = comment
    ds.attrs["long_name"] = long_name


#: coordinates that are times: CF standard_name "time", and axis "T" for the dimensions
_TIME_COORDS = ("time", "step")


def _time_attrs(ds: h5py.Dataset, axis: bool = True) -> None:
    """CF time: seconds from the scenario's start (format.TIME_UNITS), standard_name and,
    for a dimension's coordinate, axis T."""
    ds.attrs["units"] = TIME_UNITS
    ds.attrs["calendar"] = TIME_CALENDAR
    ds.attrs["standard_name"] = "time"
    if axis:
        ds.attrs["axis"] = "T"


def _scale(grp: h5py.Group, name: str, data: Any, *, text: bool = False) -> h5py.Dataset:
    """A coordinate variable: dataset ``name`` made the dimension scale ``name``."""
    if text:
        ds = grp.create_dataset(name, data=np.array(list(data), dtype=object), dtype=VLEN)
        _describe(ds, None, DIM_META[name][1])
    else:
        ds = grp.create_dataset(name, data=data)
        _describe(ds, DIM_META[name][0], DIM_META[name][1])
        if name in _TIME_COORDS:
            _time_attrs(ds)
    ds.make_scale(name)
    return ds


def chunks_for(n_rows: int, shape: tuple[int, ...], itemsize: int) -> tuple[int, ...] | None:
    """Chunk shape of a (n_rows, *shape) per-row array: rows grouped up to CHUNK_TARGET
    bytes; a row above CHUNK_MAX split along its first inner axis; None (contiguous)
    when any dimension is empty."""
    if n_rows == 0 or not all(shape):
        return None
    row = itemsize * math.prod(shape)
    if row <= CHUNK_TARGET:
        return (max(1, min(n_rows, CHUNK_TARGET // row)), *shape)
    inner = list(shape)
    per = itemsize * math.prod(shape[1:])
    inner[0] = max(1, min(shape[0], CHUNK_MAX // per))
    return (1, *inner)


def _table_chunk(S: int, itemsize: int) -> tuple[int] | None:
    return (int(max(1, min(S, CHUNK_TARGET // max(itemsize, 1)))),) if S else None


def create_table(f: h5py.File, *, names: Sequence[str], ids: Sequence[str],
                 config_jsons: Sequence[str], repeats: Sequence[int], group: np.ndarray,
                 row: np.ndarray, status: Sequence[str], reasons: Sequence[str],
                 params: Sequence[ParamColumn], metric_names: Sequence[str],
                 units: dict[str, str] | None = None,
                 plant: PlantAxes | None = None) -> h5py.Group:
    """Create /scenarios (the table), /scenarios/params and /scenarios/metrics, each
    group with its own ``scenario`` coordinate (the scenario names).  ``units``: the
    plant's {"x", "u"} units the position and force metrics are in (None: m and N).
    ``plant`` (d > 1 only): the coordinate/input names; /scenarios/metrics then also
    holds the per-coordinate metrics ``<metric>_per_coord`` (scenario, coord) and
    ``<metric>_per_input`` (scenario, input)."""
    S = len(names)
    sc = f.create_group("scenarios")
    sc.attrs["long_name"] = "the scenario table: one row per scenario"
    scale = _scale(sc, "scenario", names, text=True)

    def col(grp: h5py.Group, scale_ds: h5py.Dataset, name: str, data: Any, dtype: Any,
            units: str | None, long_name: str, *, fill: Any = None,
            compress: bool = True) -> h5py.Dataset:
        itemsize = 8 if dtype is VLEN else np.dtype(dtype).itemsize
        extra = GZIP if compress and dtype is not VLEN and S else {}
        ds = grp.create_dataset(name, data=data, dtype=dtype, chunks=_table_chunk(S, itemsize),
                                fillvalue=fill, **extra)
        _attach(ds, [scale_ds], ("scenario",))
        _describe(ds, units, long_name)
        return ds

    def text(name: str, values: Sequence[str], width: int, long_name: str, *,
             compress: bool = True) -> None:
        text_column(sc, name, values, width, scale, "scenario", long_name,
                    chunks=_table_chunk(S, max(1, width)), compress=compress)

    def widest(values: Sequence[str]) -> int:
        return max([1] + [len(v.encode()) for v in values])

    text("name", names, widest(names), "scenario name")
    text("id", ids, widest(ids), "16-hex content hash of the scenario's config (and repeat)")
    text("config_json", config_jsons, widest(config_jsons),
         "complete scenario configuration, flat JSON")
    text("status", status, STATUS_BYTES,
         "pending, ok, diverged or failed (written last for each row)", compress=False)
    text("reason", reasons, REASON_BYTES, "why the scenario diverged or failed (empty when "
         "ok)", compress=False)
    col(sc, scale, "repeat", np.asarray(repeats, np.int64), np.int64, "1",
        "repeat index of the scenario")
    col(sc, scale, "diverged_step", np.full(S, -1, np.int64), np.int64, "1",
        "controller step at which the run diverged, -1 otherwise", fill=-1, compress=False)
    col(sc, scale, "wall_time_s", np.full(S, np.nan), np.float64, "s",
        "wall time of the scenario on its worker", fill=np.nan, compress=False)
    col(sc, scale, "group", np.asarray(group, np.int64), np.int64, "1",
        "array group /arrays/g<group> of the scenario, -1 if none")
    col(sc, scale, "row", np.asarray(row, np.int64), np.int64, "1",
        "row of the scenario in its array group, -1 if none")

    pgrp = sc.create_group("params")
    pgrp.attrs["long_name"] = "scenario parameters by dotted config path"
    pscale = _scale(pgrp, "scenario", names, text=True)
    for p in params:
        dtype = VLEN if p.values.dtype == object else p.values.dtype
        ds = col(pgrp, pscale, p.name, p.values, dtype, None if dtype is VLEN else p.units,
                 p.long_name)
        if p.is_bool:
            ds.attrs["flag_values"] = np.array([0, 1], np.int8)
            ds.attrs["flag_meanings"] = "false true"
    mgrp = sc.create_group("metrics")
    mgrp.attrs["long_name"] = "summary metrics of each scenario (NaN until finished)"
    mscale = _scale(mgrp, "scenario", names, text=True)
    for m in metric_names:
        unit, long_name = METRIC_META.get(m, ("1", m))
        col(mgrp, mscale, m, np.full(S, np.nan), np.float64, plant_units(unit, units),
            long_name, fill=np.nan, compress=False)
    if plant is not None and plant.d > 1:
        axes = plant_axes(mgrp, plant)
        for m in (*COORD_METRICS, *INPUT_METRICS):
            name, dim = per_coord_metric(m)
            unit, long_name = METRIC_META[m]
            n = len(plant.coords if dim == "coord" else plant.inputs)
            ds = mgrp.create_dataset(name, shape=(S, n), dtype=np.float64, fillvalue=np.nan,
                                     chunks=(max(1, min(S, 4096)), n) if S else None)
            _attach(ds, [mscale, axes[dim]], ("scenario", dim))
            _describe(ds, plant_units(unit, units), f"{long_name}, per {dim}")
    return sc


@dataclass(frozen=True)
class PlantAxes:
    """Names and units of a d > 1 plant's coordinates and inputs (the ``coord`` and
    ``input`` dimensions of a study file)."""

    coords: tuple[str, ...]
    inputs: tuple[str, ...]
    coord_units: tuple[str, ...]
    input_units: tuple[str, ...]

    @property
    def d(self) -> int:
        return len(self.coords)


def plant_axes(grp: h5py.Group, plant: PlantAxes) -> dict[str, h5py.Dataset]:
    """The ``coord`` and ``input`` coordinate variables of ``grp`` (the names, strings),
    each with a ``units`` text variable along it (``coord_units``, ``input_units``: the
    plant's unit of each coordinate / input; a variable's own ``units`` attribute cannot
    vary along a dimension)."""
    out = {}
    for dim, names, units in (("coord", plant.coords, plant.coord_units),
                              ("input", plant.inputs, plant.input_units)):
        scale = _scale(grp, dim, names, text=True)
        ds = grp.create_dataset(f"{dim}_units", data=np.array(list(units), dtype=object),
                                dtype=VLEN)
        _attach(ds, [scale], (dim,))
        ds.attrs["long_name"] = f"unit of each plant {dim} (udunits spelling)"
        out[dim] = scale
    return out


def create_group(arrays: h5py.Group, g: int, *, names: Sequence[str], indices: Sequence[int],
                 dims: GroupDims, dt: float, t_horizon: np.ndarray, level: str,
                 float32: bool, nominal_per_row: bool, compression: str,
                 units: dict[str, str] | None = None,
                 omit: Collection[str] = (), plant: PlantAxes | None = None) -> h5py.Group:
    """Create /arrays/g<g>: coordinates, ``scenario_index``, the group-level variables
    (``t_horizon`` filled in, a shared ``x_nominal`` NaN until the first result) and the
    per-row variables at ``level`` (NaN until written; integer arrays their NaN value),
    in the plant's ``units`` ({"x", "u"}; None: m and N).  ``omit``: optional arrays
    (format.OPTIONAL_ARRAYS) left out because they are NaN by construction.  ``plant``
    (d > 1 only): the coordinate/input names and units of the ``coord``/``input``
    dimensions (:func:`plant_axes`)."""
    n_g = len(names)
    d = plant.d if plant is not None else 1
    rows = [v for v in row_variables(level, float32, nominal_per_row, d) if v.name not in omit]
    shared = group_variables(level, float32, nominal_per_row, d)
    grp = arrays.create_group(f"g{g}")
    grp.attrs.update(n_rows=n_g, level=level, k=dims.k, dt=float(dt),
                     trajectory_step=float(dims.k * dt), float32=int(float32),
                     nominal_per_row=int(nominal_per_row))
    grp.attrs["long_name"] = (f"result arrays of {n_g} scenarios with equal shapes and time "
                              f"grids" + (f", trajectories sampled every {dims.k * dt:g} s"
                                          if level == "summary" else ""))
    used = {d for v in rows + shared for d in v.dims}
    coords = coordinate_values(dims, float(dt))
    scales = {"scenario": _scale(grp, "scenario", names, text=True)}
    for d in ("time", "step", "horizon", "grid_point", "control", "iteration", "eigen_index"):
        if d in used:
            scales[d] = _scale(grp, d, coords[d])
    if plant is not None and "coord" in used:
        scales.update(plant_axes(grp, plant))
    idx = grp.create_dataset("scenario_index", data=np.asarray(indices, dtype=np.int64))
    _attach(idx, [scales["scenario"]], ("scenario",))
    _describe(idx, "1", "row of the scenario in /scenarios")
    for spec in shared:
        data = np.asarray(t_horizon, np.float64) if spec.name == "t_horizon" else None
        ds = grp.create_dataset(spec.name, shape=var_shape(spec, dims), dtype=spec.dtype,
                                fillvalue=np.nan, data=data)
        _attach(ds, [scales[d] for d in spec.dims], spec.dims)
        _describe(ds, plant_units(spec.units, units), spec.long_name)
        if spec.name == "t_horizon":
            _time_attrs(ds, axis=False)  # an auxiliary coordinate: no axis
    chosen = AUTO_COMPRESSED.get(level)
    for spec in rows:
        shape = var_shape(spec, dims)
        chunks = chunks_for(n_g, shape, np.dtype(spec.dtype).itemsize)
        compress = chunks is not None and (
            compression == "gzip" or (compression == "auto" and (chosen is None
                                                                 or spec.name in chosen)))
        integer = np.dtype(spec.dtype).kind == "i"
        fill = INTEGER_ARRAYS[spec.name][1] if integer else np.nan
        ds = grp.create_dataset(spec.name, shape=(n_g, *shape), dtype=spec.dtype,
                                chunks=chunks, fillvalue=fill, **(GZIP if compress else {}))
        _attach(ds, [scales[d] for d in ("scenario", *spec.dims)], ("scenario", *spec.dims))
        _describe(ds, plant_units(spec.units, units), spec.long_name)
        if integer:  # netCDF's missing value: what NaN was in a float array
            ds.attrs.create("_FillValue", fill, dtype=ds.dtype)
        if "horizon" in spec.dims:
            ds.attrs["coordinates"] = "t_horizon"
    return grp


def create_runs(f: h5py.File) -> h5py.Group:
    """Create the empty, extendible /runs table (dimension ``run``)."""
    runs = f.create_group("runs")
    runs.attrs["long_name"] = "every fptmpc run that wrote to this file"
    scale = runs.create_dataset("run", shape=(0,), maxshape=(None,), dtype=np.int32,
                                chunks=(16,))
    _describe(scale, DIM_META["run"][0], DIM_META["run"][1])
    scale.make_scale("run")
    for name, (dtype, units, long_name) in RUN_FIELDS.items():
        if isinstance(dtype, Text):
            text_column(runs, name, [], dtype.width, scale, "run", long_name, chunks=(16,),
                        maxrows=None)
            continue
        ds = runs.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(16,))
        _attach(ds, [scale], ("run",))
        _describe(ds, units or None, long_name)
    return runs
