"""The HDF5 study file: one file per study, written only by the client process.

Layout and meaning of every object: ``docs/hdf5-schema.md`` (schema version 3; what each
store level keeps: fptmpc/store/format.py).  The file follows the netCDF-4 data model
(dimension scales with coordinate variables, CF ``units`` and ``long_name``), uses the
HDF5 1.10 format (``libver=("v110", "v110")``) and only the deflate and shuffle filters,
so h5py, the HDF5 command-line tools, netCDF-C and xarray all read it.

All datasets are created at their final size before any result is written; the writer
then switches to SWMR mode, so ``fptmpc status`` can read the file while a run is in
progress.  Each write stores arrays and metrics, flushes, then writes the status column
and flushes again: a row whose status is not ``pending`` is complete.
"""

from __future__ import annotations

import errno
import json
import os
import platform
import socket
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from fptmpc.engine.config import (
    FLAT_AT_DEFAULT_OMITTED,
    config_to_flat,
    field_info,
    plant_coordinates,
)
from fptmpc.engine.result import METRIC_NAMES, ScenarioResult, horizon_count, result_shapes
from fptmpc.store.block import ResultBlock, clip_reason
from fptmpc.store.format import (
    COORD_METRICS,
    FINISHED,
    INPUT_METRICS,
    OPTIONAL_ARRAYS,
    REASON_BYTES,
    SCHEMA,
    SCHEMA_VERSION,
    STATUS_BYTES,
    GroupDims,
    VarSpec,
    decimation,
    decode_text,
    encode_text,
    group_dims,
    group_variables,
    per_coord_metric,
    reduce_array,
    reduce_block,
    row_variables,
    to_stored,
    var_bytes,
    var_shape,
)
from fptmpc.store.health import (
    DamagedFile,
    Journal,
    StoreError,
    WriterLock,
    clear_open_flags,
    describe_holders,
    index_ranges,
    inspect_file,
    processes_holding,
    writer_alive,
)
from fptmpc.store.inputs import ScenarioInput, StoreOptions, StudyInput, study_fingerprint
from fptmpc.store.layout import (
    CONVENTIONS,
    LIBVER,
    RUN_FIELDS,
    ParamColumn,
    PlantAxes,
    Text,
    create_group,
    create_runs,
    create_table,
)
from fptmpc.store.read import (
    check_study,
    file_level,
    open_reader,
    schema_version,
)

__all__ = ["StudyStore", "StoreDiskFull", "MAX_SCENARIO_BYTES", "estimate_scenario_bytes",
           "reproducibility_record"]

#: default largest row (bytes of one scenario's arrays at the chosen level) the store
#: accepts; larger scenarios are recorded as failed when the file is created
MAX_SCENARIO_BYTES = 10**9
#: a resume reads every finished row of files up to this size (larger files: the table
#: and each array's first and last finished rows, unless the last writer died)
THOROUGH_CHECK_BYTES = 1 << 30


class StoreDiskFull(StoreError):
    """The disk filled up while writing; finished rows up to the last flush are kept.

    After it the HDF5 library of this process may crash in its exit clean-up; the
    ``fptmpc run`` command therefore prints its message and exits at once."""


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


# ------------------------------------------------------------------ reproducibility


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return ""


def _git_state() -> tuple[str, int]:
    """(commit, dirty) of the fptmpc checkout this code runs from; ("", -1) if none."""
    import fptmpc

    root = Path(fptmpc.__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return "", -1
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return "", -1
        st = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                             "--untracked-files=no"], capture_output=True, text=True,
                            timeout=5)
        dirty = -1 if st.returncode != 0 else int(bool(st.stdout.strip()))
        return head.stdout.strip(), dirty
    except (OSError, subprocess.SubprocessError):
        return "", -1


def reproducibility_record() -> dict[str, Any]:
    """Software versions, the git commit of the checkout (with a dirty flag: 1 dirty,
    0 clean, -1 unknown / not a checkout), host name and CPU count of this process."""
    commit, dirty = _git_state()
    return {
        "fptmpc_version": _version("fptmpc") or "unknown",
        "python_version": platform.python_version(),
        "numpy_version": np.__version__,
        "scipy_version": _version("scipy"),
        "numba_version": _version("numba"),
        "h5py_version": h5py.__version__,
        "hdf5_version": h5py.version.hdf5_version,
        "dask_version": _version("dask"),
        "distributed_version": _version("distributed"),
        "git_commit": commit,
        "git_dirty": dirty,
        "host": socket.gethostname(),
        "cpu_count": os.cpu_count() or 0,
    }


# ------------------------------------------------------------------------ estimates


def estimate_scenario_bytes(cfg: Any, options: Any = None, *,
                            nominal_per_row: bool = False) -> int:
    """Bytes the file needs for one scenario of config ``cfg`` stored with ``options``
    (a :class:`fptmpc.store.inputs.StoreOptions`; None: the full level), before
    compression: its table row plus its arrays at that level.  Arrays stored once per
    group (time grid, horizon times, a shared nominal) are not counted unless
    ``nominal_per_row`` (then x_nominal is)."""
    options = options or StoreOptions(level="full")
    flat = config_to_flat(cfg)
    table = (8 * (len(flat) + len(METRIC_NAMES) + 6) + REASON_BYTES + STATUS_BYTES
             + 2 * len(json.dumps(flat, sort_keys=True)) + 64)
    if options.level == "metrics":
        return int(table)
    dims = _dims_of(cfg, options)
    rows = row_variables(options.level, options.float32, nominal_per_row, dims.d)
    return int(table + sum(var_bytes(v, dims) for v in rows))


def _dims_of(cfg: Any, options: StoreOptions) -> GroupDims:
    k = decimation(cfg.dt, options.trajectory_step, cfg.dt_h) if options.level == "summary" \
        else 1
    return group_dims(result_shapes(cfg), options.level, k)


# ------------------------------------------------------------------------ the store


@dataclass
class _Group:
    """In-memory view of one /arrays group: its variables and dataset handles."""

    index: int
    dims: GroupDims
    shapes: dict[str, tuple[int, ...]]
    rows: list[VarSpec]
    shared: list[VarSpec]
    datasets: dict[str, h5py.Dataset]
    time: np.ndarray
    t_horizon: np.ndarray
    nominal: np.ndarray | None  # the group's shared x_nominal once known
    committed: bool = True  # False: no finished row yet, so the shared values written so
    # far (time grid, horizon times, nominal) are not known to have reached the disk


