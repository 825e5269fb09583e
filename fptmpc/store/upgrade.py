"""Converting schema 1 and 2 study files to schema 3 (``fptmpc upgrade FILE.h5``).

Schema 2 differs from schema 3 in its text columns (HDF5 fixed-length strings, which
netCDF-C 4.9.0 cannot read, instead of char arrays), in ``solver_status`` and
``solver_iterations`` (float64 instead of integers) and in keeping the certificate
arrays of groups without ``solver.certificate`` (all NaN).  Its upgrade keeps every
value, id, the fingerprint, the run record and the store level; the file can be resumed
afterwards.  The original is kept as ``<name>.schema2.h5``.

Schema 1 (fptmpc 0.1) stored every array per scenario in float64 under HDF5's newest
format (``libver="latest"``), compressed some datasets with LZF, had no dimension scales
and named plant parameters ``exact.m`` (now ``exact.params.m``).  The upgrade writes a
schema 3 file at the ``full`` level with the same rows, values and statuses:

* ``t``, ``t_horizon`` and (when equal for all rows of a group) ``x_nominal`` become
  group-level variables; rows are regrouped so that each group has one time grid;
* parameter columns and ``config_json`` keys get their current names;
* the study text, fingerprint, ids, axes and provenance attributes are kept, and the
  ``history`` attribute records the conversion.

The original is kept next to the result as ``<name>.schema1.h5`` unless asked not to.
Nothing here imports numba or the engine.
"""

from __future__ import annotations

import json
import os
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np

from fptmpc.engine.config import field_info
from fptmpc.store.format import (
    OPTIONAL_ARRAYS,
    SCHEMA,
    SCHEMA_VERSION,
    GroupDims,
    cf_units,
    decimation,
    encode_text,
    group_dims,
    group_variables,
    row_variables,
    to_stored,
)
from fptmpc.store.health import StoreError, WriterLock
from fptmpc.store.layout import (
    CONVENTIONS,
    LIBVER,
    RUN_FIELDS,
    ParamColumn,
    Text,
    create_group,
    create_runs,
    create_table,
    is_strlen,
)
from fptmpc.store.read import open_reader, schema_version, text

__all__ = ["upgrade_file", "UpgradeReport"]

_V1_PLANT_PARAMS = ("m", "k", "l", "b", "mu")


def _rename(name: str) -> str:
    parts = name.split(".")
    if len(parts) == 2 and parts[0] in ("exact", "approximate", "generator") and \
            parts[1] in _V1_PLANT_PARAMS:
        return f"{parts[0]}.params.{parts[1]}"
    return name


class UpgradeReport(dict):
    """What :func:`upgrade_file` did: path, backup, rows, groups_before, groups_after."""


def _text(ds: h5py.Dataset) -> list[str]:
    return [str(v) for v in text(ds)] if ds.shape[0] else []


def upgrade_file(path: str | Path, *, output: str | Path | None = None,
                 keep_backup: bool = True) -> UpgradeReport:
    """Convert schema 1 or 2 study file ``path`` to the current schema (3).

    ``output`` None converts in place (the original is kept as ``<name>.schema<v>.h5``
    for a schema v file, or ``<name>.schema<v>-2.h5``, ... if that exists: a backup is
    never replaced, unless ``keep_backup`` is False); a file already at the current
    schema is left as it is (the report's ``current`` is True); otherwise the new file is
    written to ``output`` and ``path`` is left as it is.  Raises :class:`StoreError` for
    a file that is not a schema 1 or 2 study file, is being written, or is damaged.
    """
    path = Path(path)
    real = Path(os.path.realpath(path))
    target = Path(os.path.realpath(output)) if output else real
    with open_reader(real, study_only=False):  # a damaged file is answered (DamagedFile)
        pass  # before this process holds the lock, whose holder readers take for a writer
    lock = WriterLock(real, "fptmpc upgrade").acquire()
    try:
        with open_reader(real) as src:
            version = schema_version(src, path)
            if version == SCHEMA_VERSION:
                return UpgradeReport(path=str(path), backup="", rows=0, groups_before=0,
                                     groups_after=0, current=True)
            if version not in (1, 2):
                raise StoreError(f"{path}: schema version {version}; only version 1 and 2 "
                                 f"files can be upgraded")
            tmp = target.with_name(f".{target.name}.upgrading-{os.getpid()}")
            try:
                report = _convert(src, tmp) if version == 1 else _convert_v2(src, tmp)
            except BaseException:
                if tmp.exists():
                    tmp.unlink()
                raise
        backup = None
        if output is None:
            if keep_backup:  # never replaces an existing backup: the next free name
                backup = _free_backup_name(real, version)
                try:
                    os.link(real, backup)  # fails (FileExistsError) rather than replace one
                except FileExistsError:
                    raise StoreError(f"{path}: its backup {backup} appeared meanwhile; "
                                     f"nothing was changed, rerun the upgrade") from None
                except OSError:  # no hard links here: rename, the name was free just now
                    os.rename(real, backup)
            os.replace(tmp, real)
        else:
            os.replace(tmp, target)
        report.update(path=str(target), backup=str(backup) if backup else "",
                      from_version=version)
        return report
    finally:
        lock.release(remove=True)


