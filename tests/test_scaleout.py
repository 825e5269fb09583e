"""The batch-block write path (issue 25): workers pack a task's results into one array per
field, the client writes them as hyperslabs.  The files are the ones the per-row path
writes, bit for bit, whatever the batch sizes, the worker count, or a SIGKILL of the
client in the middle of a batch write or of a worker with a batch in flight."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.result import ScenarioResult
from fptmpc.store.block import pack_batch
from fptmpc.store.format import reduce_result
from fptmpc.store.read import open_reader, text
from fptmpc.store.writer import StudyStore
from fptmpc.studies.runner import InProcess, _units, cost_units, open_client, run_study
from fptmpc.studies.spec import parse_study

ROOT = Path(__file__).resolve().parents[1]

GRID = """
[study]
name = "blocks"
[store]
level = "summary"
[base]
T = 0.4
[grid]
"controller.A" = [-3.0, -1.0, -0.3]
"cost.A_x" = [0.1, 0.05]
"cost.alpha_x" = [6.0, 2.0]
bound_x = [100.0, 0.05]       # 0.05 m is below the 0.4 m nominal amplitude: diverges
"""


def study_of(level: str, text_: str = GRID):
    st = parse_study(text_.replace('level = "summary"', f'level = "{level}"'),
                     source="blocks.toml")
    return st, st.expand()


def contents(path: Path) -> dict[str, np.ndarray]:
    """Every dataset of a study file but the run records and measured wall times."""
    out: dict[str, np.ndarray] = {}

    def visit(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset) and not name.startswith("runs") and \
                "wall_time_s" not in name:
            out[name] = obj[()]

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def assert_same_file(a: Path, b: Path) -> None:
    ca, cb = contents(a), contents(b)
    assert ca.keys() == cb.keys()
    for name, va in ca.items():
        vb = cb[name]
        same = np.array_equal(va, vb, equal_nan=va.dtype.kind == "f")
        assert same, name


@pytest.fixture(scope="module")
def results():
    _, sc = study_of("summary")
    return {s.index: run_scenario(s.config) for s in sc}


def odd_rows(sc, results) -> list[tuple[int, ScenarioResult, float]]:
    """The study's results, with rows the store must refuse: a failed run (NaN arrays),
    a misshapen result, an unknown status, a nominal that is not the group's, a long
    reason (clipped)."""
    rows = [(s.index, results[s.index], 0.01 * (s.index + 1)) for s in sc]
    nan = {k: np.full(np.shape(v), np.nan) for k, v in results[0].arrays.items()}
    rows[1] = (1, ScenarioResult("failed", "ValueError: boom", -1, nan,
                                 dict.fromkeys(results[0].metrics, math.nan)), 0.02)
    short = {k: (v[:-1] if k == "x_realized" else v) for k, v in results[2].arrays.items()}
    rows[2] = (2, dataclasses.replace(results[2], arrays=short), 0.03)
    rows[4] = (4, dataclasses.replace(results[4], status="weird"), 0.05)
    other = dict(results[6].arrays)
    other["x_nominal"] = other["x_nominal"] + 1e-3
    rows[6] = (6, dataclasses.replace(results[6], arrays=other), 0.07)
    rows[8] = (8, dataclasses.replace(results[8], reason="é" * 400), 0.09)
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("level", ["summary", "full", "metrics"])
def test_blocks_write_the_files_rows_write_whatever_the_batches(tmp_path, results, level):
    """The same results written row by row (the old path) and as blocks of 1, 5 and all
    rows, arriving out of order and several per write: identical files, refused rows
    recorded as failed the same way."""
    st, sc = study_of(level)
    rows = odd_rows(sc, results)
    ref = tmp_path / "rows.h5"  # the per-row path, rows reduced as the workers did
    reduced = [(i, reduce_result(res, sc[i].config, st.store), w) for i, res, w in rows]
    with StudyStore.open(ref, st, sc) as store:
        refused_rows = store.write(reduced[:10])
        refused_rows += store.write(reduced[10:])
    for size in (1, 5, len(rows)):
        path = tmp_path / f"blocks{size}.h5"
        batches = [pack_batch(rows[a:a + size], {s.index: s.config for s in sc},
                              st.store) for a in range(0, len(rows), size)]
        batches.reverse()  # later rows first: the file must not depend on arrival order
        refused = []
        with StudyStore.open(path, st, sc) as store:
            for k in range(0, len(batches), 3):
                part = batches[k:k + 3]
                refused += store.write([r for b in part for r in b.loose],
                                       [blk for b in part for blk in b.blocks])
        assert sorted(refused) == sorted(refused_rows)
        assert_same_file(ref, path)
    with open_reader(ref) as f:
        status = text(f["scenarios/status"])
        reason = text(f["scenarios/reason"])
    assert status[1] == "failed" and status[4] == "failed"
    assert "boom" in reason[1] and reason[8].endswith("...")
    if level != "metrics":
        assert status[2] == "failed" and "do not match" in reason[2]
        assert status[6] == "failed" and "x_nominal differs" in reason[6]


def test_cost_units_remembered_by_the_fields_they_read():
    for text_ in (GRID, GRID.replace("T = 0.4", "T = 0.4\nN = 8\nsolver.method = \"newton\"")):
        for s in parse_study(text_).expand():
            assert _units(s.config) == cost_units(s.config)


# ------------------------------------------------------------------ real clusters


@pytest.mark.slow
@pytest.mark.cluster
def test_arrays_identical_whatever_the_batch_sizes_and_worker_count(tmp_path):
    """One study run in this process with batches of 1, and on real local Dask clusters
    of 1 and 2 workers with fixed batch sizes and the adaptive sizing: identical files."""
    st, sc = study_of("summary")
    ref = tmp_path / "serial.h5"
    with StudyStore.open(ref, st, sc) as store:
        run_study(sc, store, InProcess(), batch_size=1, write_every_s=0.0)
    runs = [(2, 3), (2, 7), (2, None), (1, 5)]
    for workers in sorted({w for w, _ in runs}):
        with open_client(None, workers) as client:
            for w, size in runs:
                if w != workers:
                    continue
                path = tmp_path / f"w{w}-b{size}.h5"
                with StudyStore.open(path, st, sc) as store:
                    rep = run_study(sc, store, client, batch_size=size)
                assert rep.ran == len(sc) and rep.counts == {"ok": 12, "diverged": 12}
                assert_same_file(ref, path)


KILL_DURING_WRITE = """
import sys, time
import fptmpc.store.writer as W
from fptmpc.store.writer import StudyStore
from fptmpc.studies.runner import InProcess, run_study
from fptmpc.studies.spec import parse_study
st = parse_study({text!r}, source="blocks.toml")
sc = st.expand()
put, calls = W._put_runs, [0]
def slow_put(ds, idx, values):  # the third write stops half way through its arrays
    calls[0] += 1
    if store.rows_written >= 8 and calls[0] % 7 == 0 and "status" not in ds.name:
        print("writing", store.rows_written, flush=True)
        time.sleep(60)
    put(ds, idx, values)
