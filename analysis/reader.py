"""Lazy reading of fptmpc study files (HDF5 schema 1 and 2: docs/hdf5-schema.md).

A :class:`Study` opens the file (validated first, never hanging on a damaged file) and
reads nothing but the root attributes.  The scenario table (``/scenarios``: names,
status, parameters, metrics) is read column by column on first use; a
:class:`Scenario`'s arrays are read only when accessed, so plotting one scenario of a
10,000-scenario file touches only that scenario's chunks.  Nothing here imports numba
or the engine.

>>> with open_study("data/paper.h5") as study:
...     df = study.to_dataframe()          # one row per scenario (pandas)
...     ds = study.to_xarray()             # the same table, labelled by scenario
...     scn = study.scenario("fast-loose-sharp")
...     scn["x_realized"]                  # (S+1,) float64 [m], read now
...     study.select({"cost.A_x": 0.05})   # scenarios by parameter values
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator, Mapping
from typing import Any, BinaryIO

import h5py
import numpy as np

from fptmpc.store.format import (
    ARRAY_META,
    COORD_METRICS,
    INPUT_METRICS,
    INTEGER_ARRAYS,
    LEVEL_OF_ARRAY,
    LEVELS,
    METRIC_META,
    OPTIONAL_ARRAYS,
    READABLE_VERSIONS,
    SCHEMA,
    SCHEMA_VERSION,
    STATUSES,
    absent_optional,
    cf_units,
    from_stored,
    per_coord_metric,
    plant_units,
    reader_units,
)
from fptmpc.store.health import DamagedFile
from fptmpc.store.layout import is_strlen
from fptmpc.store.read import file_level, open_reader, schema_version, table_problem, text

__all__ = ["Study", "Scenario", "open_study", "LevelError", "SCHEMA", "SCHEMA_VERSION",
           "v1_param_name", "read_parquet"]

#: per-row columns of /scenarios besides params/ and metrics/
_ROW_FIELDS = ("id", "name", "status", "reason", "repeat", "diverged_step", "wall_time_s",
               "group", "row")
#: datasets of an /arrays/g{g} group that are bookkeeping or coordinates, not results
_GROUP_META = ("scenario_index", "scenario", "time", "step", "horizon", "grid_point",
               "control", "iteration", "eigen_index", "coord", "input", "coord_units",
               "input_units")
#: d > 1: the coordinate variables along ``coord``/``input`` and their unit variables
_AXIS_META = ("coord", "input", "coord_units", "input_units")
#: schema 1 plant parameters were <role>.<name>; schema 2 (and the config) <role>.params.<name>
_V1_PLANT_PARAMS = ("m", "k", "l", "b", "mu")
#: schema 1 dimension labels -> schema 2 dimension names
_V1_DIMS = {"iterate": "iteration", "eigenvalue": "eigen_index"}


class LevelError(KeyError):
    """An array the file's store level does not keep (the message says which level does)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def v1_param_name(name: str) -> str:
    """Schema 1 parameter name -> current one (``exact.m`` -> ``exact.params.m``)."""
    parts = name.split(".")
    if len(parts) == 2 and parts[0] in ("exact", "approximate", "generator") and \
            parts[1] in _V1_PLANT_PARAMS:
        return f"{parts[0]}.params.{parts[1]}"
    return name


def _read_column(ds: h5py.Dataset, index: Any = ()) -> Any:
    """Read ``ds[index]``, decoding strings (char arrays too) to ``str`` and flag
    booleans to bool."""
    if h5py.check_string_dtype(ds.dtype) is not None or ds.dtype == np.dtype("S1"):
        return text(ds, index)
    values = ds[index]
    if _is_flag_bool(ds):
        return np.asarray(values).astype(bool) if np.ndim(values) else bool(values)
    return values


def _is_flag_bool(ds: h5py.Dataset) -> bool:
    meaning = ds.attrs.get("flag_meanings")
    return meaning is not None and _attr_str(meaning) == "false true"