def _free_backup_name(real: Path, version: int = 1) -> Path:
    """``NAME.schema<v>.h5``, or ``NAME.schema<v>-2.h5``, ``-3``, ... if that exists."""
    for k in range(1, 1000):
        tag = f".schema{version}" if k == 1 else f".schema{version}-{k}"
        cand = real.with_name(real.stem + tag + real.suffix)
        if not os.path.lexists(cand):
            return cand
    raise StoreError(f"{real}: 999 backups {real.stem}.schema{version}*.h5 exist already; "
                     f"move them away or upgrade with --no-backup")


def _convert(src: h5py.File, out: Path) -> UpgradeReport:
    sc = src["scenarios"]
    names = _text(sc["name"])
    S = len(names)
    configs = [json.loads(c) for c in _text(sc["config_json"])]
    configs = [{_rename(k): v for k, v in c.items()} for c in configs]
    old_group = sc["group"][:]
    old_row = sc["row"][:]
    status = _text(sc["status"])

    # regroup: one group per (old group, dt, span) so that each has one time grid
    sig_of: dict[tuple, int] = {}
    new_group = np.full(S, -1, np.int64)
    new_row = np.full(S, -1, np.int64)
    members: list[list[int]] = []
    for i, cfg in enumerate(configs):
        spi = max(1, int(round(cfg["dt_h"] / cfg["dt"])))
        span = spi * (1 if cfg.get("chaining", "first-interval") == "first-interval"
                      else int(cfg["N"]) - 2)
        sig = (int(old_group[i]), float(cfg["dt"]), span)
        if sig not in sig_of:
            sig_of[sig] = len(members)
            members.append([])
        g = sig_of[sig]
        new_group[i], new_row[i] = g, len(members[g])
        members[g].append(i)

    params = []
    for key, ds in _walk(sc["params"]).items():
        values = ds.asstr()[:] if h5py.check_string_dtype(ds.dtype) else ds[:]
        is_bool = values.dtype == bool
        if is_bool:
            values = values.astype(np.int8)
        elif values.dtype.kind in "OUS":
            values = np.array([str(v) for v in values], dtype=object)
        units, long_name = ds.attrs.get("units"), ds.attrs.get("long_name")
        new_key = _rename(key)
        try:  # schema 1 wrote neither: the field reference's (schema 1 had m and N only)
            info = field_info(new_key)
        except ValueError:
            info = None
        if units is None and info is not None:
            units = info.unit
        if (long_name is None or str(long_name) == key) and info is not None and info.doc:
            long_name = info.doc
        params.append(ParamColumn(new_key, values, None if units is None else str(units),
                                  str(long_name if long_name is not None else key), is_bool))
    metric_names = list(sc["metrics"])
    # schema 1 had no actuator limits: the saturation share of a finished row is 0
    new_metrics = [m for m in ("saturation_fraction",) if m not in metric_names]

    with h5py.File(out, "w", libver=LIBVER) as f:
        for k, v in src.attrs.items():
            if k not in ("schema_version",):
                f.attrs[k] = v
        now = datetime.now(UTC).isoformat(timespec="seconds")
        f.attrs["schema"] = SCHEMA
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["Conventions"] = CONVENTIONS
        f.attrs["title"] = f"fptmpc study {f.attrs.get('study_name', '')}"
        f.attrs["history"] = (f"{f.attrs.get('created', '')} created by fptmpc "
                              f"{f.attrs.get('fptmpc_version', '?')} (schema 1); {now} "
                              f"upgraded to schema {SCHEMA_VERSION}")
        f.attrs["upgraded_from_schema"] = 1
        f.attrs["store_level"] = "full"
        f.attrs["store_options"] = json.dumps({"level": "full", "trajectory_step": None,
                                               "float32": False})
        f.attrs["axes"] = json.dumps([_rename(a) for a in json.loads(src.attrs.get("axes",
                                                                                 "[]"))])
        table = create_table(
            f, names=names, ids=_text(sc["id"]),
            config_jsons=[json.dumps(c, sort_keys=True) for c in configs],
            repeats=sc["repeat"][:], group=new_group, row=new_row, status=status,
            reasons=_text(sc["reason"]), params=params,
            metric_names=metric_names + new_metrics)
        table["diverged_step"][:] = sc["diverged_step"][:]
        table["wall_time_s"][:] = sc["wall_time_s"][:]
        for m in metric_names:
            table[f"metrics/{m}"][:] = sc[f"metrics/{m}"][:]
        finished = np.array([s != "pending" for s in status], dtype=bool)
        for m in new_metrics:
            table[f"metrics/{m}"][:] = np.where(finished, 0.0, np.nan)
        arrays = f.create_group("arrays")
        for g, rows in enumerate(members):
            _copy_group(src, arrays, g, rows, names, configs, old_group, old_row, status)
        create_runs(f)
    return UpgradeReport(rows=S, groups_before=len(src["arrays"]) if "arrays" in src else 0,
                         groups_after=len(members))