W._put_runs = slow_put
store = StudyStore.open({path!r}, st, sc)
run_study(sc, store, InProcess(), batch_size=4, write_every_s=0.0)
"""


@pytest.mark.slow
@pytest.mark.subprocess
def test_client_killed_during_a_batch_write_loses_no_finished_row(tmp_path):
    """SIGKILL the client while it writes a batch's hyperslabs: every row finished before
    that write stays finished, the half-written batch stays pending, and the resumed file
    equals an uninterrupted run's."""
    st, sc = study_of("summary")
    path = tmp_path / "killed.h5"
    script = KILL_DURING_WRITE.format(text=GRID, path=str(path))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().split()
        assert line and line[0] == "writing", proc.stderr.read()
        before = int(line[1])
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with open_reader(path) as f:
        status = text(f["scenarios/status"])
    done = int((status != "pending").sum())
    assert done == before >= 8  # the rows of every completed write, none of the killed one
    with StudyStore.open(path, st, sc) as store:
        assert len(store.pending()) == len(sc) - done
        rep = run_study(sc, store, InProcess(), batch_size=5)
    assert rep.ran == len(sc) - done
    ref = tmp_path / "ref.h5"
    with StudyStore.open(ref, st, sc) as store:
        run_study(sc, store, InProcess())
    assert_same_file(ref, path)


@pytest.mark.slow
@pytest.mark.cluster
def test_worker_killed_with_a_batch_in_flight_gives_the_uninterrupted_file(tmp_path):
    """SIGKILL a worker process while batches are in flight: its batch runs again
    elsewhere, every row finishes, and the file equals an uninterrupted run's."""
    st, sc = study_of("summary", GRID.replace("T = 0.4", "T = 1.0"))
    ref = tmp_path / "ref.h5"
    with StudyStore.open(ref, st, sc) as store:
        run_study(sc, store, InProcess())
    killed: list[int] = []
    with open_client(None, 2) as client:
        def kill_one(report):
            if not killed:
                victim = sorted(client.run(os.getpid).values())[0]
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        path = tmp_path / "kill.h5"
        with StudyStore.open(path, st, sc) as store:
            rep = run_study(sc, store, client, batch_size=3, on_batch=kill_one)
            assert store.pending() == []
    assert killed and rep.ran == len(sc)
    assert_same_file(ref, path)