def _scalar(value: Any) -> Any:
    """numpy scalar -> plain Python value (str stays str)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _attr_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode()
    return str(value)


class Study:
    """An open study file.

    ``source`` is a path or a binary file-like object (``h5py``'s fileobj
    driver).  Use as a context manager or call :meth:`close`.
    """

    def __init__(self, source: str | os.PathLike | BinaryIO):
        self.path = os.fspath(source) if isinstance(source, (str, os.PathLike)) else None
        self._file = self._open(source)
        try:
            self._check()
        except BaseException:
            self._file.close()
            raise
        self.version = schema_version(self._file, self.path or "file object")
        self.level = file_level(self._file)
        self._columns: dict[str, np.ndarray] = {}
        self._per_coord_cache: dict[str, tuple[str, int]] | None = None
        self._table_checked = False
        self._name_index: dict[str, int] | None = None
        self._id_index: dict[str, int] | None = None
        self._param_paths: dict[str, str] | None = None

    @staticmethod
    def _open(source: Any) -> h5py.File:
        if isinstance(source, (str, os.PathLike)):
            if not os.path.exists(source):
                raise ValueError(f"{os.fspath(source)}: no such study file")
            return open_reader(source, study_only=False)
        try:
            return h5py.File(source, "r")
        except OSError as exc:
            raise ValueError(f"{source}: cannot open as HDF5 ({exc})") from exc

    def _check(self) -> None:
        attrs = self._file.attrs
        where = self.path or "file object"
        schema = _attr_str(attrs.get("schema", ""))
        if schema != SCHEMA:
            raise ValueError(f"{where}: not an fptmpc study file (root attribute "
                             f"schema={schema!r}, expected {SCHEMA!r})")
        version = schema_version(self._file, where)
        if version not in READABLE_VERSIONS:
            raise ValueError(f"{where}: schema_version={version}, this reader handles "
                             f"{', '.join(map(str, READABLE_VERSIONS))}; use the fptmpc "
                             f"version that wrote the file")
        if "scenarios" not in self._file:
            raise ValueError(f"{where}: missing group /scenarios")

    # ------------------------------------------------------------------ file-level info
    def close(self) -> None:
        """Close the file (scenario objects become unusable)."""
        self._file.close()

    def __enter__(self) -> Study:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def file(self) -> h5py.File:
        """The underlying h5py file (read-only)."""
        return self._file

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes (provenance: versions, created, study_text, …)."""
        return {k: _scalar(v) for k, v in self._file.attrs.items()}

    @property
    def name(self) -> str:
        return _attr_str(self._file.attrs.get("study_name", ""))

    @property
    def axes(self) -> list[str]:
        """Dotted config paths varied by the study grid (root attribute ``axes``)."""
        raw = self._file.attrs.get("axes", "[]")
        return [v1_param_name(a) for a in json.loads(_attr_str(raw))]

    @property
    def runs(self) -> list[dict[str, Any]]:
        """The run history: one dict per ``fptmpc run`` that wrote to the file (start,
        end, mode fresh/resumed, outcome, pending_at_start, completed, versions, host…);
        empty for schema 1 files."""
        if "runs" not in self._file:
            return []
        grp = self._file["runs"]
        cols = {k: _read_column(ds) for k, ds in grp.items()
                if isinstance(ds, h5py.Dataset) and k != "run" and not is_strlen(k)}
        n = grp["run"].shape[0]
        return [{k: _scalar(v[i]) for k, v in cols.items()} for i in range(n)]

    def __len__(self) -> int:
        return int(self._file["scenarios/name"].shape[0])

    def _params(self) -> dict[str, str]:
        """Current dotted name -> dataset path below /scenarios/params."""
        if self._param_paths is None:
            out: dict[str, str] = {}
            grp = self._file["scenarios/params"]

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Dataset) and name != "scenario":
                    out[v1_param_name(name.replace("/", "."))] = name

            grp.visititems(visit)
            self._param_paths = out
        return self._param_paths

    @property
    def param_names(self) -> list[str]:
        """Dotted paths of the parameter columns (sorted; schema 1 plant parameters
        under their current names, ``exact.params.m``)."""
        return sorted(self._params())

    @property
    def metric_names(self) -> list[str]:
        """Metric names stored under /scenarios/metrics, in engine.result.METRIC_NAMES
        order (unknown ones last, sorted)."""
        mgrp = self._file["scenarios/metrics"]
        names = [m for m in mgrp.keys() if m != "scenario" and m not in _AXIS_META
                 and m not in self._per_coord_stored()]
        rank = {m: i for i, m in enumerate(METRIC_META)}
        return sorted(names, key=lambda m: (rank.get(m, len(rank)), m)) + \
            list(self._per_coord_columns())

    @property
    def coords(self) -> list[str]:
        """The plant's coordinate names of a d > 1 study (the ``coord`` dimension),
        ``[]`` for a d = 1 study (its files have no such dimension)."""
        mgrp = self._file["scenarios/metrics"]
        if "coord" in mgrp:
            return [_label(v) for v in mgrp["coord"][:]]
        for grp in self._file.get("arrays", {}).values():
            if "coord" in grp:
                return [_label(v) for v in grp["coord"][:]]
        return []

    def _per_coord_stored(self) -> dict[str, tuple[str, str]]:
        """d > 1: stored per-coordinate metric variable -> (metric, its dimension)."""
        mgrp = self._file["scenarios/metrics"]
        out = {}
        for m in (*COORD_METRICS, *INPUT_METRICS):
            name, dim = per_coord_metric(m)
            if name in mgrp and dim in mgrp:
                out[name] = (m, dim)
        return out

    def _per_coord_columns(self) -> dict[str, tuple[str, int]]:
        """d > 1: table column ``<metric>[<coord>]`` -> (stored variable, index along its
        ``coord``/``input`` dimension), coordinate by coordinate as
        engine.result.metric_names orders them."""
        if self._per_coord_cache is None:
            mgrp = self._file["scenarios/metrics"]
            stored = self._per_coord_stored()
            out: dict[str, tuple[str, int]] = {}
            for dim in ("coord", "input"):
                if dim not in mgrp:
                    continue
                labels = [_label(v) for v in mgrp[dim][:]]
                for j, c in enumerate(labels):
                    for name, (m, d) in stored.items():
                        if d == dim:
                            out[f"{m}[{c}]"] = (name, j)
            self._per_coord_cache = out
        return self._per_coord_cache

    # ------------------------------------------------------------------ table
    def column(self, key: str) -> np.ndarray:
        """One whole column of /scenarios: ``"name"``, ``"status"``, a parameter's
        dotted path (``"cost.A_x"``) or a metric (``"rms_realized_nominal"``); prefix
        ``"params/"`` or ``"metrics/"`` to be explicit (``"metrics/wall_time_s"``).
        Read once and cached; strings come back as ``str`` objects."""
        per = self._per_coord_columns().get(key[len("metrics/"):] if
                                            key.startswith("metrics/") else key)
        if per is not None and key not in self._columns:
            ds = self._file[f"scenarios/metrics/{per[0]}"]
            if ds.ndim != 2 or ds.shape[0] != len(self) or per[1] >= ds.shape[1]:
                where = self.path or "file object"
                raise DamagedFile(f"{where} is damaged: {ds.name} has shape {ds.shape}; "
                                  f"`fptmpc check {where}` reports what is readable")
            self._columns[key] = np.asarray(ds[:, per[1]], dtype=np.float64)
        if key not in self._columns:
            ds = self._dataset(key)
            if not self._table_checked:  # once, at the first column read (the open stays
                problem = table_problem(self._file, self.path or "file object",  # cheap)
                                        columns_only=True)
                if problem:
                    where = self.path or "file object"
                    raise DamagedFile(f"{where} is damaged: {problem}; `fptmpc check "
                                      f"{where}` reports what is readable")
                self._table_checked = True
            rows = ds.shape[:1] if ds.dtype == np.dtype("S1") and ds.ndim == 2 else ds.shape
            if rows != (len(self),):  # a crafted column: never allocate for it
                where = self.path or "file object"
                raise DamagedFile(f"{where} is damaged: {ds.name} has shape {ds.shape}, "
                                  f"expected ({len(self)},); `fptmpc check {where}` "
                                  f"reports what is readable")
            self._columns[key] = np.asarray(_read_column(ds))
        return self._columns[key]

    def _dataset(self, key: str) -> h5py.Dataset:
        scen = self._file["scenarios"]
        params = self._params()
        bare = key[len("params/"):] if key.startswith("params/") else key
        if not key.startswith("metrics/") and key in scen and \
                isinstance(scen[key], h5py.Dataset) and key != "scenario":
            return scen[key]
        if bare in params:
            return scen[f"params/{params[bare]}"]
        metric = key[len("metrics/"):] if key.startswith("metrics/") else key
        if f"metrics/{metric}" in scen and metric != "scenario":
            return scen[f"metrics/{metric}"]
        raise ValueError(
            f"{key}: no such column in /scenarios; columns are {', '.join(_ROW_FIELDS)}, "
            f"the parameters ({', '.join(self.param_names[:6])}, …) and the metrics "
            f"({', '.join(self.metric_names)})"
        )

    @property
    def table(self) -> dict[str, np.ndarray]:
        """Every scenario's row fields, parameters and metrics as columns
        (ordered: name, id, status, reason, the grid axes, the other parameters,
        the metrics).  ``config_json`` is not included (see Scenario.config)."""
        keys = [k for k in ("name", "id", "status", "reason", "repeat", "diverged_step",
                            "wall_time_s") if k in self._file["scenarios"]]
        axes = [a for a in self.axes if a in self._params()]
        keys += axes + [p for p in self.param_names if p not in axes and p not in keys]
        out = {k: self.column(k) for k in keys}
        for m in self.metric_names:
            out[m if m not in out else f"metrics/{m}"] = self.metric_column(m)
        return out

    def metric_column(self, metric: str) -> np.ndarray:
        """Column ``/scenarios/metrics/<metric>`` (float64, NaN where not done)."""
        if metric not in self.metric_names:
            raise ValueError(f"metric {metric!r} not in the study; metrics: "
                             f"{', '.join(self.metric_names)}")
        return self.column(f"metrics/{metric}")

    def units(self, column: str) -> str:
        """CF units of a table column ("" for text columns; a per-coordinate metric
        ``m[q1]`` in the unit of its coordinate or input)."""
        per = self._per_coord_columns().get(column.removeprefix("metrics/"))
        if per is not None:
            m, dim = self._per_coord_stored()[per[0]]
            mgrp = self._file["scenarios/metrics"]
            unit = _label(mgrp[f"{dim}_units"][per[1]]) if f"{dim}_units" in mgrp else ""
            return cf_units(plant_units(METRIC_META[m][0], {"x": unit, "u": unit}
                                        if unit else None))
        return reader_units(_attr_str(self._dataset(column).attrs.get("units", "")))

    def to_dataframe(self):
        """The scenario table as a :class:`pandas.DataFrame`: one row per scenario,
        indexed by scenario name; columns id, status (categorical: pending, ok,
        diverged, failed), reason, repeat, diverged_step, wall_time_s, every parameter
        by its dotted path (``cost.A_x``), every metric by its name (the metric
        ``wall_time_s`` as ``metrics.wall_time_s``), and a sampled shared plant parameter
        also under its [sample] name (``plants.NAME.params.X``, a copy of the role column
        that holds it).  Units: ``df.attrs["units"]``."""
        import pandas as pd

        table = self.table
        names = table.pop("name")
        data: dict[str, Any] = {}
        units: dict[str, str] = {}
        for key, values in table.items():
            col = key.replace("metrics/", "metrics.")
            if key == "status":
                data[col] = pd.Categorical(values, categories=list(STATUSES))
            else:
                data[col] = values
            u = self.units(key)
            if u:
                units[col] = u
        df = pd.DataFrame(data, index=pd.Index(names, name="scenario"))
        from fptmpc.analysis.design import sample_design

        design = sample_design(self)
        for key, col in (design.columns.items() if design is not None else ()):
            if key not in df.columns and col in df.columns:  # plants.NAME.params.X
                df[key] = df[col]
                if col in units:
                    units[key] = units[col]
        df.attrs["units"] = units
        df.attrs["study"] = self.name
        df.attrs["store_level"] = self.level
        return df

    def to_parquet(self, path: str | os.PathLike) -> str:
        """Write the scenario table (:meth:`to_dataframe`) as a Parquet file at ``path``
        (needs pyarrow: ``pip install 'fptmpc[parquet]'``); returns the path.  The status
        column is written as text, the units go into the file's metadata."""
        _require_pyarrow("writing Parquet")
        df = self.to_dataframe()
        df["status"] = df["status"].astype(str)
        df.to_parquet(path, engine="pyarrow")
        return os.fspath(path)

    def to_xarray(self, group: int | None = None):
        """A labelled :class:`xarray.Dataset` with dimension ``scenario`` (coordinate:
        the names, so ``.sel(scenario="fast-loose-sharp")`` works).

        ``group=None``: the scenario table (status, reason, parameters, metrics, each
        with ``units``/``long_name``).  ``group=g``: the result arrays of
        ``/arrays/g<g>`` (read lazily as dask arrays) with their coordinates (time,
        horizon, …, and ``scenario_index``: each scenario's row in the table) and the
        table columns of its scenarios."""
        import xarray as xr

        names = self.column("name")
        if group is None:
            variables = {}
            for key, values in self.table.items():
                if key == "name":
                    continue
                variables[key.replace("metrics/", "metrics.")] = xr.Variable(
                    ("scenario",), values, attrs=self._column_attrs(key))
            out = xr.Dataset(variables, coords={"scenario": ("scenario", names)})
            out.attrs.update(self._dataset_attrs())
            return out
        return self._group_xarray(int(group))

    def _column_attrs(self, key: str) -> dict[str, str]:
        """units/long_name of a table column (a per-coordinate metric: its own unit)."""
        name = key.removeprefix("metrics/")
        per = self._per_coord_columns().get(name)
        if per is None:
            return _cf_attrs(self._dataset(key))
        ds = self._file[f"scenarios/metrics/{per[0]}"]
        return {"units": self.units(key),
                "long_name": f"{_attr_str(ds.attrs.get('long_name', name))} {name}"}

    def _dataset_attrs(self) -> dict[str, Any]:
        keep = ("study_name", "schema", "schema_version", "store_level", "created",
                "fptmpc_version", "study_fingerprint")
        return {k: _scalar(v) for k, v in self._file.attrs.items() if k in keep}

    def _group_xarray(self, g: int):
        import dask.array as da
        import xarray as xr

        path = f"arrays/g{g}"
        if path not in self._file:
            have = sorted(int(k[1:]) for k in self._file.get("arrays", {}))
            raise ValueError(f"{self.path}: no array group {g}; groups: {have or 'none'} "
                             f"(store level {self.level})")
        grp = self._file[path]
        index = grp["scenario_index"][:]
        names = self.column("name")[index]
        coords: dict[str, Any] = {
            "scenario": ("scenario", names),
            # which /scenarios row each one is (a non-dimension coordinate)
            "scenario_index": (("scenario",), index, _cf_attrs(grp["scenario_index"]))}
        variables: dict[str, Any] = {}
        for name, ds in grp.items():
            if not isinstance(ds, h5py.Dataset) or name in ("scenario", "scenario_index"):
                continue
            if name in _AXIS_META:  # d > 1: the coordinate/input names and units (text)
                dim = name.removesuffix("_units")
                coords[name] = ((dim,), np.array([_label(v) for v in ds[:]], dtype=object),
                                _cf_attrs(ds))
                continue
            if ds.is_scale:
                coords[name] = ((name,), ds[:], _cf_attrs(ds))
                continue
            dims = tuple(_V1_DIMS.get(ds.dims[d].label, ds.dims[d].label) or f"dim_{d}"
                         for d in range(ds.ndim))
            data = da.from_array(ds, chunks=ds.chunks or ds.shape)
            if name in INTEGER_ARRAYS and ds.dtype.kind in "iu":  # as schema 2: float, NaN
                data = data.map_blocks(lambda b, n=name: from_stored(n, b), dtype=np.float64)
            variables[name] = xr.Variable(dims, data, attrs=_cf_attrs(ds))
        if self.version >= 2 and "horizon" in grp and LEVELS.index(self.level) >= 1:
            for name in OPTIONAL_ARRAYS:  # left out (NaN by construction): NaN here too
                if name not in grp:
                    shape = (len(index), grp["horizon"].shape[0])
                    variables[name] = xr.Variable(
                        ("scenario", "horizon"), da.full(shape, np.nan, chunks=shape),
                        attrs={"units": "1", "long_name": ARRAY_META[name][1]})
        if "t_horizon" in variables and variables["t_horizon"].dims == ("horizon",):
            variables.pop("t_horizon")
            coords["t_horizon"] = (("horizon",), grp["t_horizon"][:],
                                   _cf_attrs(grp["t_horizon"]))
        for key in ("status", "reason", "diverged_step"):
            variables[key] = xr.Variable(("scenario",), self.column(key)[index],
                                         attrs=_cf_attrs(self._dataset(key)))
        for key in self._params():
            variables[key] = xr.Variable(("scenario",), self.column(key)[index],
                                         attrs=_cf_attrs(self._dataset(key)))
        for m in self.metric_names:
            variables[f"metrics.{m}"] = xr.Variable(("scenario",), self.metric_column(m)[index],
                                                    attrs=self._column_attrs(f"metrics/{m}"))
        out = xr.Dataset(variables, coords=coords)
        out.attrs.update(self._dataset_attrs())
        out.attrs.update({k: _scalar(v) for k, v in grp.attrs.items()})
        return out

    def varying_params(self) -> list[str]:
        """Parameters whose values differ between rows: the grid axes first (file
        order; an axis with a single value is left out), then any other."""
        def varies(p: str) -> bool:
            col = self.column(p)
            return len(col) > 1 and any(not _same(col[0], v) for v in col[1:])

        axes = [a for a in self.axes if a in self._params()]
        if len(self) <= 1:
            return axes
        return [a for a in axes if varies(a)] + [
            p for p in self.param_names if p not in axes and varies(p)]

    # ------------------------------------------------------------------ lookup
    @property
    def names(self) -> list[str]:
        return [str(n) for n in self.column("name")]

    def _index_of_name(self, name: str) -> int:
        if self._name_index is None:
            self._name_index = {n: i for i, n in enumerate(self.names)}
        if name not in self._name_index:
            close = [n for n in self._name_index if name.lower() in n.lower()][:5]
            hint = f"; similar: {', '.join(close)}" if close else ""
            raise KeyError(f"{name!r}: no scenario of that name in {self.path or 'study'}{hint}")
        return self._name_index[name]

    def scenario(self, name: str | int) -> Scenario:
        """The scenario called ``name`` (e.g. ``"fast-loose-sharp"``), or row ``name`` of
        the table if it is an integer (as ``study[i]``)."""
        if isinstance(name, (int, np.integer)) and not isinstance(name, bool):
            return self[int(name)]
        if not isinstance(name, str):
            raise TypeError(f"scenario: expected a scenario name or a row index, got {name!r}")
        return Scenario(self, self._index_of_name(name))

    def __getitem__(self, key: str | int) -> Scenario:
        if isinstance(key, (int, np.integer)):
            return self.at(int(key))
        return self.scenario(key)

    def __contains__(self, name: object) -> bool:
        try:
            self._index_of_name(str(name))
        except KeyError:
            return False
        return True

    def at(self, index: int) -> Scenario:
        """The scenario in row ``index`` of /scenarios (negative counts from the end)."""
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"scenario index {index} out of range for {n} scenarios")
        return Scenario(self, index % n)

    def by_id(self, scenario_id: str) -> Scenario:
        """The scenario with the 16-hex id ``scenario_id`` (a unique prefix is enough)."""
        if self._id_index is None:
            self._id_index = {str(s): i for i, s in enumerate(self.column("id"))}
        if scenario_id in self._id_index:
            return Scenario(self, self._id_index[scenario_id])
        hits = [i for s, i in self._id_index.items() if s.startswith(scenario_id)]
        if len(hits) == 1:
            return Scenario(self, hits[0])
        what = "no scenario" if not hits else f"{len(hits)} scenarios"
        raise KeyError(f"id {scenario_id!r}: {what} match in {self.path or 'study'}")

    def select(self, params: Mapping[str, Any] | None = None, **status: Any) -> list[Scenario]:
        """Scenarios whose parameters equal ``params`` (dotted path -> value;
        floats compare with a relative tolerance of 1e-12).  ``status="ok"``
        restricts to one status."""
        mask = np.ones(len(self), dtype=bool)
        for key, want in (params or {}).items():
            col = self.column(key)
            mask &= np.array([_same(v, want) for v in col], dtype=bool)
        for key, want in status.items():
            if key != "status":
                raise ValueError(f"select(): unknown keyword {key!r}; pass parameters in a dict")
            mask &= self.column("status") == want
        return [Scenario(self, int(i)) for i in np.flatnonzero(mask)]

    def find(self, params: Mapping[str, Any]) -> Scenario:
        """The single scenario matching ``params``; ValueError if none or several."""
        hits = self.select(params)
        if len(hits) != 1:
            raise ValueError(f"{dict(params)}: {len(hits)} scenarios match, expected exactly 1")
        return hits[0]

    def __iter__(self) -> Iterator[Scenario]:
        for i in range(len(self)):
            yield Scenario(self, i)

    def __repr__(self) -> str:
        return (f"Study({self.path or '<file object>'}, name={self.name!r}, {len(self)} "
                f"scenarios, store level {self.level})")


