"""The writer's journal (fptmpc/store/health.py ``Journal``): a resume after a killed
writer checks the rows of the writer's last write and their chunks instead of rereading
every finished row, and still finds what a kill can leave behind."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

import fptmpc.store.writer as W
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.block import pack_batch
from fptmpc.store.health import (
    JOURNAL_BYTES,
    JOURNAL_OFFSET,
    Journal,
    StoreError,
    boot_id,
    index_ranges,
    lock_path,
    read_lock_record,
)
from fptmpc.store.read import check_study, open_reader, text
from fptmpc.store.writer import StudyStore
from fptmpc.studies.runner import InProcess, run_study
from fptmpc.studies.spec import parse_study

TEXT = '[study]\nname = "jr"\nrepeats = 16\n[store]\nlevel = "summary"\n[base]\nT = 0.4\n'
#: rows per chunk of every per-row array in these tests' files
CHUNK = 4


@pytest.fixture(scope="module")
def result():
    return run_scenario(parse_study(TEXT, source="jr.toml").expand()[0].config)


def small_chunks(monkeypatch) -> None:
    import fptmpc.store.layout as L

    monkeypatch.setattr(L, "chunks_for", lambda n, shape, itemsize: (min(n, CHUNK), *shape)
                        if n and all(shape) else None)


def journal_on_disk(path: Path) -> Journal | None:
    with open(lock_path(path), "rb") as fh:
        fh.seek(JOURNAL_OFFSET)
        return Journal.decode(fh.read(JOURNAL_BYTES + 64))


def write_blocks(store: StudyStore, st, sc, result, rows) -> None:
    configs = {s.index: s.config for s in sc}
    store.write_blocks(pack_batch([(i, result, 0.1) for i in rows], configs, st.store).blocks)


def test_journal_entries_round_trip_and_refuse_damage():
    j = Journal("writing", ((0, 5), (9, 12)), socket.gethostname(), boot_id())
    raw = j.encode()
    assert Journal.decode(raw + b"  old entry left behind") == j and j.usable_here()
    assert Journal.decode(raw.replace(b"writing", b"idle...")) is None  # crc
    assert Journal.decode(b"x" + raw[1:]) is None and Journal.decode(b"") is None
    assert not Journal("opening", (), j.host, j.boot).usable_here()
    assert not Journal("idle", (), j.host, "another boot").usable_here()
    assert not Journal("idle", (), "another-host", j.boot).usable_here()
    many = Journal("writing", tuple((3 * i, 3 * i + 1) for i in range(5000)), j.host, j.boot)
    merged = Journal.decode(many.encode())
    assert len(many.encode()) <= JOURNAL_BYTES and merged.ranges[0][0] == 0
    assert merged.ranges[-1][1] == 3 * 4999 + 1  # fewer, wider ranges: more rows checked
    covered = {i for a, b in merged.ranges for i in range(a, b)}
    assert covered >= {3 * i for i in range(5000)}
    assert index_ranges(np.array([7, 3, 4, 5, 9, 4])) == ((3, 6), (7, 8), (9, 10))
    assert index_ranges(np.zeros(0, np.int64)) == ()


def test_resume_check_keywords():
    big = W.THOROUGH_CHECK_BYTES + 1
    here = Journal("writing", ((10, 16),), socket.gethostname(), boot_id())
    idle = Journal("idle", (), here.host, here.boot)
    assert W._resume_check(1, 100, here) == {"thorough": True}  # a small file: all of it
    assert W._resume_check(1, big, None) == {"thorough": True}
    assert W._resume_check(1, big, Journal("writing", here.ranges, here.host, "old")) == \
        {"thorough": True}  # another boot: writes in the page cache may be lost
    kw = W._resume_check(1, big, here)
    assert kw["thorough"] is False and kw["objects"] is True
    assert kw["rows"].tolist() == list(range(10, 16))
    assert W._resume_check(1, big, idle) == {"thorough": False, "rows": None, "objects": True}
    assert W._resume_check(0, big, None) == {"thorough": False, "rows": None,
                                             "objects": False}
    assert W._resume_check(0, big, here)["rows"].tolist() == list(range(10, 16))


def test_check_reads_every_finished_row_of_the_chunks_given(tmp_path, result, monkeypatch):
    small_chunks(monkeypatch)
    st, sc = parse_study(TEXT, source="jr.toml"), None
    sc = st.expand()
    path = tmp_path / "c.h5"
    with StudyStore.open(path, st, sc) as store:
        write_blocks(store, st, sc, result, range(16))
    with h5py.File(path, "r+") as f:
        assert f["arrays/g0/x_realized"].chunks[0] == CHUNK
        f["arrays/g0/x_realized"][6] = np.nan  # chunk [4, 8): not a first or last row
    assert check_study(path, thorough=False).ok
    assert check_study(path, thorough=False, rows=[5]).bad_rows() == [6]  # same chunk
    assert check_study(path, thorough=False, rows=[8, 9]).ok  # the next chunk
    assert check_study(path, thorough=False, rows=[4], objects=True).bad_rows() == [6]
    assert check_study(path).bad_rows() == [6]


def test_the_writer_journals_each_write(tmp_path, result, monkeypatch):
    st = parse_study(TEXT, source="jr.toml")
    sc = st.expand()
    path = tmp_path / "w.h5"
    seen = []
    with StudyStore.open(path, st, sc) as store:
        assert journal_on_disk(path).state == "idle"
        assert read_lock_record(lock_path(path)).pid == os.getpid()
        inner = store._write
        monkeypatch.setattr(store, "_write", lambda rows, blocks: (
            seen.append(journal_on_disk(path)), inner(rows, blocks))[1])
        write_blocks(store, st, sc, result, [3, 4, 5, 9])
        assert journal_on_disk(path).state == "idle"
    assert seen[0].state == "writing" and seen[0].ranges == ((3, 6), (9, 10))
    assert seen[0].usable_here()
    assert not lock_path(path).exists()


KILL = """
import os, signal, sys
import fptmpc.store.layout as L
import fptmpc.store.writer as W
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.block import pack_batch
from fptmpc.studies.spec import parse_study
L.chunks_for = lambda n, shape, itemsize: (min(n, {chunk}), *shape) if n and all(shape) \\
    else None