def _walk(group: h5py.Group) -> dict[str, h5py.Dataset]:
    out: dict[str, h5py.Dataset] = {}

    def visit(name: str, obj: object) -> None:
        if isinstance(obj, h5py.Dataset):
            out[name.replace("/", ".")] = obj

    group.visititems(visit)
    return out


#: arrays new in schema 2 and the schema 1 array that holds their values (the solver
#: certificate arrays have none and stay NaN)
_V1_SOURCES = {"force_requested": "force"}


def _copy_group(src: h5py.File, arrays: h5py.Group, g: int, rows: list[int],
                names: list[str], configs: list[dict], old_group: np.ndarray,
                old_row: np.ndarray, status: list[str]) -> None:
    first = rows[0]
    old = src[f"arrays/g{int(old_group[first])}"]
    shapes = {name: tuple(ds.shape[1:]) for name, ds in old.items()
              if isinstance(ds, h5py.Dataset) and name != "scenario_index"}
    cfg = configs[first]
    done = [i for i in rows if status[i] != "pending"]
    # x_nominal is shared when every finished row of the group has the same values
    xn_rows = [old["x_nominal"][int(old_row[i])] for i in done]
    shared_xn = None
    if xn_rows and all(np.array_equal(x, xn_rows[0], equal_nan=True) for x in xn_rows):
        shared_xn = xn_rows[0]
    nominal_per_row = bool(done) and shared_xn is None
    dims = group_dims(shapes, "full", decimation(cfg["dt"], None, cfg["dt_h"]))
    t_h = next((old["t_horizon"][int(old_row[i])] for i in done), None)
    if t_h is None or not np.isfinite(t_h).all():
        spi = max(1, int(round(cfg["dt_h"] / cfg["dt"])))
        span = spi * (1 if cfg.get("chaining", "first-interval") == "first-interval"
                      else int(cfg["N"]) - 2)
        t_h = np.arange(shapes["t_horizon"][0], dtype=np.float64) * span * cfg["dt"]
    grp = create_group(arrays, g, names=[names[i] for i in rows], indices=rows, dims=dims,
                       dt=float(cfg["dt"]), t_horizon=t_h, level="full", float32=False,
                       nominal_per_row=nominal_per_row, compression="auto",
                       omit=OPTIONAL_ARRAYS)  # schema 1 had no certificate: NaN
    if done:
        t = old["t"][int(old_row[done[0]])]
        if np.isfinite(t).all():
            grp["time"][:] = t
    if shared_xn is not None:
        grp["x_nominal"][:] = shared_xn
    for spec in row_variables("full", False, nominal_per_row):
        if spec.name not in grp:
            continue
        dst = grp[spec.name]
        # schema 1 had no actuator limits: the force requested is the force applied
        source = spec.source if spec.source in old else _V1_SOURCES.get(spec.source)
        if source is None:  # new in schema 2 with no schema 1 counterpart: stays NaN
            continue
        for j, i in enumerate(rows):
            dst[j] = to_stored(spec, old[source][int(old_row[i])])


# ------------------------------------------------------------------ schema 2 -> 3


def _v2_params(grp: h5py.Group) -> list[ParamColumn]:
    out = []
    for key, ds in grp.items():
        if not isinstance(ds, h5py.Dataset) or key == "scenario" or is_strlen(key):
            continue
        if h5py.check_string_dtype(ds.dtype):
            values = np.array([str(v) for v in ds.asstr()[:]], dtype=object)
        else:
            values = ds[:]
        units = ds.attrs.get("units")
        is_bool = str(ds.attrs.get("flag_meanings", "")) == "false true"
        out.append(ParamColumn(key, values, None if units is None else str(units),
                               str(ds.attrs.get("long_name", key)), is_bool))
    return out


