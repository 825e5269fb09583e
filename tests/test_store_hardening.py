"""Store and CLI hardening (issue 24): the structure a finished row needs is checked by
`fptmpc check` and by a resume (N2); a second upgrade keeps the first backup (N3); a
file garbled past its header is answered at once, without a lock left (N4); the study
file is read bounded (N6); crafted files get one line from every command (N8); -o names
the file system cannot hold (N9); a lock record whose PID an unrelated process now has
is stale (N10); SIGHUP stops a run like SIGTERM (N12); upgrade of a current file is 0."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.cli import main
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.health import LockRecord, StoreError, lock_path, writer_alive
from fptmpc.store.read import check_study
from fptmpc.store.upgrade import upgrade_file
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import MAX_STUDY_BYTES, StudyError, load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]
TEXT = '[study]\nname = "hard"\nrepeats = 4\n[store]\nlevel = "full"\n[base]\nT = 0.3\n'
FIXTURE_V1 = ROOT / "tests" / "data" / "schema1_study.h5"


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    """A full-level file of 4 scenarios, 3 of them finished."""
    st = parse_study(TEXT, source="hard.toml")
    sc = st.expand()
    res = run_scenario(sc[0].config)
    path = tmp_path_factory.mktemp("hard") / "good.h5"
    with StudyStore.open(path, st, sc) as store:
        store.write([(i, res, 0.1) for i in (0, 1, 2)])
    return path


def _reopen(path: Path) -> None:
    st = parse_study(TEXT, source="hard.toml")
    StudyStore.open(path, st, st.expand()).close()


def _copy(good: Path, tmp_path: Path, name: str, tamper) -> Path:
    path = tmp_path / f"{name}.h5"
    shutil.copy(good, path)
    with h5py.File(path, "r+") as f:
        tamper(f)
    return path


def _wrong_shape(f: h5py.File) -> None:
    data = f["arrays/g0/x_realized"][:, :-1]
    del f["arrays/g0/x_realized"]
    f["arrays/g0"].create_dataset("x_realized", data=data)


def _huge_status(f: h5py.File) -> None:
    del f["scenarios/status"]
    f["scenarios"].create_dataset("status", shape=(2**40,), chunks=(1024,),
                                  dtype=h5py.string_dtype("utf-8", 8))


def _huge_array(f: h5py.File) -> None:
    n = f["arrays/g0/x_plan"].shape[0]
    del f["arrays/g0/x_plan"]
    f["arrays/g0"].create_dataset("x_plan", shape=(n, 2**30, 8), chunks=(1, 1024, 8),
                                  dtype="f8", fillvalue=np.nan)


STRUCTURE = {
    "no-arrays": (lambda f: f.__delitem__("arrays"), "/arrays group is missing"),
    "no-group": (lambda f: f["arrays"].__delitem__("g0"), "/arrays/g0 is missing"),
    "no-metrics": (lambda f: f["scenarios"].__delitem__("metrics"),
                   "/scenarios/metrics is missing"),
    "wrong-shape": (_wrong_shape, "x_realized has shape"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(STRUCTURE))
def test_check_and_resume_see_a_missing_or_misshapen_structure(good, tmp_path, case, capsys):
    tamper, words = STRUCTURE[case]
    path = _copy(good, tmp_path, case, tamper)
    try:
        rep = check_study(path)
        assert not rep.ok and words in " ".join(rep.file_problems)
    except StoreError as exc:  # the table itself is incomplete: refused at the open
        assert words in str(exc)
    assert main(["check", str(path)]) in (1, 2)  # 1: problems found, 2: refused
    text = capsys.readouterr()
    assert words in text.out + text.err and "Traceback" not in text.err
    with pytest.raises(StoreError, match="|".join([words.replace("/", "."), "damaged"])):
        _reopen(path)  # never skips the rows as finished
    assert not lock_path(path).exists()


def test_structure_check_reads_metadata_only(good, tmp_path, monkeypatch):
    """A big file stays fast: the structure check reads no per-row dataset."""
    from fptmpc.store import read

    reads = []
    real = h5py.Dataset.__getitem__

    def spy(self, key):
        if self.name.startswith("/arrays/") and self.ndim >= 2:
            reads.append(self.name)
        return real(self, key)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    with h5py.File(good, "r") as f:
        assert read.structure_problems(f) == []
    assert reads == []


CRAFTED = {
    "version-two": lambda f: f.attrs.__setitem__("schema_version", "two"),
    "huge-status": _huge_status,
    "no-metrics": STRUCTURE["no-metrics"][0],
    "huge-array": _huge_array,
}


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_crafted_files_get_one_line_from_every_command(good, tmp_path, case, capsys):
    path = _copy(good, tmp_path, case, CRAFTED[case])
    out = tmp_path / "figs"
    for argv in (["status", str(path)], ["check", str(path)], ["summary", str(path)],
                 ["figures", str(path), "-o", str(out)], ["upgrade", str(path)]):
        t0 = time.monotonic()
        rc = main(argv)
        text = capsys.readouterr()
        assert "Traceback" not in text.err, (argv, text.err)
        if argv[0] == "check" or (argv[0] == "status" and case != "huge-array"):
            assert rc != 0, (argv, rc, text)  # (a command that reads nothing damaged is 0)
        assert time.monotonic() - t0 < 30
    if case != "huge-array":
        with pytest.raises((ValueError, KeyError)):
            with open_study(path) as study:
                study.to_dataframe()
    with pytest.raises(StoreError):
        _reopen(path)
    assert not lock_path(path).exists()


def test_a_file_garbled_past_its_header_is_answered_at_once(good, tmp_path):
    path = tmp_path / "garbled.h5"
    shutil.copy(good, path)
    with open(path, "r+b") as fh:
        fh.seek(4096)
        fh.write(np.random.default_rng(7).bytes(20_000))
    t0 = time.monotonic()
    with pytest.raises(StoreError) as err:
        _reopen(path)
    assert time.monotonic() - t0 < 2.0
    assert "\n" not in str(err.value)
    assert not lock_path(path).exists()


@pytest.mark.slow
def test_a_second_upgrade_keeps_the_first_backup(tmp_path, capsys):
    path = tmp_path / "old.h5"
    shutil.copy(FIXTURE_V1, path)
    first = upgrade_file(path)
    assert Path(first["backup"]).name == "old.schema1.h5"
    marker = Path(first["backup"]).read_bytes()
    shutil.copy(FIXTURE_V1, path)  # another schema 1 file under the same name
    second = upgrade_file(path)
    assert Path(second["backup"]).name == "old.schema1-2.h5"
    assert Path(first["backup"]).read_bytes() == marker  # not replaced
    assert main(["upgrade", str(path)]) == 0  # current: said so, exit 0
    assert "already schema version" in capsys.readouterr().out


def test_study_file_is_read_bounded(tmp_path):
    t0 = time.monotonic()
    with pytest.raises(StudyError, match="not a regular file"):
        load_study("/dev/zero")
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    with pytest.raises(StudyError, match="not a regular file"):
        load_study(fifo)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (MAX_STUDY_BYTES + 1))
    with pytest.raises(StudyError, match="at most"):
        load_study(big)
    assert time.monotonic() - t0 < 2
    assert main(["run", "/dev/zero"]) == 2


def test_output_names_the_file_system_cannot_hold(tmp_path, capsys):
    study = tmp_path / "hard.toml"
    study.write_text(TEXT)
    long = tmp_path / ("a" * 260 + ".h5")
    assert main(["run", str(study), "-o", str(long), "--serial"]) == 2
    err = capsys.readouterr().err
    assert "longer than" in err and "Traceback" not in err
    assert main(["run", str(study), "-o", "/proc/x.h5", "--serial"]) == 2
    err = capsys.readouterr().err
    assert "cannot create a file in /proc" in err and "free space" not in err


@pytest.mark.slow
def test_a_lock_record_whose_pid_an_unrelated_process_has_is_stale():
    before = datetime.now(UTC).replace(microsecond=0)
    time.sleep(2.5)
    other = subprocess.Popen(["sleep", "60"])
    try:
        record = LockRecord(other.pid, socket.gethostname(), before.isoformat(),
                            "fptmpc run studies/paper.toml", None)
        assert writer_alive(record) is False  # started after the record: a reused PID
        record = LockRecord(other.pid, socket.gethostname(),
                            datetime.now(UTC).isoformat(), "fptmpc run x.toml", None)
        assert writer_alive(record) is False  # another program
        mine = Path(f"/proc/{os.getpid()}/cmdline").read_bytes().replace(b"\0", b" ")
        me = LockRecord(os.getpid(), socket.gethostname(), datetime.now(UTC).isoformat(),
                        mine.decode().strip(), None)  # this process, however it was started
        assert writer_alive(me) is True
    finally:
        other.kill()
        other.wait()


@pytest.mark.slow
def test_sighup_stops_a_run_like_sigterm(tmp_path):
    from helpers import MESSAGE, finished, long_study, signal_run

    study_file = long_study(tmp_path)
    out = tmp_path / "long.h5"

    def some_finished(_proc) -> bool:
        return out.exists() and finished(out) >= 5

    proc, _, stderr = signal_run(study_file, out, 1, some_finished, signal.SIGHUP, False,
                                 poll_s=0.1)
    assert proc.returncode == 129, stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1] == f"fptmpc: stopped by SIGHUP; {MESSAGE}"
    assert finished(out) >= 5
    assert not lock_path(out).exists()
    study = load_study(study_file)
    with StudyStore.open(out, study, study.expand()) as store:
        assert len(store.pending()) == 800 - finished(out)