st = parse_study({text!r}, source="jr.toml")
sc = st.expand()
res = run_scenario(sc[0].config)
configs = {{s.index: s.config for s in sc}}
put = W._put_runs
def dying_put(ds, idx, values):  # the third write dies in its first array
    if store.rows_written >= 10:
        os.kill(os.getpid(), signal.SIGKILL)
    put(ds, idx, values)
W._put_runs = dying_put
store = W.StudyStore.open({path!r}, st, sc)
for rows in (range(0, 5), range(5, 10), range(10, 16)):
    store.write_blocks(pack_batch([(i, res, 0.1) for i in rows], configs, st.store).blocks)
"""


@pytest.mark.slow
@pytest.mark.subprocess
def test_resume_after_a_killed_write_checks_its_chunks_and_gives_the_same_file(
        tmp_path, result, monkeypatch):
    """SIGKILL the writer in the middle of a write: its journal names that write's rows;
    the resume (as for a large file) checks those rows' chunks, finds a damaged finished
    row there, and otherwise resumes to the file of an uninterrupted run."""
    small_chunks(monkeypatch)
    st = parse_study(TEXT, source="jr.toml")
    sc = st.expand()
    path = tmp_path / "k.h5"
    proc = subprocess.run([sys.executable, "-c", KILL.format(chunk=CHUNK, text=TEXT,
                                                             path=str(path))],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    j = journal_on_disk(path)
    assert j.state == "writing" and j.ranges == ((10, 16),) and j.usable_here()
    with open_reader(path) as f:
        status = text(f["scenarios/status"])
    assert (status[:10] == "ok").all() and (status[10:] == "pending").all()
    damaged = tmp_path / "d.h5"
    for src, dst in ((path, damaged), (lock_path(path), lock_path(damaged))):
        shutil.copy(src, dst)
    monkeypatch.setattr(W, "THOROUGH_CHECK_BYTES", 0)  # as for a file of many GB
    calls = []
    real_check = W.check_study
    monkeypatch.setattr(W, "check_study", lambda p, **kw: (calls.append(kw),
                                                           real_check(p, **kw))[1])
    with h5py.File(damaged, "r", swmr=True, locking=False) as f:
        ds = f["arrays/g0/force"]  # a finished row in chunk [8, 12), as raw bytes
        info = ds.id.get_chunk_info_by_coord((8, 0))
        row = ds.dtype.itemsize * ds.shape[1]
    with open(damaged, "r+b") as fh:
        fh.seek(info.byte_offset + row)
        fh.write(np.full(row // 8, np.nan).tobytes())
    with pytest.raises(StoreError, match="1 finished rows cannot be read back"):
        StudyStore.open(damaged, st, sc)
    assert calls[-1]["thorough"] is False and calls[-1]["rows"].tolist() == list(range(10, 16))
    with StudyStore.open(path, st, sc) as store:
        assert calls[-1]["objects"] is True and len(store.pending()) == 6
        run_study(sc, store, InProcess(), run_fn=lambda cfg: result)
    ref = tmp_path / "ref.h5"
    with StudyStore.open(ref, st, sc) as store:
        run_study(sc, store, InProcess(), run_fn=lambda cfg: result)
    from tests.test_scaleout import assert_same_file

    assert_same_file(ref, path)