def _convert_v2(src: h5py.File, out: Path) -> UpgradeReport:
    """Schema 2 -> 3: the same objects and values, text as char arrays, integer arrays as
    integers, the certificate arrays of groups without ``solver.certificate`` left out."""
    sc = src["scenarios"]
    names = _text(sc["name"])
    S = len(names)
    configs = _text(sc["config_json"])
    with h5py.File(out, "w", libver=LIBVER) as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        now = datetime.now(UTC).isoformat(timespec="seconds")
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["Conventions"] = CONVENTIONS
        f.attrs["history"] = (f"{src.attrs.get('history', '')}; {now} upgraded from schema 2 "
                              f"to schema {SCHEMA_VERSION}")
        if "upgraded_from_schema" not in src.attrs:
            f.attrs["upgraded_from_schema"] = 2
        metric_names = [m for m in sc["metrics"] if m != "scenario"]
        table = create_table(
            f, names=names, ids=_text(sc["id"]), config_jsons=configs,
            repeats=sc["repeat"][:], group=sc["group"][:], row=sc["row"][:],
            status=_text(sc["status"]), reasons=_text(sc["reason"]),
            params=_v2_params(sc["params"]), metric_names=metric_names)
        for col in ("diverged_step", "wall_time_s"):
            table[col][:] = sc[col][:]
        for m in metric_names:
            table[f"metrics/{m}"][:] = sc[f"metrics/{m}"][:]
            _copy_units(sc[f"metrics/{m}"], table[f"metrics/{m}"])
        if "arrays" in src:
            arrays = f.create_group("arrays")
            for gname in sorted(src["arrays"], key=lambda n: int(n[1:])):
                _copy_group_v2(src["arrays"][gname], arrays, int(gname[1:]), configs)
        _copy_runs(src["runs"], create_runs(f))
    n_groups = len(src["arrays"]) if "arrays" in src else 0
    return UpgradeReport(rows=S, groups_before=n_groups, groups_after=n_groups)


def _copy_units(old: h5py.Dataset, new: h5py.Dataset) -> None:
    """The plant's units the old variable was written in (CF spelling)."""
    if "units" in old.attrs:
        new.attrs["units"] = cf_units(str(old.attrs["units"]))


def _copy_group_v2(old: h5py.Group, arrays: h5py.Group, g: int, configs: list[str]) -> None:
    a = old.attrs
    level, float32 = str(a["level"]), bool(a["float32"])
    per_row_nominal = bool(a["nominal_per_row"])
    index = old["scenario_index"][:]
    size = {d: int(old[d].shape[0]) if d in old else 0
            for d in ("time", "step", "horizon", "grid_point", "control", "iteration",
                      "eigen_index")}
    dims = GroupDims(**size, k=int(a["k"]))
    certificate = any(json.loads(configs[int(i)]).get("solver.certificate", False)
                      for i in index)
    grp = create_group(arrays, g, names=_text(old["scenario"]), indices=index, dims=dims,
                       dt=float(a["dt"]), t_horizon=old["t_horizon"][:], level=level,
                       float32=float32, nominal_per_row=per_row_nominal,
                       compression="auto", omit=() if certificate else OPTIONAL_ARRAYS)
    grp["time"][:] = old["time"][:]
    for spec in group_variables(level, float32, per_row_nominal):
        grp[spec.name][:] = old[spec.name][:]
        if spec.name != "t_horizon":  # a time: CF units of its own
            _copy_units(old[spec.name], grp[spec.name])
    n = int(a["n_rows"])
    for spec in row_variables(level, float32, per_row_nominal):
        if spec.name not in grp:
            continue
        src, dst = old[spec.name], grp[spec.name]
        _copy_units(src, dst)
        row_bytes = max(1, src.dtype.itemsize * int(np.prod(src.shape[1:], dtype=np.int64)))
        step = max(1, (64 << 20) // row_bytes)
        for lo in range(0, n, step):
            dst[lo:lo + step] = to_stored(spec, src[lo:lo + step])


def _copy_runs(old: h5py.Group, new: h5py.Group) -> None:
    n = int(old["run"].shape[0])
    for name in (*RUN_FIELDS, "run"):
        new[name].resize(n, axis=0)
    if not n:
        return
    new["run"][:] = old["run"][:]
    for name, (kind, _, _) in RUN_FIELDS.items():
        if name not in old:
            continue
        if isinstance(kind, Text):
            new[name][:] = encode_text(_text(old[name]), kind.width)
        else:
            new[name][:] = old[name][:]