class StudyStore:
    """Writer of one study file. Create or resume with :meth:`open`; then :meth:`write`."""

    def __init__(self, path: Path, f: h5py.File, lock: WriterLock, n: int,
                 options: StoreOptions, result_shape_of: dict[int, dict]) -> None:
        self.path = path
        self._f = f
        self._lock = lock
        self.n = n
        self.options = options
        self.level = options.level
        sc = f["scenarios"]
        self._group = sc["group"][:]
        self._row = sc["row"][:]
        self.created = False
        self.rows_written = 0
        self._broken: StoreError | None = None
        self._run_row = -1
        self._groups: dict[int, _Group] = {}
        if "arrays" in f:
            finished = np.isin(self.statuses(), FINISHED)
            for gname, grp in f["arrays"].items():
                g = int(gname[1:])
                self._groups[g] = self._load_group(g, grp, result_shape_of[g])
                self._groups[g].committed = bool(finished[self._group == g].any())
        cols = ("status", "reason", "diverged_step", "wall_time_s")
        self._cols = {c: sc[c] for c in cols}
        self._cols.update({f"metrics/{m}": sc[f"metrics/{m}"] for m in METRIC_NAMES
                           if m in sc["metrics"]})
        #: d > 1: stored per-coordinate metric -> (its dataset, the names along its axis)
        self._per_coord: dict[str, tuple[h5py.Dataset, list[str]]] = {}
        for m in (*COORD_METRICS, *INPUT_METRICS):
            name, dim = per_coord_metric(m)
            if name in sc["metrics"] and dim in sc["metrics"]:
                self._per_coord[m] = (sc[f"metrics/{name}"],
                                      [str(v) for v in _labels(sc["metrics"][dim])])
        self._staging: dict[tuple[str, tuple[int, ...], str], np.ndarray] = {}

    def _load_group(self, g: int, grp: h5py.Group, shapes: dict) -> _Group:
        level = str(grp.attrs["level"])
        k = int(grp.attrs["k"])
        per_row_nominal = bool(grp.attrs["nominal_per_row"])
        dims = group_dims(shapes, level, k)
        rows = [v for v in row_variables(level, bool(grp.attrs["float32"]), per_row_nominal,
                                         dims.d)
                if v.name in grp or v.name not in OPTIONAL_ARRAYS]  # optional: left out
        shared = group_variables(level, bool(grp.attrs["float32"]), per_row_nominal, dims.d)
        nominal = None
        if not per_row_nominal:
            stored = grp["x_nominal"][:]
            nominal = None if np.isnan(stored).all() else stored
        return _Group(g, dims, shapes, rows, shared, {v.name: grp[v.name] for v in rows
                                                      + shared},
                      grp["time"][:], grp["t_horizon"][:], nominal)

    # -------------------------------------------------------------- open / create
    @classmethod
    def open(cls, path: str | Path, study: StudyInput, scenarios: Sequence[ScenarioInput], *,
             overwrite: bool = False, options: StoreOptions | None = None,
             max_scenario_bytes: int = MAX_SCENARIO_BYTES, compression: str = "auto",
             command: str | None = None) -> StudyStore:
        """Create ``path`` for ``study`` or resume it; raises :class:`StoreError`.

        ``options`` (default ``study.store``) sets the store level; resuming a file
        written at another level is refused.  A file of another study (fingerprint
        mismatch) is refused unless ``overwrite``.  One writer per file: a lock next to
        the real file (symlinks resolved) records this process; a live holder is
        named in the refusal.  Scenarios whose arrays at this level exceed
        ``max_scenario_bytes`` are recorded as ``failed`` when the file is created.
        ``compression``: "auto" (measured per array, see ``_AUTO_COMPRESSED``),
        "gzip" (every per-scenario array) or "none".
        """
        options = options or study.store
        if compression not in ("auto", "gzip", "none"):
            raise ValueError(f"compression: must be auto, gzip or none, got {compression!r}")
        path = Path(path)
        real = Path(os.path.realpath(path))
        try:
            real.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreError(f"{path}: cannot create the directory {real.parent} "
                             f"({exc.strerror}); choose a writable place with -o") from None
        lock = WriterLock(real, command).acquire()
        created = False
        try:
            fingerprint = study_fingerprint(scenarios)
            if real.exists() and not overwrite:
                _check_existing(path, real, study, fingerprint, options, lock)
            else:
                _refuse_live_writers(path, real)
                _create(real, study, scenarios, fingerprint, options, max_scenario_bytes,
                        compression)
                created = True
            f = _open_writer(path, real)
            try:
                shapes = _group_result_shapes(f, scenarios)
                store = cls(path, f, lock, len(scenarios), options, shapes)
                store.created = created
                store._start_run(command or lock.command)
                f.swmr_mode = True
                f.flush()
                lock.journal("idle")  # from here on a killed writer's journal is usable
            except BaseException:
                f.close()
                raise
            return store
        except BaseException as exc:
            if created and real.exists():
                real.unlink()
            lock.release(remove=True)
            if isinstance(exc, OSError) and _is_disk_full(exc):
                raise StoreDiskFull(f"{path}: disk full while creating the file; free "
                                    f"space and rerun") from None
            if isinstance(exc, (OSError, KeyError, RuntimeError)) and \
                    not isinstance(exc, StoreError):  # the library met damage it reports
                raise StoreError(f"{path}: the HDF5 library failed on it ({_one(exc)}); "
                                 f"`fptmpc check {path}` reports what is readable. To run "
                                 f"the study afresh, write to a new file with -o NEW.h5"
                                 ) from None
            raise

    def _start_run(self, command: str) -> None:
        """Append this run to /runs (before SWMR mode, which allows no resizing)."""
        runs = self._f["runs"]
        n = runs["start"].shape[0]
        pending = len(self.pending())
        for k in range(n):  # runs that died without closing (SIGKILL, power loss)
            if decode_text(runs["outcome"][k]) == "running":
                # this process holds the writer lock, so that run has ended; it finished
                # what was pending at its start and no longer was at the next run's start
                after = int(runs["pending_at_start"][k + 1]) if k + 1 < n else pending
                runs["outcome"][k] = encode_text(["killed"], runs["outcome"].shape[1])[0]
                runs["completed"][k] = max(0, int(runs["pending_at_start"][k]) - after)
        for name in (*RUN_FIELDS, "run"):
            runs[name].resize(n + 1, axis=0)
        rec = reproducibility_record()
        values = {"start": _now(), "end": "", "mode": "fresh" if self.created else "resumed",
                  "outcome": "running", "pending_at_start": pending,
                  "completed": 0, "store_level": self.level, "pid": os.getpid(),
                  "command": command[:250], **{k: rec[k] for k in rec if k in RUN_FIELDS}}
        runs["run"][n] = n
        for name, value in values.items():
            kind = RUN_FIELDS[name][0]
            runs[name][n] = encode_text([value], kind.width)[0] if isinstance(kind, Text) \
                else value
        self._run_row = n

    def _end_run(self, f: h5py.File, outcome: str) -> None:
        if self._run_row < 0:
            return
        runs = f["runs"]
        runs["end"][self._run_row] = encode_text([_now()], runs["end"].shape[1])[0]
        runs["outcome"][self._run_row] = encode_text([outcome], runs["outcome"].shape[1])[0]
        runs["completed"][self._run_row] = self.rows_written

    def close(self, outcome: str = "finished") -> None:
        """Record the run's end, flush and close the file, remove the lock.

        If the file cannot be closed (a full disk: HDF5 cannot flush its metadata) it
        stays open and the lock stays held; call ``close`` again after freeing space.
        A process that exits instead leaves a file that the next run resumes."""
        if self._f is not None:
            f = self._f
            try:
                self._end_run(f, outcome)
                f.flush()
            except (OSError, RuntimeError):
                pass  # e.g. the disk is still full: finished rows' statuses are on disk
            try:
                f.close()
            except (OSError, RuntimeError):
                return
            self._f = None
        self._lock.release(remove=True)

    @property
    def is_open(self) -> bool:
        """True while the HDF5 file is open (also after a close that a full disk made fail)."""
        return self._f is not None

    def __enter__(self) -> StudyStore:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None:
            self.close("finished")
            return
        discard = self.created and self.rows_written == 0
        outcome = ("disk-full" if self._broken is not None or isinstance(exc, StoreDiskFull)
                   else "interrupted" if issubclass(exc_type, KeyboardInterrupt) else "failed")
        self.close(outcome)
        if discard:  # a fresh file that received nothing: leave nothing behind
            try:
                Path(os.path.realpath(self.path)).unlink()
            except OSError:
                pass

    # ------------------------------------------------------------------ queries
    def statuses(self) -> np.ndarray:
        """(S,) str array of row statuses."""
        return decode_text(self._f["scenarios/status"][:]).astype(str)

    def pending(self) -> list[int]:
        """Row indices that are not finished (status ``pending``)."""
        return [int(i) for i in np.flatnonzero(self.statuses() == "pending")]

    def finished_count(self) -> int:
        return int(np.isin(self.statuses(), FINISHED).sum())

    # ------------------------------------------------------------------ writing
    def write(self, rows: list[tuple[int, ScenarioResult, float]],
              blocks: Sequence[ResultBlock] = ()) -> list[tuple[int, str]]:
        """Write finished rows ``(index, result, wall_time_s)`` and batch ``blocks``
        (:class:`fptmpc.store.block.ResultBlock`, packed on the workers): arrays and
        metrics, flush, then status/reason/diverged_step/wall time, flush.

        A block is written as one hyperslab per field and run of consecutive rows.
        Returns ``(index, status it came with)`` for each row recorded as ``failed``
        instead because it did not fit the file (see ``_conform``; the reason is stored).
        Raises :class:`StoreDiskFull` if the disk fills up (rows whose status was not
        yet written stay pending and are recomputed by the next run)."""
        if not rows and not blocks:
            return []
        if self._broken is not None:
            raise self._broken
        # the journal names the rows this write touches before any of it reaches the
        # file, and "idle" once both flushes are done: a resume after a kill in between
        # verifies those rows' chunks (:func:`_check_existing`)
        touched = [np.asarray([i for i, _, _ in rows], dtype=np.int64)] + \
            [b.index for b in blocks]
        self._lock.journal("writing", index_ranges(np.concatenate(touched)))
        try:
            refused = self._write(rows, blocks)
            self._lock.journal("idle")
            return refused
        except (OSError, RuntimeError) as exc:  # h5py raises RuntimeError from flush
            if not _is_disk_full(exc):
                raise
            self._broken = StoreDiskFull(
                f"{self.path}: disk full after {self.finished_count_safe()} finished rows; "
                f"free space and rerun the same command to resume")
            raise self._broken from None

    def write_blocks(self, blocks: Sequence[ResultBlock]) -> list[tuple[int, str]]:
        """:meth:`write` of batch blocks only."""
        return self.write([], blocks)

    def finished_count_safe(self) -> int:
        try:
            return self.finished_count()
        except OSError:
            return -1

    def _write(self, rows: list[tuple[int, ScenarioResult, float]],
               blocks: Sequence[ResultBlock] = ()) -> list[tuple[int, str]]:
        f = self._f
        statuses: list[tuple[np.ndarray, np.ndarray]] = []  # (indices, status chars)
        refused = self._write_rows(rows, statuses) if rows else []
        blocks = [b for b in blocks if len(b)]
        if blocks:
            refused += self._write_blocks(blocks, statuses)
        f.flush()
        if statuses:
            idx = np.concatenate([i for i, _ in statuses])
            chars = np.concatenate([c for _, c in statuses])
            order = np.argsort(idx, kind="stable")
            _put_runs(self._cols["status"], idx[order], chars[order])
        f.flush()
        self.rows_written += sum(len(i) for i, _ in statuses)
        return refused

    def _write_rows(self, rows: list[tuple[int, ScenarioResult, float]],
                    statuses: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[int, str]]:
        """The per-row path: arrays and table of ``rows`` (not their status, which is
        appended to ``statuses``)."""
        rows = sorted(rows, key=lambda r: r[0])
        checked = [(idx, self._conform(idx, res), wall) for idx, res, wall in rows]
        refused = [(idx, res.status)
                   for (idx, res, _), (_, kept, _) in zip(rows, checked, strict=True)
                   if kept.status != res.status]
        by_group: dict[int, list[tuple[int, ScenarioResult]]] = {}
        for idx, res, _ in checked:
            g = int(self._group[idx])
            if g >= 0:
                by_group.setdefault(g, []).append((int(self._row[idx]), res))
        for g, items in by_group.items():
            grp = self._groups[g]
            for r0, chunk in _runs(items):
                for spec in grp.rows:
                    ds = grp.datasets[spec.name]
                    src_shape = grp.shapes[spec.source]
                    if chunk[0][1].stored_as is not None or any(
                            res.stored_as is not None for _, res in chunk):
                        block = self._block(spec.name, var_shape(spec, grp.dims), spec.dtype,
                                            len(chunk))
                        for j, (_, res) in enumerate(chunk):
                            block[j] = res.arrays[spec.name] if res.stored_as is not None \
                                else to_stored(spec, reduce_array(spec, res.arrays[spec.source],
                                                                  grp.dims.k))
                    elif spec.reduce == "all" and spec.dtype == "float64":
                        block = self._block(spec.name, src_shape, "float64", len(chunk))
                        for j, (_, res) in enumerate(chunk):
                            block[j] = res.arrays[spec.source]
                    else:  # stack the sources once, reduce the whole block
                        src = self._block(spec.source, src_shape, "float64", len(chunk))
                        for j, (_, res) in enumerate(chunk):
                            src[j] = res.arrays[spec.source]
                        block = reduce_block(spec, src, grp.dims.k)
                    ds[r0:r0 + len(chunk)] = block
        table = list(enumerate(checked))
        cols = self._cols
        for m in METRIC_NAMES:
            if f"metrics/{m}" in cols:
                self._put(cols[f"metrics/{m}"], table, np.array(
                    [float(res.metrics.get(m, np.nan)) for _, res, _ in checked]))
        for m, (ds, labels) in self._per_coord.items():
            self._put(ds, table, np.array(
                [[float(res.metrics.get(f"{m}[{c}]", np.nan)) for c in labels]
                 for _, res, _ in checked], dtype=np.float64).reshape(len(checked), len(labels)))
        self._put(cols["reason"], table, encode_text(
            [_clip(res.reason or "") for _, res, _ in checked], REASON_BYTES))
        self._put(cols["diverged_step"], table, np.array(
            [int(res.diverged_step) for _, res, _ in checked], dtype=np.int64))
        self._put(cols["wall_time_s"], table, np.array([float(w) for _, _, w in checked]))
        statuses.append((np.array([idx for idx, _, _ in checked], dtype=np.int64),
                         encode_text([res.status for _, res, _ in checked], STATUS_BYTES)))
        return refused

    def _write_blocks(self, blocks: Sequence[ResultBlock],
                      statuses: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[int, str]]:
        """The block path: the checks of :meth:`_conform` made per block and group on
        whole arrays, then, for all ``blocks`` together, one hyperslab per field and run
        of consecutive rows (the status is appended to ``statuses``).  Rows that do not
        fit are stored as ``failed`` (NaN arrays, the reason), as the per-row path
        stores them."""
        refused: list[tuple[int, str]] = []
        table: list[tuple[ResultBlock, np.ndarray, np.ndarray, np.ndarray]] = []
        pieces: dict[int, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {}
        for block in blocks:
            idx, n = block.index, len(block)
            why = np.full(n, "", dtype=object)  # a refusal's reason per row ("" = kept)
            groups = self._group[idx]
            members = {int(g): np.flatnonzero(groups == g)
                       for g in np.unique(groups[groups >= 0])} if self.level != "metrics" \
                else {}
            for g, sel in members.items():
                self._check_block_group(self._groups[g], block, sel, why)
            bad = np.flatnonzero(why != "")
            status, reason, diverged = block.status, block.reason, block.diverged_step
            if bad.size:
                status, reason, diverged = status.copy(), reason.copy(), diverged.copy()
                status[bad] = encode_text(["failed"], STATUS_BYTES)[0]
                reason[bad] = encode_text([_clip(str(why[j])) for j in bad], REASON_BYTES)
                diverged[bad] = -1
                refused += [(int(idx[j]), decode_text(block.status[j])) for j in bad]
            table.append((block, status, reason, diverged))
            for g, sel in members.items():
                grp = self._groups[g]
                nan_rows = np.flatnonzero(np.isin(sel, bad))
                values = {}
                for spec in grp.rows:
                    if nan_rows.size == sel.size:  # arrays of another shape or level
                        v = to_stored(spec, np.full((sel.size, *var_shape(spec, grp.dims)),
                                                    np.nan))
                    else:
                        v = block.arrays[spec.name] if sel.size == n else \
                            block.arrays[spec.name][sel]
                        if nan_rows.size:
                            v = v.copy()
                            v[nan_rows] = to_stored(spec, np.full(v.shape[1:], np.nan))
                    values[spec.name] = v
                pieces.setdefault(g, []).append((self._row[idx[sel]], values))
        # every block of a group in one write per run of consecutive rows: blocks that
        # continue each other are joined, the others written where they are (no copy)
        for g, parts in pieces.items():
            grp = self._groups[g]
            for spec in grp.rows:
                _put_parts(grp.datasets[spec.name], [(r, v[spec.name]) for r, v in parts])
        cols = self._cols
        index = [b.index for b, _, _, _ in table]

        def put(ds: h5py.Dataset, values: list[np.ndarray]) -> None:
            _put_parts(ds, list(zip(index, values, strict=True)))

        def metric(b: ResultBlock, name: str) -> np.ndarray:
            return b.metrics[name] if name in b.metrics else np.full(len(b), np.nan)

        for m in METRIC_NAMES:
            if f"metrics/{m}" in cols:
                put(cols[f"metrics/{m}"], [metric(b, m) for b, _, _, _ in table])
        for m, (ds, labels) in self._per_coord.items():
            put(ds, [np.stack([metric(b, f"{m}[{c}]") for c in labels], axis=1)
                     .reshape(len(b), len(labels)) for b, _, _, _ in table])
        put(cols["reason"], [r for _, _, r, _ in table])
        put(cols["diverged_step"], [d for _, _, _, d in table])
        put(cols["wall_time_s"], [b.wall for b, _, _, _ in table])
        idx, order = _merged_order(index)
        statuses.append((idx, _merged([s for _, s, _, _ in table], order)))
        return refused

    def _check_block_group(self, grp: _Group, block: ResultBlock, sel: np.ndarray,
                           why: np.ndarray) -> None:
        """Fill ``why[sel]`` for rows of group ``grp`` that do not fit it: another store
        level or sampling, other shapes, or values the group stores once (time grid,
        horizon times, shared nominal) that differ from it."""
        arrays = block.arrays
        if tuple(block.stored_as) != (self.level, grp.dims.k):
            why[sel] = (f"result arrays do not match result_shapes: reduced for the store "
                        f"level {block.stored_as[0]!r} (step {block.stored_as[1]}), the file "
                        f"keeps {self.level!r} (step {grp.dims.k})")
            return
        bad = [f"{spec.name} {arrays[spec.name].shape[1:] if spec.name in arrays else ()} "
               f"!= {want}" for spec in grp.rows
               if spec.name not in arrays or arrays[spec.name].shape[1:] != (
                   want := var_shape(spec, grp.dims))]
        if bad:
            why[sel] = f"result arrays do not match result_shapes: {'; '.join(bad)}"
            return
        t, th = (arrays[name] if arrays[name].shape[0] == 1 else arrays[name][sel]
                 for name in ("t", "t_horizon"))  # one row: the same for every row
        if not grp.committed:  # the first row (in index order) with a whole time grid
            for j in range(sel.size):
                self._commit_shared_values(grp, t[min(j, len(t) - 1)],
                                           th[min(j, len(th) - 1)])
                if grp.committed:
                    break
        for j in _disagreeing(t, grp.time, sel.size):
            why[sel[j]] = "t differs from the time grid of its array group (stored once " \
                          "per group)"
        for j in _disagreeing(th, grp.t_horizon, sel.size):
            if not why[sel[j]]:
                why[sel[j]] = "t_horizon differs from the horizon times of its array group"
        spec = next((v for v in grp.shared if v.name == "x_nominal"), None)
        if spec is None:
            return
        xn = arrays["x_nominal"][sel].astype(spec.dtype, copy=False)
        start = 0
        if grp.nominal is None:  # the first row with a finite nominal sets it
            ok = [j for j in range(sel.size) if not why[sel[j]]]
            first = next((j for j in ok if np.isfinite(xn[j]).all()), None)
            if first is None:
                return
            grp.datasets["x_nominal"][:] = xn[first]
            grp.nominal = xn[first].copy()
            start = first + 1
        agree = _agree_rows(xn[start:], grp.nominal)
        for j in np.flatnonzero(~agree) + start:
            if not why[sel[j]]:
                why[sel[j]] = "x_nominal differs from the nominal shared by its array group"

    def _conform(self, idx: int, res: ScenarioResult) -> ScenarioResult:
        """``res``, or a ``failed`` result if it does not fit the file: arrays of other
        shapes than result_shapes, an unknown status, or values that the file stores
        once per group (time grid, horizon times, shared nominal) differing from it."""
        g = int(self._group[idx])
        status = res.status if res.status in FINISHED else "failed"
        if g < 0:
            if status != res.status:
                return ScenarioResult("failed", f"unknown status {res.status!r}: "
                                      f"{res.reason}", -1, {}, dict(res.metrics))
            return res
        grp = self._groups[g]
        if res.stored_as is not None:  # reduced where it was computed (a Dask worker)
            if res.stored_as != (self.level, grp.dims.k):
                bad = [f"reduced for the store level {res.stored_as[0]!r} (step "
                       f"{res.stored_as[1]}), the file keeps {self.level!r} (step "
                       f"{grp.dims.k})"]
            else:
                bad = [f"{spec.name} {np.shape(res.arrays.get(spec.name))} != {want}"
                       for spec in grp.rows
                       if np.shape(res.arrays.get(spec.name)) != (want := var_shape(spec,
                                                                                 grp.dims))]
        else:
            bad = [f"{name} {np.shape(res.arrays.get(name))} != {shape}"
                   for name, shape in grp.shapes.items()
                   if name not in res.arrays or np.shape(res.arrays[name]) != shape]
        reason = ""
        if bad:
            reason = f"result arrays do not match result_shapes: {'; '.join(bad)}"
        elif status != res.status:
            reason = f"unknown status {res.status!r}: {res.reason}"
        else:
            reason = self._shared_mismatch(grp, res)
        if not reason:
            return res
        arrays = {name: np.full(shape, np.nan) for name, shape in grp.shapes.items()}
        return ScenarioResult("failed", reason, -1, arrays, dict(res.metrics))

    def _shared_mismatch(self, grp: _Group, res: ScenarioResult) -> str:
        k = grp.dims.k
        reduced = res.stored_as is not None
        t = np.asarray(res.arrays["t"], dtype=np.float64)
        t = t if reduced else t[::k]
        if not grp.committed:
            self._commit_shared(grp, res, t)
        if not _agrees(t, grp.time):
            return "t differs from the time grid of its array group (stored once per group)"
        if not _agrees(np.asarray(res.arrays["t_horizon"], dtype=np.float64), grp.t_horizon):
            return "t_horizon differs from the horizon times of its array group"
        spec = next((v for v in grp.shared if v.name == "x_nominal"), None)
        if spec is None:
            return ""
        xn = np.asarray(res.arrays["x_nominal"]).astype(spec.dtype) if reduced else \
            reduce_array(spec, res.arrays["x_nominal"], k).astype(spec.dtype)
        if grp.nominal is None:
            if np.isfinite(xn).all():
                grp.datasets["x_nominal"][:] = xn
                grp.nominal = xn
            return ""
        if not _agrees(xn, grp.nominal):
            return "x_nominal differs from the nominal shared by its array group"
        return ""

    def _commit_shared(self, grp: _Group, res: ScenarioResult, t: np.ndarray) -> None:
        """(Re)write a group's shared values from its first result of this run.

        Until a row of the group is finished, what an earlier run wrote there may not
        have reached the disk (after ENOSPC a late-allocated dataset reads back as zeros,
        not NaN), so it is not compared against: it is written again, and the status
        flush of the rows that follow makes it durable."""
        self._commit_shared_values(grp, t, np.asarray(res.arrays["t_horizon"],
                                                      dtype=np.float64))

    def _commit_shared_values(self, grp: _Group, t: np.ndarray, th: np.ndarray) -> None:
        """:meth:`_commit_shared` from a time grid ``t`` and horizon times ``th``."""
        if t.shape != grp.time.shape or th.shape != grp.t_horizon.shape or not (
                np.isfinite(t).all() and np.isfinite(th).all()):
            return  # a failed result without a time grid: wait for one that has it
        self._f[f"arrays/g{grp.index}/time"][:] = t
        grp.datasets["t_horizon"][:] = th
        grp.time, grp.t_horizon, grp.nominal = t.copy(), th.copy(), None
        grp.committed = True

    def _block(self, name: str, shape: tuple[int, ...], dtype: str, k: int) -> np.ndarray:
        """A reused (k, *shape) staging buffer (fresh large buffers per write cost more
        in page faults than the copy itself)."""
        key = (name, shape, dtype)
        buf = self._staging.get(key)
        if buf is None or buf.shape[0] < k:
            buf = np.empty((max(k, 2 * (0 if buf is None else buf.shape[0])), *shape),
                           dtype=dtype)
            self._staging[key] = buf
        return buf[:k]

    @staticmethod
    def _put(ds: h5py.Dataset, table: list, values: np.ndarray) -> None:
        """Write ``values`` (one per row of ``table``) in runs of consecutive indices."""
        items = [(idx, k) for k, (idx, _, _) in table]
        for i0, run in _runs(items):
            ks = [k for _, k in run]
            ds[i0:i0 + len(run)] = values[ks[0]:ks[-1] + 1]


def _agrees(values: np.ndarray, reference: np.ndarray) -> bool:
    """True if ``values`` equals ``reference`` (to 1e-12 relative) wherever it is finite."""
    if values.shape != reference.shape:
        return False
    if np.array_equal(values, reference):  # the usual case, and the fast one
        return True
    fin = np.isfinite(values)
    if not fin.any():
        return True
    a, b = values[fin].astype(np.float64), reference[fin].astype(np.float64)
    tol = 1e-12 if reference.dtype == np.float64 else 1e-6
    return bool(np.allclose(a, b, rtol=tol, atol=tol * float(np.max(np.abs(b)) or 1.0)))


def _merged_order(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
    """The concatenated row indices of ``parts``, ascending, and the order that sorts
    them (None: already ascending)."""
    rows = parts[0] if len(parts) == 1 else np.concatenate(parts)
    if rows.size < 2 or bool((np.diff(rows) > 0).all()):
        return rows, None
    order = np.argsort(rows, kind="stable")
    return rows[order], order


def _merged(parts: list[np.ndarray], order: np.ndarray | None) -> np.ndarray:
    """``parts`` concatenated along their first axis, in ``order`` (from
    :func:`_merged_order`)."""
    out = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return out if order is None else out[order]


def _disagreeing(values: np.ndarray, reference: np.ndarray, n: int) -> np.ndarray:
    """Rows (of ``n``) whose ``values`` differ from ``reference`` (:func:`_agrees`);
    ``values`` of one row stand for all ``n``."""
    agree = _agree_rows(values, reference)
    if values.shape[0] == 1 and n != 1:
        return np.arange(n) if not agree[0] else np.zeros(0, dtype=np.int64)
    return np.flatnonzero(~agree)


def _agree_rows(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """:func:`_agrees` of every row of ``values`` (rows, *reference.shape) at once."""
    n = values.shape[0]
    if values.shape[1:] != reference.shape:
        return np.zeros(n, dtype=bool)
    if n == 0:
        return np.ones(0, dtype=bool)
    same = (values == reference).reshape(n, -1).all(axis=1)
    for j in np.flatnonzero(~same):  # NaN (failed runs) or a true difference: rare
        same[j] = _agrees(values[j], reference)
    return same


def _runs(items: list[tuple[int, Any]]):
    """Split (row, item) pairs into runs of consecutive rows (sorted by row)."""
    items = sorted(items, key=lambda t: t[0])
    start = 0
    for k in range(1, len(items) + 1):
        if k == len(items) or items[k][0] != items[k - 1][0] + 1:
            yield items[start][0], items[start:k]
            start = k


def _one(exc: BaseException, limit: int = 160) -> str:
    """``exc`` as a short one-line text."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:limit]


def _is_disk_full(exc: BaseException) -> bool:
    return getattr(exc, "errno", None) == errno.ENOSPC or "No space left" in str(exc) or \
        "errno = 28" in str(exc)


_clip = clip_reason


def _put_runs(ds: h5py.Dataset, index: np.ndarray, values: np.ndarray) -> None:
    """``ds[index[j]] = values[j]`` as one hyperslab per run of consecutive indices
    (``index`` ascending)."""
    if index.size == 0:
        return
    if index.size == 1 or int(index[-1]) - int(index[0]) == index.size - 1:
        _put_slab(ds, int(index[0]), values)  # one run: the usual case
        return
    cuts = np.flatnonzero(np.diff(index) != 1) + 1
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, index.size], strict=True):
        _put_slab(ds, int(index[a]), values[a:b])


def _put_slab(ds: h5py.Dataset, i0: int, values: np.ndarray) -> None:
    """``ds[i0:i0 + len(values)] = values`` through the low-level HDF5 calls that h5py's
    ``__setitem__`` makes for an array of the selection's shape (the same conversion by
    the HDF5 library, the same bytes), without its per-call selection parsing: that was
    a third of the client's CPU per write."""
    val = np.asarray(values, order="C")
    shape = ds.id.shape  # one library call (h5py's ds.shape and ds.ndim make several)
    if val.ndim != len(shape) or val.shape[1:] != shape[1:] or \
            val.dtype.fields is not None or val.dtype.kind == "O" or val.size == 0 or \
            i0 + len(val) > shape[0]:
        ds[i0:i0 + len(val)] = val  # anything unusual: h5py's own path (and its errors)
        return
    fspace = ds.id.get_space()
    fspace.select_hyperslab((i0,) + (0,) * (val.ndim - 1), val.shape)
    ds.id.write(h5py.h5s.create_simple(val.shape), fspace, val)


def _put_parts(ds: h5py.Dataset, parts: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Write ``parts`` ``(index, values)`` (each ``index`` ascending, the parts'
    index sets disjoint) as :func:`_put_runs` of all of them together would, copying
    only where consecutive parts continue each other (one hyperslab for both)."""
    parts = sorted((p for p in parts if p[0].size), key=lambda p: int(p[0][0]))
    k = 0
    while k < len(parts):
        j = k + 1
        while j < len(parts) and int(parts[j][0][0]) == int(parts[j - 1][0][-1]) + 1:
            j += 1
        if j == k + 1:
            _put_runs(ds, *parts[k])
        else:
            _put_runs(ds, np.concatenate([p[0] for p in parts[k:j]]),
                      np.concatenate([p[1] for p in parts[k:j]]))
        k = j


# ------------------------------------------------------------------- opening helpers


def _stored_options(f: h5py.File) -> dict:
    """The [store] options the file was created with ({} if not recorded)."""
    try:
        return dict(json.loads(str(f.attrs.get("store_options", "{}"))))
    except (ValueError, TypeError):
        return {}


def _toml(value: Any) -> str:
    return "(none: the horizon step)" if value is None else \
        ("true" if value else "false") if isinstance(value, bool) else f"{value:g}"


def _refuse_live_writers(path: Path, real: Path) -> None:
    """Refuse if any local process has the file open for writing (any path or link)."""
    holders = processes_holding(real) or []
    writers = [h for h in holders if h.writing]
    if writers:
        raise StoreError(f"{path}: another process is writing this file "
                         f"({describe_holders(writers)}); wait for it to finish or stop it")


def _refuse_read_only(path: Path, real: Path) -> None:
    """A file without write permission is not written, even by root (it was made
    read-only on purpose)."""
    mode = real.stat().st_mode
    if not mode & 0o222 or not os.access(real, os.W_OK):
        raise StoreError(f"{path}: the file is read-only (mode {mode & 0o777:o}); make it "
                         f"writable (chmod u+w {path}) and rerun to resume, or write "
                         f"elsewhere with -o")


def _open_writer(path: Path, real: Path) -> h5py.File:
    _refuse_read_only(path, real)
    try:
        # no chunk cache: whole chunks go to the file as they are written, without a copy
        # into the cache first (the per-row arrays are not compressed at the summary level)
        return h5py.File(real, "r+", libver=LIBVER, locking="best-effort", rdcc_nbytes=0)
    except OSError as exc:
        text = str(exc)
    if not os.access(real, os.W_OK):
        raise StoreError(f"{path}: the file is read-only; make it writable (chmod u+w "
                         f"{path}) and rerun to resume, or write elsewhere with -o")
    holders = [h for h in (processes_holding(real) or [])]
    if "lock" in text.lower() or holders:
        who = describe_holders(holders) or "another process"
        raise StoreError(f"{path}: the file is open in another process ({who}); close it "
                         f"there (e.g. study.close() in a notebook) and rerun to resume. "
                         f"Find the holders with `fuser -v {path}` or `lsof {path}`. "
                         f"Finished results in the file are safe")
    if "already open for write" in text:
        raise StoreError(f"{path}: marked open for writing by a writer this machine cannot "
                         f"see; if no run writes it any more, clear the mark with "
                         f"`h5clear -s {path}` and rerun to resume")
    raise DamagedFile(f"{path} is damaged: the HDF5 library cannot open it for writing "
                      f"({text[:160]}); `fptmpc check {path}` reports what is readable")


def _check_existing(path: Path, real: Path, study: StudyInput, fingerprint: str,
                    options: StoreOptions, lock: WriterLock) -> None:
    """Refuse to resume a file that is not this study's, at another level, damaged, or
    possibly written by a live process; clear a verifiably dead writer's open flags."""
    try:
        header = inspect_file(real)
    except DamagedFile as exc:
        raise StoreError(f"{exc}. To run the study afresh, write to a new file with "
                         f"-o NEW.h5") from None
    _refuse_read_only(path, real)
    _refuse_live_writers(path, real)
    if header.open_flags:
        prev = lock.previous
        alive = writer_alive(prev) if prev else False
        if alive is None:
            raise StoreError(
                f"{path}: still marked open for writing by pid {prev.pid} on host "
                f"{prev.host} (started {prev.started}), which this machine cannot check; if "
                f"that run has ended, clear the mark with `h5clear -s {path}` and rerun")
        if alive:
            raise StoreError(f"{path}: still being written by {prev.describe()}; wait for "
                             f"it to finish or stop it")
    try:
        with open_reader(real, study_only=False) as f:
            schema = f.attrs.get("schema")
            version = schema_version(f, path)
            old_name = f.attrs.get("study_name", "?")
            old_fp = f.attrs.get("study_fingerprint", "")
            upgraded = _upgraded_from(f) == 1
            level = file_level(f)
            kept = _stored_options(f)
    except DamagedFile as exc:
        raise StoreError(f"{exc}. To run the study afresh, write to a new file with "
                         f"-o NEW.h5") from None
    except (OSError, KeyError, RuntimeError) as exc:  # garbled metadata past the header
        raise StoreError(f"{path} is damaged: the HDF5 library cannot read its attributes "
                         f"({_one(exc)}); `fptmpc check {path}` reports what is readable. "
                         f"To run the study afresh, write to a new file with -o NEW.h5"
                         ) from None
    if schema != SCHEMA:
        raise StoreError(f"{path}: exists and is not an fptmpc study file; choose another "
                         f"output file with -o, or move that file away")
    if version != SCHEMA_VERSION:
        raise StoreError(f"{path}: written with schema version {version}; convert it with "
                         f"`fptmpc upgrade {path}`, then rerun to resume it")
    if old_fp != fingerprint and upgraded:
        raise StoreError(
            f"{path}: was upgraded from schema 1; its scenarios were expanded by an older "
            f"fptmpc, so this version cannot resume it. Run the study into a new file "
            f"with -o NEW.h5")
    if old_fp != fingerprint:
        raise StoreError(
            f"{path}: holds a different study ({old_name!r}, fingerprint {old_fp[:12]}) than "
            f"{study.source} ({study.name!r}, fingerprint {fingerprint[:12]}); resuming "
            f"needs the same study. Use --overwrite to replace the file or -o to write "
            f"elsewhere")
    if level != options.level:
        raise StoreError(
            f"{path}: was written at store level {level!r}; this run asks for "
            f"{options.level!r} ([store] level or --store). Rerun with --store {level} to "
            f"resume it, or write the new level to another file with -o")
    for key, toml in (("trajectory_step", "trajectory_step"), ("float32", "float32")):
        if key in kept and kept[key] != getattr(options, key):
            raise StoreError(
                f"{path}: was written with [store] {toml} = {_toml(kept[key])}; this run "
                f"asks for {_toml(getattr(options, key))}. Set [store] {toml} = "
                f"{_toml(kept[key])} to resume it, or write to another file with -o")
    report = check_study(real, **_resume_check(header.open_flags, header.size,
                                               lock.previous_journal))
    if report.file_problems:
        raise StoreError(
            f"{path}: {report.file_problems[0]}; see `fptmpc check {path}`. To run the "
            f"study afresh, write to a new file with -o NEW.h5")
    if report.rows:
        first = report.rows[0]
        raise StoreError(
            f"{path}: {len(report.bad_rows())} finished rows cannot be read back or are not "
            f"finite (e.g. {first.name}: {first.problem}); see `fptmpc check {path}`. "
            f"To run the study afresh, write to a new file with -o NEW.h5")
    if header.open_flags and not clear_open_flags(real):
        raise StoreError(f"{path}: marked open by a writer that died and the mark could not "
                         f"be cleared; run `h5clear -s {path}` and rerun to resume")


def _resume_check(open_flags: int, size: int, journal: Journal | None) -> dict[str, Any]:
    """How a resume checks the file (the keywords of :func:`check_study`).

    A file of at most :data:`THOROUGH_CHECK_BYTES` is read whole.  Otherwise the quick
    check reads the table and each group's first and last finished rows, which suffices
    after a clean close.  After a writer died (the file still marked open), only the
    chunks that its last write may have left inconsistent can differ from that: the
    writer records in its journal which rows a write touches before the write starts and
    that it is done after both flushes (:meth:`StudyStore.write`), so when its journal
    is usable (written on this host during this boot: a kill, not a machine crash, and
    a writer that got as far as writing) the check adds every finished row sharing a
    chunk with those rows, and every object and table dataset of the file; without a
    usable journal it reads every finished row."""
    if size <= THOROUGH_CHECK_BYTES:
        return {"thorough": True}
    usable = journal is not None and journal.usable_here()
    if open_flags and not usable:
        return {"thorough": True}
    rows = _journal_rows(journal) if usable and journal.state == "writing" else None
    return {"thorough": False, "rows": rows, "objects": bool(open_flags)}


def _journal_rows(journal: Journal) -> np.ndarray:
    """The scenario indices of a journal's ranges."""
    parts = [np.arange(a, b, dtype=np.int64) for a, b in journal.ranges]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def _group_result_shapes(f: h5py.File, scenarios: Sequence[ScenarioInput]) -> dict[int, dict]:
    groups = f["scenarios/group"][:]
    out: dict[int, dict] = {}
    for s in scenarios:
        g = int(groups[s.index])
        if g >= 0 and g not in out:
            out[g] = {k: tuple(v) for k, v in result_shapes(s.config).items()}
    return out


# ------------------------------------------------------------------------ creating


def _param_columns(flat: list[dict[str, Any]], scenarios: Sequence[ScenarioInput]
                   ) -> list[ParamColumn]:
    """Every parameter column of the study: the union of the scenarios' flat keys (a plant's
    parameters exist only where that plant is used), in first-seen order; rows without a
    key get NaN, -1, false or "" (units and meaning from the first scenario that has it)."""
    kinds: dict[str, tuple[type, Any]] = {}
    for fl, s in zip(flat, scenarios, strict=True):
        for key, value in fl.items():
            if key not in kinds:
                typ = (bool if isinstance(value, bool) else int if isinstance(value, int)
                       else float if isinstance(value, float) else tuple
                       if isinstance(value, list) else str)
                kinds[key] = (typ, s.config)
    out = []
    for key, (typ, first) in kinds.items():
        fill = {float: float("nan"), int: -1, bool: False, str: "", tuple: []}[typ]
        if key in FLAT_AT_DEFAULT_OMITTED:  # left out of a row's flat dict at its default
            fill = field_info(key).default
        values = [fl.get(key, fill) for fl in flat]
        if typ is float:
            data = np.asarray(values, dtype=np.float64)
        elif typ is int:
            data = np.asarray(values, dtype=np.int64)
        elif typ is bool:
            data = np.asarray(values, dtype=np.int8)
        else:
            data = np.array([json.dumps(v) if typ is tuple else v for v in values], dtype=object)
        info = field_info(key, first)
        out.append(ParamColumn(key, data, info.unit, info.doc or key, typ is bool))
    return out


def _signature(cfg: Any, options: StoreOptions) -> tuple:
    """Scenarios with equal signatures share an /arrays group: equal shapes at the level,
    equal time grid (dt, sampling) and equal horizon start times."""
    shapes = result_shapes(cfg)
    dims = _dims_of(cfg, options)
    return (tuple(sorted(shapes.items())), dims, float(cfg.dt), _span(cfg))


def _span(cfg: Any) -> int:
    """Controller steps between horizon starts."""
    return cfg.steps_per_interval * (1 if cfg.chaining == "first-interval" else cfg.N - 2)


def _create(path: Path, study: StudyInput, scenarios: Sequence[ScenarioInput], fingerprint: str,
            options: StoreOptions, max_row_bytes: int, compression: str) -> None:
    """Write the complete, empty study file to a temporary name, then rename it."""
    tmp = path.with_name(f".{path.name}.creating-{os.getpid()}")
    S = len(scenarios)
    rec = reproducibility_record()
    created = _now()
    group = np.full(S, -1, np.int64)
    row = np.full(S, -1, np.int64)
    members: list[Sequence[ScenarioInput]] = []
    failed: dict[int, str] = {}
    if options.level != "metrics":
        sig_group: dict[tuple, int] = {}
        for s in scenarios:  # array groups by signature, in order of first appearance
            sig = _signature(s.config, options)
            if sig not in sig_group:
                sig_group[sig] = len(members)
                members.append([])
            members[sig_group[sig]].append(s)
        kept = []
        for ms in members:
            dims = _dims_of(ms[0].config, options)
            need = sum(var_bytes(v, dims) for v in row_variables(
                options.level, options.float32, _nominal_varies(ms), dims.d))
            if need > max_row_bytes:  # recorded as failed: never computed, never stored
                reason = (f"too large to store: {need / 1e6:.4g} MB of arrays per scenario "
                          f"at store level {options.level!r} exceeds the limit of "
                          f"{max_row_bytes / 1e6:.4g} MB (raise it with --max-scenario-bytes, "
                          f"choose a coarser [store] level, or shorten T / lower N)")
                failed.update({s.index: reason for s in ms})
                continue
            for r, s in enumerate(ms):
                group[s.index], row[s.index] = len(kept), r
            kept.append(ms)
        members = kept
    try:
        with h5py.File(tmp, "w", libver=LIBVER) as f:
            a = f.attrs
            a["Conventions"] = CONVENTIONS
            a["title"] = f"fptmpc study {study.name}"
            a["source"] = f"fptmpc {rec['fptmpc_version']}"
            a["history"] = f"{created} created by fptmpc {rec['fptmpc_version']}"
            a["schema"] = SCHEMA
            a["schema_version"] = SCHEMA_VERSION
            a["created"] = created
            a["study_name"] = study.name
            a["study_description"] = study.description
            a["study_source"] = str(study.source)
            a["study_text"] = study.text
            a["study_fingerprint"] = fingerprint
            a["axes"] = json.dumps(study.axes)
            a["store_level"] = options.level
            a["store_options"] = json.dumps({"level": options.level,
                                             "trajectory_step": options.trajectory_step,
                                             "float32": options.float32})
            for k, v in rec.items():
                a[k] = v
            flat = [config_to_flat(s.config) for s in scenarios]
            create_table(
                f, names=[s.name for s in scenarios], ids=[s.id for s in scenarios],
                config_jsons=[s.config_json for s in scenarios],
                repeats=[s.repeat for s in scenarios], group=group, row=row,
                status=["failed" if s.index in failed else "pending" for s in scenarios],
                reasons=[failed.get(s.index, "") for s in scenarios],
                params=_param_columns(flat, scenarios), metric_names=METRIC_NAMES,
                units=_plant_units(scenarios[0].config) if scenarios else None,
                plant=_plant_axes(scenarios))
            if options.level != "metrics":
                arrays = f.create_group("arrays")
                for g, ms in enumerate(members):
                    cfg = ms[0].config
                    H = horizon_count(cfg.n_steps, cfg.steps_per_interval, cfg.N, cfg.chaining)
                    create_group(arrays, g, names=[m.name for m in ms],
                                 indices=[m.index for m in ms], dims=_dims_of(cfg, options),
                                 dt=float(cfg.dt),
                                 t_horizon=np.arange(H, dtype=np.float64) * _span(cfg) * cfg.dt,
                                 level=options.level, float32=options.float32,
                                 nominal_per_row=_nominal_varies(ms), compression=compression,
                                 units=_plant_units(cfg), omit=_never_filled(ms),
                                 plant=_plant_axes(ms))
            create_runs(f)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _plant_units(cfg: Any) -> dict[str, str]:
    """The exact plant's units of position and force (m and N for the paper's Duffing)."""
    units = cfg.exact.units_of()
    return {"x": units["x"], "u": units["u"]}


def _plant_axes(scenarios: Sequence[ScenarioInput]) -> PlantAxes | None:
    """The ``coord``/``input`` names and units of the scenarios' plant when it has d > 1
    coordinates (the first scenario's; a study whose scenarios differ in their plant's
    names is refused by studies.spec.check_store_level), else None."""
    if not scenarios:
        return None
    cfg = scenarios[0].config
    coords, inputs = plant_coordinates(cfg)
    if len(coords) <= 1:
        return None
    units = cfg.exact.units_of()
    return PlantAxes(tuple(coords), tuple(inputs), tuple(units.get(c, "") for c in coords),
                     tuple(units.get(u, "") for u in inputs))


def _labels(ds: h5py.Dataset) -> list[str]:
    return [v.decode() if isinstance(v, bytes) else str(v) for v in ds[:]]


def _nominal_varies(members: Sequence[ScenarioInput]) -> bool:
    return len({m.config.nominal for m in members}) > 1


def _never_filled(members: Sequence[ScenarioInput]) -> tuple[str, ...]:
    """Optional arrays that are NaN by construction for every member of a group: the
    certificate arrays when no member has ``solver.certificate`` on."""
    if any(bool(m.config.solver.certificate) for m in members):
        return ()
    return OPTIONAL_ARRAYS


def _upgraded_from(f: h5py.File) -> int:
    """The schema a file was first written in if ``fptmpc upgrade`` converted it
    (``upgraded_from_schema``), else 0."""
    try:
        return int(f.attrs.get("upgraded_from_schema", 0))
    except (TypeError, ValueError):
        return -1

