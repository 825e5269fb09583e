"""Opening study files for reading, their status counts, and ``fptmpc check``.

Nothing here imports numba or the engine: ``fptmpc status`` and the analysis reader
stay fast.  Every open goes through :func:`open_reader`, which validates the file
before the HDF5 library sees it (fptmpc/store/health.py) and picks the read mode:

* a live writer holds the file's lock: SWMR reader (sees the rows written so far);
* the file is marked open for write but its writer is gone (a killed run): SWMR
  reader, after a subprocess probe bounded to a few seconds (an SWMR read of a damaged
  file can otherwise retry for minutes);
* otherwise a plain read-only open.

Readers take HDF5's shared file lock where the file system supports it (as the
writer does), so a run refuses to resume a file a plain reader still holds open (it
would read stale metadata); the run's message names the holder.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fptmpc.store.format import (
    FINISHED,
    METRIC_META,
    OPTIONAL_ARRAYS,
    READABLE_VERSIONS,
    SCHEMA,
    decode_many,
    decode_text,
    from_stored,
    group_variables,
    row_variables,
)
from fptmpc.store.health import (
    DamagedFile,
    StoreError,
    inspect_file,
    lock_is_held,
    probe_open,
)

__all__ = ["open_reader", "read_status", "text", "StatusSummary", "check_study",
           "check_study_isolated", "CheckReport", "RowProblem", "file_level",
           "per_row_datasets", "schema_version", "table_problem", "structure_problems",
           "TABLE_COLUMNS", "group_d"]


def open_reader(path: str | Path, *, study_only: bool = True) -> h5py.File:
    """Open a study file read-only (see the module docstring for the mode).

    Raises :class:`StoreError` for a missing file or a file that is not an fptmpc study
    file (``study_only``), :class:`DamagedFile` for a truncated, garbled or unreadable
    one; never hangs on a damaged file.
    """
    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path}: no such file; give the .h5 file `fptmpc run` wrote")
    holder = lock_is_held(path)
    # this process's own writer lock (a run checking the file it is about to resume) is
    # no live writer: an SWMR open would retry a damaged file's metadata for minutes
    live = holder is not None and holder.pid != os.getpid()
    try:
        header = inspect_file(path)
    except DamagedFile:
        if not live:  # a live SWMR writer may be ahead of its superblock
            raise
        header = None
    swmr = live or (header is not None and header.open_flags != 0)
    if swmr and not live:
        problem = probe_open(path)
        if problem:
            raise DamagedFile(f"{path} is damaged: {problem}; `fptmpc check {path}` "
                              f"reports what is readable")
    f = _open_h5(path, swmr, live)

    if study_only:
        try:
            _check_schema(path, f)
        except BaseException:
            f.close()
            raise
    return f


def _open_h5(path: Path, swmr: bool, live: bool) -> h5py.File:
    """h5py.File(path, "r") in SWMR mode if asked.  Next to a live writer the open may
    meet the moment before the writer switched to SWMR mode (it then holds HDF5's
    exclusive lock): retried for up to 3 s.  A live writer's file is opened without
    HDF5's lock, unless this process has it open already (HDF5 then wants the same
    lock setting)."""
    locking: Any = False if live else "best-effort"
    deadline = time.monotonic() + (3.0 if live else 0.0)
    while True:
        try:
            return h5py.File(path, "r", swmr=swmr, locking=locking)
        except OSError as exc:
            msg = str(exc)
            if "flag values don't match" in msg and locking is False:
                locking = "best-effort"
                continue
            if live and time.monotonic() < deadline and (
                    "lock" in msg or "already open" in msg):
                time.sleep(0.05)
                continue
            raise DamagedFile(f"{path} is damaged: the HDF5 library cannot open it "
                              f"({_hdf5_message(exc)}); `fptmpc check {path}` reports what "
                              f"is readable") from None


def _hdf5_message(exc: BaseException) -> str:
    text = str(exc).replace("\n", " ")
    return text[:200]


def schema_version(f: h5py.File, path: str | Path, default: int = -1) -> int:
    """The root attribute ``schema_version`` as an int; :class:`DamagedFile` if it is
    there but not a whole number (a crafted or damaged file)."""
    raw = f.attrs.get("schema_version", default)
    try:
        value = raw.item() if isinstance(raw, np.ndarray) and raw.size == 1 else raw
        if isinstance(value, bytes):
            value = value.decode()
        number = float(value)
        if not number.is_integer():
            raise ValueError
        return int(number)
    except (TypeError, ValueError, UnicodeDecodeError, OverflowError):
        raise DamagedFile(f"{path} is damaged: its schema_version attribute is "
                          f"{str(raw)[:40]!r}, not a version number; `fptmpc check {path}` "
                          f"reports what is readable") from None


def _check_schema(path: Path, f: h5py.File) -> None:
    try:
        schema = f.attrs.get("schema")
    except OSError as exc:
        raise DamagedFile(f"{path} is damaged: its root attributes cannot be read "
                          f"({_hdf5_message(exc)}); `fptmpc check {path}` reports what is "
                          f"readable") from None
    if isinstance(schema, bytes):
        schema = schema.decode(errors="replace")
    if schema != SCHEMA:
        raise StoreError(f"{path}: not an fptmpc study file (no schema attribute "
                         f"{SCHEMA!r}); give the .h5 file `fptmpc run` wrote")
    version = schema_version(f, path)
    if version not in READABLE_VERSIONS:
        raise StoreError(f"{path}: schema version {version}; this fptmpc reads versions "
                         f"{', '.join(map(str, READABLE_VERSIONS))} (the file was written "
                         f"by a newer fptmpc: upgrade fptmpc to read it)")
    if "scenarios" not in f:
        raise DamagedFile(f"{path} is damaged: the /scenarios table is missing; "
                          f"`fptmpc check {path}` reports what is readable")
    problem = table_problem(f, path)
    if problem:
        raise DamagedFile(f"{path} is damaged: {problem}; `fptmpc check {path}` reports "
                          f"what is readable")


#: columns of /scenarios every reader needs (one entry per scenario each)
TABLE_COLUMNS = ("name", "id", "status", "reason", "repeat", "diverged_step", "wall_time_s",
                 "group", "row")


def _file_size(f: h5py.File) -> int:
    try:
        return int(f.id.get_filesize())  # also for a file object (fileobj driver)
    except (OSError, ValueError, TypeError, RuntimeError):
        try:
            return int(os.path.getsize(f.filename))
        except OSError:
            return 0


def table_problem(f: h5py.File, path: str | Path = "", *, columns_only: bool = False) -> str:
    """What is wrong with the shape of the scenario table ("" if nothing): the columns
    every reader needs must exist, be 1-D and have one entry per scenario; the number of
    scenarios must fit the file (each needs at least its 16-hex id), so a table declared
    with 2**40 rows is refused before anything allocates for it.  ``columns_only``: only
    ``name`` is opened (a lazy reader checks each other column when it reads it).  Reads only
    metadata."""
    sc = f["scenarios"]
    if not isinstance(sc, h5py.Group):
        return "/scenarios is not a group"
    S = None
    for col in ("name",) if columns_only else TABLE_COLUMNS:
        ds = sc.get(col)
        if not isinstance(ds, h5py.Dataset):
            return f"the table column /scenarios/{col} is missing"
        if ds.ndim != (2 if _is_char(ds) else 1):
            return f"/scenarios/{col} has shape {ds.shape}, expected one entry per scenario"
        if S is None:
            S = int(ds.shape[0])
            size = _file_size(f)
            if size and S * 16 > size:
                return (f"/scenarios/{col} declares {S} scenarios, more than a file of "
                        f"{size} bytes can hold")
        elif int(ds.shape[0]) != S:
            return (f"/scenarios/{col} has {ds.shape[0]} entries, /scenarios/name {S}; "
                    f"every column has one per scenario")
    for sub in () if columns_only else ("metrics", "params"):
        grp = sc.get(sub)
        if not isinstance(grp, h5py.Group):
            return f"the group /scenarios/{sub} is missing"
        axes = {a: int(grp[a].shape[0]) for a in ("coord", "input")
                if sub == "metrics" and isinstance(grp.get(a), h5py.Dataset)}
        for name, ds in grp.items():
            if not isinstance(ds, h5py.Dataset) or name in axes or \
                    name.removesuffix("_units") in axes:
                continue  # d > 1: the coord/input names and units (metrics.PlantAxes)
            dim = next((a for a in axes if name.endswith(f"_per_{a}")), None)
            want = (S,) if dim is None else (S, axes[dim])
            if ds.shape[:len(want)] != want or (dim is not None and ds.ndim != 2):
                return (f"/scenarios/{sub}/{name} has shape {ds.shape}, expected "
                        f"{want} (one entry per scenario"
                        + (f" and {dim})" if dim else ")"))
    return ""


def file_level(f: h5py.File) -> str:
    """The store level a file was written at (schema 1 files are "full")."""
    level = f.attrs.get("store_level", "full")
    return level.decode() if isinstance(level, bytes) else str(level)


def _is_char(ds: h5py.Dataset) -> bool:
    """A netCDF char array (schema 3 text columns): one-byte chars, (rows, width)."""
    return ds.dtype == np.dtype("S1") and ds.ndim == 2


def text(ds: h5py.Dataset, index: Any = slice(None)) -> Any:
    """Text of a string column, as str (one index) or an object array of str: a char
    array (schema 3) or a fixed- or variable-length string dataset (schema 1 and 2)."""
    if _is_char(ds):
        return decode_text(ds[index])
    info = h5py.check_string_dtype(ds.dtype)
    if info is not None and info.length is None and info.encoding == "utf-8":
        raw = ds[index]  # variable-length: bytes objects, decoded once per distinct value
        return decode_many(raw.ravel()).reshape(raw.shape) if isinstance(raw, np.ndarray) \
            else raw.decode(errors="replace")
    return ds.asstr()[index]


def _strings(ds: h5py.Dataset, index: Any = slice(None)) -> np.ndarray:
    return np.asarray(text(ds, index)).astype(str) if ds.shape[0] else np.zeros(0, str)


@dataclass
class StatusSummary:
    """Counts by status and the (name, status, reason) of every diverged/failed row."""

    study_name: str
    counts: dict[str, int]
    problems: list[tuple[str, str, str]]
    level: str = "full"

    def to_json(self) -> dict[str, int]:
        """The ``status --json`` object: integer counts total, ok, diverged, failed, pending."""
        keys = ("total", "ok", "diverged", "failed", "pending")
        return {k: int(self.counts.get(k, 0)) for k in keys}


def read_status(path: str | Path) -> StatusSummary:
    """Counts by status and the diverged/failed rows of a study file.

    Raises :class:`StoreError` if the file is missing, damaged or not a study file.
    """
    path = Path(path)
    with open_reader(path) as f:
        try:
            sc = f["scenarios"]
            status = _strings(sc["status"])
            names = _strings(sc["name"])
            bad = np.flatnonzero((status == "diverged") | (status == "failed"))
            reasons = _strings(sc["reason"], bad) if bad.size else []
            study_name = str(f.attrs.get("study_name", ""))
            level = file_level(f)
        except (OSError, KeyError) as exc:
            raise DamagedFile(f"{path} is damaged: its scenario table cannot be read "
                              f"({_hdf5_message(exc)}); `fptmpc check {path}` reports what "
                              f"is readable") from None
    counts = {"total": int(status.size)}
    for key in ("ok", "diverged", "failed", "pending"):
        counts[key] = int((status == key).sum())
    problems = [(str(names[i]), str(status[i]), str(r))
                for i, r in zip(bad, reasons, strict=True)]
    return StatusSummary(study_name, counts, problems, level)


# ------------------------------------------------------------------------ check


@dataclass(frozen=True)
class RowProblem:
    """A finished row whose stored data is not what its status claims."""

    index: int
    name: str
    status: str
    problem: str


@dataclass
class CheckReport:
    """What ``fptmpc check`` found: counts, unreadable or non-finite finished rows, and
    problems of the file as a whole."""

    path: str
    schema_version: int
    level: str
    counts: dict[str, int]
    rows: list[RowProblem] = field(default_factory=list)
    file_problems: list[str] = field(default_factory=list)
    rows_checked: int = 0

    @property
    def ok(self) -> bool:
        return not self.rows and not self.file_problems

    def bad_rows(self) -> list[int]:
        return sorted({p.index for p in self.rows})

    def lines(self, limit: int = 20) -> list[str]:
        """Human-readable report lines."""
        c = self.counts
        head = (f"{self.path}: schema {self.schema_version}, level {self.level}: "
                f"{c.get('total', 0)} scenarios (ok {c.get('ok', 0)}, diverged "
                f"{c.get('diverged', 0)}, failed {c.get('failed', 0)}, pending "
                f"{c.get('pending', 0)}); {self.rows_checked} finished rows checked")
        out = [head]
        out += [f"  file: {p}" for p in self.file_problems]
        bad = self.bad_rows()
        if bad:
            out.append(f"  {len(bad)} finished rows are not readable or not finite where "
                       f"their status says they should be:")
            for p in self.rows[:limit]:
                out.append(f"    {p.name} ({p.status}): {p.problem}")
            if len(self.rows) > limit:
                out.append(f"    ... and {len(self.rows) - limit} more")
        if self.ok:
            out.append("  every finished row is readable and finite where it should be")
        return out


#: per-row arrays that must be finite everywhere in an ``ok`` row (summary and full)
_FINITE_WHEN_OK = ("x_nominal", "x_optimized", "x_realized", "v_realized", "force",
                   "force_requested", "acc_desired", "acc_deformed", "acc_realized", "x_plan",
                   "u_plan",
                   "constraint_residual", "solver_status", "solver_iterations",
                   "final_grad_norm", "t", "t_horizon")
#: metrics that an ``ok`` row must have finite
_FINITE_METRICS = tuple(m for m in METRIC_META)


def per_row_datasets(group: h5py.Group, version: int = 2) -> list[str]:
    """Names of the datasets of an /arrays group that have one row per scenario (in
    schema 1 every dataset but ``scenario_index``)."""
    out = []
    for name, obj in group.items():
        if not isinstance(obj, h5py.Dataset) or name in ("scenario_index", "scenario"):
            continue
        if version == 1 or (obj.ndim >= 1 and obj.dims[0].label == "scenario"):
            out.append(name)
    return out


def _blocks(rows: np.ndarray, chunk: int, max_rows: int) -> Iterator[tuple[int, int]]:
    """Contiguous row ranges covering ``rows`` (sorted), each starting at a chunk
    boundary, at most ``max_rows`` (rounded to chunks) long and ending after its last
    row: only the chunks that hold one of ``rows`` are read (a resume's quick check of
    a group's first and last rows reads two small ranges, not the whole array)."""
    if rows.size == 0:
        return
    step = max(chunk, (max_rows // chunk) * chunk)
    i = 0
    while i < rows.size:
        lo = int(rows[i]) // chunk * chunk
        j = int(np.searchsorted(rows, lo + step, side="left"))  # rows[i:j] fit
        hi = int(rows[j - 1]) + 1
        yield lo, hi
        i = j


def check_study(path: str | Path, *, thorough: bool = True, rows: Any = None,
                objects: bool = False) -> CheckReport:
    """Verify every finished row of a study file: its table entries and arrays are
    readable, and an ``ok`` row's trajectories, plans, residuals and metrics are finite.

    ``thorough`` (the default) also opens every object, reads every table dataset and
    checks each row's id against its config's hash.  ``thorough=False`` reads the table
    columns it needs fully but each array only at the first and last
    finished rows of its group (what a resume does after a clean close), and also,
    with ``rows`` (scenario indices), every finished row that shares a chunk of any
    array with one of them (a resume after a killed writer: the rows of its last
    write); ``objects`` adds the opening of every object and the reading of every
    table dataset that ``thorough`` does.
    Raises :class:`StoreError` / :class:`DamagedFile` if the file cannot be opened.
    """
    path = Path(path)
    with open_reader(path) as f:
        version = schema_version(f, path, 1)
        level = file_level(f)
        rep = CheckReport(str(path), version, level, {})
        try:
            if objects and not thorough:  # what the writer writes is read below
                _read_objects(f, rep, large=False)
            extra = None if rows is None else np.unique(np.asarray(rows, dtype=np.int64))
            return _check(f, rep, thorough, extra)
        except (OSError, KeyError, ValueError, TypeError, MemoryError) as exc:
            rep.file_problems.append(f"reading it failed ({type(exc).__name__}: "
                                     f"{_hdf5_message(exc)[:160]})")
            return rep


def _check(f: h5py.File, rep: CheckReport, thorough: bool,
           extra: np.ndarray | None = None) -> CheckReport:
    version, level = rep.schema_version, rep.level
    sc = f["scenarios"]
    try:
        status = _strings(sc["status"])
        names = _strings(sc["name"])
    except (OSError, KeyError) as exc:
        rep.file_problems.append(f"the status/name columns cannot be read "
                                 f"({_hdf5_message(exc)})")
        return rep
    S = status.size
    rep.counts = {"total": S, **{k: int((status == k).sum()) for k in
                                  ("ok", "diverged", "failed", "pending")}}
    if thorough:  # every object and the whole table, and the ids' hashes
        _read_objects(f, rep)
        if f.attrs.get("upgraded_from_schema", 0) != 1:  # ids of an older expansion then
            _check_ids(sc, names, rep)
    unknown = np.flatnonzero(~np.isin(status, STATUS_VALUES))
    if unknown.size:
        i = int(unknown[0])
        rep.file_problems.append(
            f"{unknown.size} rows have a status that is none of "
            f"{', '.join(STATUS_VALUES)} (e.g. {names[i]}: {str(status[i])!r})")
    finished = np.isin(status, FINISHED)
    ok = status == "ok"
    rep.rows_checked = int(finished.sum())

    def problem(i: int, what: str) -> None:
        rep.rows.append(RowProblem(int(i), str(names[i]), str(status[i]), what))

    for col in ("reason", "diverged_step", "wall_time_s", "group", "row"):
        try:
            sc[col][:]
        except (OSError, KeyError) as exc:
            rep.file_problems.append(f"column {col} cannot be read ({_hdf5_message(exc)})")
    metrics = sc.get("metrics")
    for m in (list(metrics) if metrics is not None else []):
        try:
            values = metrics[m][:]
        except OSError as exc:
            for i in np.flatnonzero(finished):
                problem(i, f"metric {m} unreadable ({_hdf5_message(exc)[:60]})")
            continue
        if m in _FINITE_METRICS:
            for i in np.flatnonzero(ok & ~np.isfinite(values)):
                problem(i, f"metric {m} is {values[i]} in an ok row")
    try:
        groups = sc["group"][:]
        rows = sc["row"][:]
    except (OSError, KeyError):
        return rep
    used = {int(g) for g in np.unique(groups[finished]) if g >= 0}
    structure = structure_problems(f, used)
    rep.file_problems += structure
    if level == "metrics" or "arrays" not in f:
        return rep
    damaged_groups = {p.split("/")[2].split(":")[0] for p in structure
                      if p.startswith("/arrays/")}
    for gname, grp in f["arrays"].items():
        if not isinstance(grp, h5py.Group) or not gname.startswith("g") or \
                not gname[1:].isdigit() or gname in damaged_groups:
            continue
        g = int(gname[1:])
        members = np.flatnonzero((groups == g) & finished)
        if members.size == 0:
            continue
        n_rows = int(grp.attrs.get("n_rows", -1))
        outside = members[(rows[members] < 0) | (rows[members] >= n_rows)]
        if outside.size:
            i = int(outside[0])
            rep.file_problems.append(
                f"{outside.size} rows point outside /arrays/{gname} (e.g. {names[i]}: "
                f"row {int(rows[i])} of {n_rows}); the scenario table is damaged")
            continue
        order = np.argsort(rows[members])
        members = members[order]
        member_rows = rows[members]
        all_members, all_rows = members, member_rows
        touched = np.zeros(0, dtype=np.int64)  # group rows of the extra scenario indices
        if extra is not None and extra.size:
            inside = extra[(extra >= 0) & (extra < S)]
            inside = inside[groups[inside] == g]
            touched = np.unique(rows[inside])
        if not thorough:
            keep = np.unique([0, members.size - 1])
            members, member_rows = members[keep], member_rows[keep]
        for gv in ("t_horizon", "time") if version >= 2 else ():
            if gv in grp and grp[gv].dims[0].label != "scenario":
                try:
                    if not np.isfinite(grp[gv][:]).all() and ok[members].any():
                        rep.file_problems.append(f"/arrays/{gname}/{gv} is not finite")
                except OSError as exc:
                    rep.file_problems.append(f"/arrays/{gname}/{gv} unreadable "
                                             f"({_hdf5_message(exc)[:80]})")
        base_members, base_rows = members, member_rows
        for name in per_row_datasets(grp, version):
            ds = grp[name]
            chunk = ds.chunks[0] if ds.chunks else 1
            members, member_rows = base_members, base_rows
            if touched.size:  # every finished row in a chunk that the extra rows touch
                near = np.isin(all_rows // chunk, np.unique(touched // chunk))
                members = np.union1d(base_members, all_members[near])
                members = members[np.argsort(rows[members])]
                member_rows = rows[members]
            row_bytes = ds.dtype.itemsize * int(np.prod(ds.shape[1:], dtype=np.int64))
            max_rows = max(1, (64 << 20) // max(row_bytes, 1))
            for lo, hi in _blocks(member_rows, chunk, max_rows):
                sel = (member_rows >= lo) & (member_rows < hi)
                try:
                    block = ds[lo:hi]
                except OSError as exc:
                    for i in members[sel]:
                        problem(i, f"{name} unreadable ({_hdf5_message(exc)[:60]})")
                    continue
                if name not in _FINITE_WHEN_OK and name != "grad_norm":
                    continue
                who = members[sel][ok[members[sel]]]  # the block's ok rows, all at once
                if who.size == 0:
                    continue
                v = from_stored(name, block[member_rows[sel][ok[members[sel]]] - lo])
                if name == "grad_norm":
                    v = v[..., 0]
                finite = np.isfinite(v).reshape(who.size, -1).all(axis=1)
                for i in who[~finite]:
                    problem(i, f"{name} has non-finite values in an ok row")
    return rep


def group_d(grp: h5py.Group) -> int:
    """Number of plant coordinates of an /arrays group: the length of its ``coord``
    coordinate (d > 1), else 1."""
    ds = grp.get("coord")
    return int(ds.shape[0]) if isinstance(ds, h5py.Dataset) and ds.ndim == 1 else 1


def _coord_len(grp: h5py.Group, dim: str) -> int | None:
    """Length of the group's coordinate ``dim``, None if it is missing or its declared
    size is more than the file stores (a crafted or damaged coordinate)."""
    ds = grp.get(dim)
    if not isinstance(ds, h5py.Dataset) or ds.ndim != 1:
        return None
    n = int(ds.shape[0])
    if ds.chunks is None and n and ds.id.get_storage_size() < n * ds.dtype.itemsize:
        return None  # contiguous coordinates are written in full when the file is made
    return n


def structure_problems(f: h5py.File, groups_used: set[int] | None = None) -> list[str]:
    """What is missing or misshapen in the arrays a finished row needs (empty: nothing).

    For each /arrays group in ``groups_used`` (None: every group the table points to):
    the group exists, its coordinates are there, and every variable its store level keeps
    (fptmpc/store/format.py) exists with shape (n_rows, *coordinate lengths) and its
    dimension names, ``scenario_index`` included.  Reads metadata only (one check per
    dataset, not per row), so it is fast on large files.  Optional arrays
    (:data:`~fptmpc.store.format.OPTIONAL_ARRAYS`) may be absent."""
    version = schema_version(f, f.filename, 1)
    level = file_level(f)
    out: list[str] = []
    if level == "metrics":
        return out
    sc = f["scenarios"]
    if groups_used is None:
        groups_used = {int(g) for g in np.unique(sc["group"][:]) if g >= 0}
    if not groups_used:
        return out
    arrays = f.get("arrays")
    if not isinstance(arrays, h5py.Group):
        return [f"the /arrays group is missing, but the file's level {level!r} keeps the "
                f"rows' arrays there"]
    for g in sorted(groups_used):
        name = f"g{g}"
        grp = arrays.get(name)
        if not isinstance(grp, h5py.Group):
            out.append(f"/arrays/{name} is missing (the table places rows in it)")
            continue
        try:
            n_rows = int(grp.attrs["n_rows"])
        except (KeyError, TypeError, ValueError):
            out.append(f"/arrays/{name} has no n_rows attribute")
            continue
        idx = grp.get("scenario_index")
        if not isinstance(idx, h5py.Dataset) or idx.shape != (n_rows,):
            out.append(f"/arrays/{name}/scenario_index is missing or not of shape ({n_rows},)")
        if version < 2:  # schema 1: one row per scenario in every dataset
            for dname in per_row_datasets(grp, 1):
                if grp[dname].shape[:1] != (n_rows,):
                    out.append(f"/arrays/{name}/{dname} has shape {grp[dname].shape}, "
                               f"expected {n_rows} rows")
            continue
        try:
            glevel = str(grp.attrs["level"])
            float32 = bool(grp.attrs["float32"])
            per_row_nominal = bool(grp.attrs["nominal_per_row"])
        except (KeyError, TypeError, ValueError):
            out.append(f"/arrays/{name} lacks its level/float32/nominal_per_row attributes")
            continue
        d = group_d(grp)
        specs = [(v, True) for v in row_variables(glevel, float32, per_row_nominal, d)] + \
            [(v, False) for v in group_variables(glevel, float32, per_row_nominal, d)]
        lengths: dict[str, int | None] = {}
        for spec, per_row in specs:
            ds = grp.get(spec.name)
            if ds is None and spec.name in OPTIONAL_ARRAYS:
                continue
            if not isinstance(ds, h5py.Dataset):
                out.append(f"/arrays/{name}/{spec.name} is missing")
                continue
            want_dims = (("scenario",) if per_row else ()) + spec.dims
            for d in want_dims:
                if d not in lengths:
                    lengths[d] = n_rows if d == "scenario" else _coord_len(grp, d)
            if any(lengths[d] is None for d in want_dims):
                bad = [d for d in want_dims if lengths[d] is None]
                out.append(f"/arrays/{name}: the coordinate {bad[0]} is missing or damaged")
                continue
            want = tuple(lengths[d] for d in want_dims)
            if ds.shape != want:
                out.append(f"/arrays/{name}/{spec.name} has shape {ds.shape}, expected "
                           f"{want} ({', '.join(want_dims)})")
                continue
            labels = tuple(ds.dims[i].label for i in range(ds.ndim))
            if labels != want_dims:
                out.append(f"/arrays/{name}/{spec.name} has dimensions {labels}, expected "
                           f"{want_dims}")
    return out


#: every value /scenarios/status may hold
STATUS_VALUES = ("ok", "diverged", "failed", "pending")


def _read_objects(f: h5py.File, rep: CheckReport, large: bool = True) -> None:
    """Open every object and read its attributes, and read every dataset of the table
    (/scenarios, /runs) and every small one: damage outside the finished rows' arrays
    (a garbled parameter column) must not pass as a healthy file.  ``large=False`` (after
    a killed writer): of the table only /runs is read, and the arrays' small datasets;
    every object is still opened.  The table columns a writer writes (status, reason,
    metrics, ...) are read by the row check, the others (names, configs, parameters)
    only when the file is created, under a temporary name."""
    problems: list[str] = []

    def walk(grp: h5py.Group, prefix: str) -> None:
        try:
            keys = list(grp.keys())
        except Exception as exc:  # noqa: BLE001 - any failure of the library is damage
            problems.append(f"/{prefix} cannot be listed ({_hdf5_message(exc)[:100]})")
            return
        for key in keys:
            name = f"{prefix}{key}"
            try:
                obj = grp[key]
                dict(obj.attrs)
                small = obj.size * obj.dtype.itemsize < 1 << 20 \
                    if isinstance(obj, h5py.Dataset) else False
                if isinstance(obj, h5py.Dataset) and (
                        (not name.startswith("arrays/") and (large or name.startswith("runs/")))
                        or (small and (large or name.startswith("arrays/")))):
                    obj[()]
            except Exception as exc:  # noqa: BLE001
                problems.append(f"/{name} cannot be read ({_hdf5_message(exc)[:100]})")
                continue
            if isinstance(obj, h5py.Group):
                walk(obj, name + "/")

    walk(f, "")
    if problems:
        more = f" and {len(problems) - 3} more" if len(problems) > 3 else ""
        rep.file_problems.append("; ".join(problems[:3]) + more)


def _check_ids(sc: h5py.Group, names: np.ndarray, rep: CheckReport) -> None:
    """Each row's id must be the hash of its stored config and repeat (the resume key)."""
    from fptmpc.store.inputs import scenario_id

    try:
        ids = _strings(sc["id"])
        configs = _strings(sc["config_json"])
        repeats = sc["repeat"][:]
    except (OSError, KeyError):
        return  # an older layout (no config column): nothing to compare with
    bad = [i for i in range(ids.size)
           if scenario_id(str(configs[i]), int(repeats[i])) != str(ids[i])]
    if bad:
        rep.file_problems.append(
            f"{len(bad)} rows have an id that is not the hash of their stored config (e.g. "
            f"{names[bad[0]]}: {str(ids[bad[0]])!r}); the scenario table was altered")


def check_study_isolated(path: str | Path, *, thorough: bool = True) -> CheckReport:
    """:func:`check_study` in a subprocess: a damaged file can make the HDF5 library
    abort or loop, which here becomes :class:`DamagedFile` with the reason, not a
    crash or a hang of this process.  Timeout 30 s plus 1 s per 20 MB of file."""
    import os
    import subprocess
    import sys

    path = Path(path)
    if not path.exists():
        raise StoreError(f"{path}: no such file; give the .h5 file `fptmpc run` wrote")
    timeout = 30.0 + path.stat().st_size / 20e6
    script = ("import dataclasses, json, sys\n"
              "from fptmpc.store.health import DamagedFile, StoreError\n"
              "from fptmpc.store.read import check_study\n"
              "try:\n"
              "    rep = check_study(sys.argv[1], thorough=sys.argv[2] == '1')\n"
              "except StoreError as exc:\n"
              "    print(json.dumps({'error': str(exc), "
              "'damaged': isinstance(exc, DamagedFile)}))\n"
              "else:\n"
              "    print(json.dumps({'report': dataclasses.asdict(rep)}))\n")
    try:
        res = subprocess.run([sys.executable, "-c", script, str(path), "1" if thorough else
                              "0"], capture_output=True, text=True, timeout=timeout,
                             env={**os.environ, "HDF5_USE_FILE_LOCKING": "FALSE"})
    except subprocess.TimeoutExpired:
        raise DamagedFile(f"{path} is damaged: reading it did not finish within "
                          f"{timeout:.0f} s. If it is a copy, copy it again from the "
                          f"original") from None
    lines = res.stdout.strip().splitlines()
    try:
        out = json.loads(lines[-1]) if res.returncode == 0 and lines else None
    except ValueError:
        out = None
    if out is None:
        err = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
        why = f"it crashed with signal {-res.returncode}" if res.returncode < 0 else \
            err[-1][:200] if err else f"exit code {res.returncode}"
        raise DamagedFile(f"{path} is damaged: the HDF5 library failed while reading it "
                          f"({why}). If it is a copy, copy it again from the original")
    if "error" in out:
        raise (DamagedFile if out["damaged"] else StoreError)(out["error"])
    d = out["report"]
    rows = [RowProblem(**r) for r in d.pop("rows")]
    return CheckReport(**d, rows=rows)


def load_json_attr(f: h5py.File, key: str, default: Any) -> Any:
    raw = f.attrs.get(key)
    if raw is None:
        return default
    try:
        return json.loads(raw.decode() if isinstance(raw, bytes) else raw)
    except (TypeError, ValueError):
        return default



