"""Batch blocks: a task's results packed on the worker into one array per field.

A Dask task runs a batch of scenarios; :func:`pack_batch` turns its results into
:class:`ResultBlock` s, each holding the batch's rows (scenario indices ascending) of one
array shape as contiguous arrays in the file's stored form (the store level's
reductions and dtypes, fptmpc/store/format.py), plus the table's columns (status and
reason already encoded as the file's char arrays, diverged step, wall time, every metric
as a column).  The client then writes one hyperslab per field and run of consecutive
rows (:meth:`fptmpc.store.writer.StudyStore.write_blocks`), with no per-scenario
Python work.  The values are the ones the per-row path stores, bit for bit.

Results that do not fit a block (arrays of other shapes than the config's, an unknown
status) travel as ``loose`` rows ``(index, ScenarioResult, wall_s)`` and take the
per-row path, which records why they were refused.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fptmpc.store.format import (
    FINISHED,
    REASON_BYTES,
    STATUS_BYTES,
    decimation,
    encode_text,
    reduce_array,
    row_variables,
    to_stored,
)

__all__ = ["ResultBlock", "Batch", "pack_batch", "clip_reason"]


def clip_reason(text: str, limit: int = REASON_BYTES) -> str:
    """``text`` clipped to ``limit`` UTF-8 bytes, ending in "..." when clipped."""
    raw = text.encode()
    if len(raw) <= limit:
        return text
    return raw[:limit - 3].decode(errors="ignore") + "..."


@dataclass
class ResultBlock:
    """Rows of one batch with equal array shapes, one array per field.

    ``index`` (n,) int64 scenario indices, ascending; ``status`` (n, STATUS_BYTES) and
    ``reason`` (n, REASON_BYTES) netCDF char arrays; ``diverged_step`` (n,) int64;
    ``wall`` (n,) float64 [s]; ``metrics`` name -> (n,) float64 (per-coordinate copies
    as ``"name[coord]"``; NaN where a row lacks it); ``arrays`` stored name -> (n, *row
    shape) in the stored dtype, with x_nominal per row, and ``t`` (sampled) and
    ``t_horizon`` for the group checks: (n, len) or, when every row has the same values,
    (1, len); ``stored_as`` = (level, k).
    """

    index: np.ndarray
    status: np.ndarray
    reason: np.ndarray
    diverged_step: np.ndarray
    wall: np.ndarray
    metrics: dict[str, np.ndarray]
    arrays: dict[str, np.ndarray]
    stored_as: tuple[str, int]

    def __len__(self) -> int:
        return int(self.index.shape[0])


@dataclass
class Batch:
    """What one task returns: its blocks, the rows that did not fit one, and per-status
    counts and the summed wall time [s] of all its rows (for progress and sizing)."""

    blocks: list[ResultBlock] = field(default_factory=list)
    loose: list[tuple[int, Any, float]] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0

    def __len__(self) -> int:
        return sum(len(b) for b in self.blocks) + len(self.loose)

    @property
    def indices(self) -> list[int]:
        out = [int(i) for b in self.blocks for i in b.index]
        return out + [int(i) for i, _, _ in self.loose]


def pack_batch(rows: list[tuple[int, Any, float]], configs: dict[int, Any],
               options: Any) -> Batch:
    """Pack ``rows`` ``(index, ScenarioResult, wall_s)`` of configs ``configs[index]``
    for a file of ``options`` (StoreOptions) into a :class:`Batch`."""
    from fptmpc.engine.result import result_shapes

    batch = Batch()
    batch.counts = dict(Counter(res.status for _, res, _ in rows))
    batch.wall_s = float(sum(w for _, _, w in rows if math.isfinite(w)))
    level = options.level
    kinds: dict[tuple, list[tuple[int, Any, float, int]]] = {}
    for idx, res, wall in sorted(rows, key=lambda r: r[0]):
        cfg = configs[idx]
        if res.status not in FINISHED:
            batch.loose.append((idx, res, wall))
            continue
        if level == "metrics":
            kinds.setdefault(("metrics",), []).append((idx, res, wall, 1))
            continue
        shapes = result_shapes(cfg)
        if any(np.shape(res.arrays.get(n)) != s for n, s in shapes.items()):
            batch.loose.append((idx, res, wall))
            continue
        k = decimation(cfg.dt, options.trajectory_step, cfg.dt_h) if level == "summary" \
            else 1
        key = (tuple(sorted(shapes.items())), k, int(getattr(cfg, "d", 1)))
        kinds.setdefault(key, []).append((idx, res, wall, k))
    for key, members in kinds.items():
        batch.blocks.append(_block(members, options, None if key == ("metrics",) else key[2]))
    return batch


def _block(members: list[tuple[int, Any, float, int]], options: Any,
           d: int | None) -> ResultBlock:
    n = len(members)
    results = [m[1] for m in members]
    k = members[0][3]
    names: dict[str, None] = {}
    for res in results:
        names.update(dict.fromkeys(res.metrics))
    metrics = {m: np.array([float(res.metrics.get(m, np.nan)) for res in results],
                           dtype=np.float64) for m in names}
    arrays: dict[str, np.ndarray] = {}
    if d is not None:
        for spec in row_variables(options.level, options.float32, nominal_per_row=True, d=d):
            first = to_stored(spec, reduce_array(spec, results[0].arrays[spec.source], k))
            out = np.empty((n, *first.shape), dtype=first.dtype)
            out[0] = first
            for j in range(1, n):
                out[j] = to_stored(spec, reduce_array(spec, results[j].arrays[spec.source], k))
            arrays[spec.name] = out
        for name, step in (("t", k), ("t_horizon", 1)):
            rows = [np.asarray(r.arrays[name], dtype=np.float64)[::step] for r in results]
            same = all(np.array_equal(v, rows[0]) for v in rows[1:])  # the usual case
            arrays[name] = np.stack(rows[:1] if same else rows)
    return ResultBlock(
        index=np.array([m[0] for m in members], dtype=np.int64),
        status=encode_text([r.status for r in results], STATUS_BYTES),
        reason=encode_text([clip_reason(r.reason or "") for r in results], REASON_BYTES),
        diverged_step=np.array([int(r.diverged_step) for r in results], dtype=np.int64),
        wall=np.array([float(m[2]) for m in members], dtype=np.float64),
        metrics=metrics, arrays=arrays, stored_as=(options.level, k))