def _label(v: Any) -> str:
    """A coordinate/input name or unit read from a text coordinate."""
    return v.decode() if isinstance(v, bytes) else str(v)


def _cf_attrs(ds: h5py.Dataset) -> dict[str, str]:
    out = {k: _attr_str(ds.attrs[k]) for k in ("units", "long_name") if k in ds.attrs}
    if "units" in out:
        out["units"] = reader_units(out["units"])
    return out


def _same(a: Any, b: Any) -> bool:
    a, b = _scalar(a), _scalar(b)
    if isinstance(a, bool) or isinstance(b, bool):
        return bool(a) == bool(b) if isinstance(a, bool) and isinstance(b, bool) else False
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if math.isnan(a) and math.isnan(b):
            return True
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
    if isinstance(a, str) and not isinstance(b, str):
        try:  # tuples are stored as JSON strings
            return json.loads(a) == list(b)
        except (TypeError, ValueError):
            return False
    return a == b


class _LazyArrays(Mapping):
    """Mapping result-array name -> ndarray, read from the file on first access.

    Keys are engine.result names (``t``, ``x_realized``, ``grad_norm``, …) that the
    file's level keeps, plus the summary reductions (``final_grad_norm``,
    ``jtj_eigenvalue_min``/``_max``).  Schema 2 keeps ``t`` and ``t_horizon`` (and a
    shared ``x_nominal``) once per group; they are returned like per-row arrays.
    """

    def __init__(self, study: Study, group: h5py.Group | None, row: int):
        self._study = study
        self._group = group
        self._row = row
        self._cache: dict[str, np.ndarray] = {}

    def _dataset(self, name: str) -> h5py.Dataset | None:
        grp = self._group
        if grp is None:
            return None
        if self._study.version >= 2 and name == "t":
            return grp["time"]
        if name in grp and name not in _GROUP_META:
            return grp[name]
        return None

    def _left_out(self, name: str) -> bool:
        """An optional array this group leaves out (NaN by construction)."""
        grp = self._group
        return (grp is not None and self._study.version >= 2 and name in OPTIONAL_ARRAYS
                and name not in grp and "horizon" in grp
                and LEVELS.index(self._study.level) >= LEVELS.index("summary"))

    def __getitem__(self, name: str) -> np.ndarray:
        if name not in self._cache:
            ds = self._dataset(name)
            if ds is None:
                if self._left_out(name):
                    self._cache[name] = absent_optional(name, self._group["horizon"].shape[0])
                    return self._cache[name]
                raise self._missing(name)
            per_row = self._study.version == 1 or (ds.ndim >= 1 and
                                                    ds.dims[0].label == "scenario")
            value = ds[self._row] if per_row else ds[:]
            self._cache[name] = from_stored(name, value)
        return self._cache[name]

    def _missing(self, name: str) -> KeyError:
        st = self._study
        need = LEVEL_OF_ARRAY.get(name)
        if need is not None and LEVELS.index(st.level) < LEVELS.index(need):
            return LevelError(
                f"{name!r}: stored only at store level {need!r} or finer; "
                f"{st.path or 'the file'} was written at level {st.level!r}"
                + (f" (stored: {', '.join(self)})" if len(self) else " (the table only)")
                + f". Run the study into a new file with --store {need} -o NEW.h5 "
                  f"([store] level = \"{need}\") to keep it")
        return KeyError(f"{name!r}: no array of that name; stored arrays: {', '.join(self)}")

    def __iter__(self) -> Iterator[str]:
        grp = self._group
        if grp is None:
            return iter(())
        names = [k for k in grp.keys() if k not in _GROUP_META]
        if self._study.version >= 2 and "time" in grp:
            names = ["t", *names]
        names += [n for n in OPTIONAL_ARRAYS if self._left_out(n)]
        order = {n: i for i, n in enumerate(ARRAY_META)}
        return iter(sorted(names, key=lambda n: (order.get(n, len(order)), n)))

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def units(self, name: str) -> str:
        ds = self._dataset(name)
        if ds is None:
            return "1" if self._left_out(name) else ""
        return reader_units(_attr_str(ds.attrs.get("units", "")))

    def long_name(self, name: str) -> str:
        ds = self._dataset(name)
        if ds is None:
            return ARRAY_META[name][1] if self._left_out(name) else name
        return _attr_str(ds.attrs.get("long_name", name))

    def loaded(self) -> list[str]:
        """Names already read from the file."""
        return list(self._cache)


class Scenario:
    """One row of a study.  Cheap to create: reads the row's small fields only.

    ``scn["grad_norm"]`` (or ``scn.grad_norm``, ``scn.arrays["grad_norm"]``)
    reads that one array (shapes and units: engine/result.py); an array the file's
    store level does not keep raises :class:`LevelError` naming the level it needs.
    """

    def __init__(self, study: Study, index: int):
        self.study = study
        self.index = index
        scen = study.file["scenarios"]
        row = {k: _scalar(_read_column(scen[k], index)) for k in _ROW_FIELDS if k in scen}
        self.id: str = row.get("id", "")
        self.name: str = row.get("name", "")
        self.status: str = row.get("status", "")
        self.reason: str = row.get("reason", "")
        self.repeat: int = int(row.get("repeat", 0))
        self.diverged_step: int = int(row.get("diverged_step", -1))
        self.wall_time_s: float = float(row.get("wall_time_s", math.nan))
        self.group: int = int(row.get("group", -1))
        self.row: int = int(row.get("row", -1))
        self._params: dict[str, Any] | None = None
        self._metrics: dict[str, float] | None = None
        gpath = f"arrays/g{self.group}"
        if self.group >= 0 and gpath not in study.file:
            raise ValueError(f"scenario {self.name!r}: its array group /{gpath} is missing")
        self.arrays = _LazyArrays(study, study.file[gpath] if self.group >= 0 else None,
                                  self.row)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_") or name in ("arrays", "study"):
            raise AttributeError(name)
        try:
            return self.arrays[name]
        except KeyError as exc:
            raise AttributeError(str(exc)) from None

    def keys(self) -> list[str]:
        return list(self.arrays)

    def units(self, name: str) -> str:
        """Units attribute of array ``name`` ("" if none)."""
        return self.arrays.units(name)

    def long_name(self, name: str) -> str:
        return self.arrays.long_name(name)

    @property
    def level(self) -> str:
        return self.study.level

    @property
    def coords(self) -> list[str]:
        """The plant's coordinate names along the ``coord`` axis of this scenario's arrays
        (d > 1), ``[]`` for a d = 1 scenario or one without stored arrays."""
        return self._axis("coord")

    @property
    def coord_units(self) -> list[str]:
        """The unit of each coordinate (``coord_units``, as :attr:`coords`; ``[]`` for
        d = 1)."""
        return [reader_units(u) for u in self._axis("coord_units")]

    def _axis(self, name: str) -> list[str]:
        grp = self.arrays._group
        if grp is None or name not in grp:
            return []
        return [_label(v) for v in grp[name][:]]

    @property
    def trajectory_step(self) -> float | None:
        """Sample step [s] of the stored trajectories if they are sampled (summary
        level), None if they are at full resolution or not stored."""
        grp = self.arrays._group
        if grp is None or int(grp.attrs.get("k", 1)) <= 1:
            return None
        return float(grp.attrs["trajectory_step"])

    @property
    def params(self) -> dict[str, Any]:
        """Dotted path -> value of this scenario's parameters (from /scenarios/params)."""
        if self._params is None:
            self._params = {
                p: _scalar(_read_column(self.study._dataset(p), self.index))
                for p in self.study.param_names
            }
        return self._params

    @property
    def metrics(self) -> dict[str, float]:
        """Summary metrics of this scenario (NaN until the row is done)."""
        if self._metrics is None:
            grp = self.study.file["scenarios/metrics"]
            per = self.study._per_coord_columns()
            self._metrics = {m: float(grp[per[m][0]][self.index, per[m][1]]) if m in per
                             else float(grp[m][self.index]) for m in self.study.metric_names}
        return self._metrics

    @property
    def config(self) -> dict[str, Any]:
        """The full flat config (``config_json``), dotted path -> value (schema 1 plant
        parameters under their current names)."""
        ds = self.study.file["scenarios/config_json"]
        raw = json.loads(_scalar(_read_column(ds, self.index)))
        return {v1_param_name(k): v for k, v in raw.items()}

    def scenario_config(self):
        """The config as an :class:`fptmpc.engine.config.ScenarioConfig`."""
        from fptmpc.engine.config import config_from_dict

        return config_from_dict(self.config)

    def __repr__(self) -> str:
        return f"Scenario({self.name!r}, id={self.id}, status={self.status})"


def _require_pyarrow(what: str) -> None:
    """ImportError with the install command when pyarrow (the Parquet engine) is missing."""
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        raise ImportError(f"{what} needs pyarrow, which is not installed; install it with "
                          f"`pip install 'fptmpc[parquet]'` (or `pip install pyarrow`)"
                          ) from None


def read_parquet(path: str | os.PathLike):
    """A scenario table written by :meth:`Study.to_parquet`, as a pandas DataFrame
    (needs pyarrow: ``pip install 'fptmpc[parquet]'``)."""
    import pandas as pd

    _require_pyarrow("reading Parquet")
    return pd.read_parquet(path, engine="pyarrow")


def open_study(source: str | os.PathLike | BinaryIO) -> Study:
    """Open a study file for reading (see :class:`Study`); raises ValueError (a
    :class:`fptmpc.store.health.StoreError` for missing, damaged or foreign
    files, with a one-line message)."""
    return Study(source)
