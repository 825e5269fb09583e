"""Hardening of the study file against damaged files, other holders and full disks.

Regression tests of the store defects of the hardening issue: damaged files answered
in one line within 5 s by every command (2, 3), messages that never advise data loss
(2), a file held by a reader or read-only, a read-only directory (6), a full disk
(6), a finished row that claims ok but cannot be read (1)."""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import shutil
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.health import (
    LockRecord,
    StoreError,
    inspect_file,
    lock_path,
    lookup3,
    one_line,
    probe_open,
    processes_holding,
)
from fptmpc.store.read import check_study
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study

ROOT = Path(__file__).resolve().parents[1]
TEXT = '[study]\nname = "dmg"\nrepeats = 6\n[store]\nlevel = "full"\n[base]\nT = 0.5\n'


@pytest.fixture(scope="module")
def result():
    st = parse_study(TEXT, source="dmg.toml")
    return run_scenario(st.expand()[0].config)


def write_study(path: Path, result, rows=(0, 1, 2, 3)) -> tuple:
    st = parse_study(TEXT, source="dmg.toml")
    sc = st.expand()
    with StudyStore.open(path, st, sc) as store:
        store.write([(i, result, 0.1) for i in rows])
    return st, sc


def set_open_flags(path: Path) -> None:
    """Mark the file open for write as a killed SWMR writer leaves it."""
    with open(path, "r+b") as fh:
        head = bytearray(fh.read(44))
        head[11] = 0x05
        fh.seek(0)
        fh.write(bytes(head) + struct.pack("<I", lookup3(bytes(head))))


def damaged_files(tmp_path: Path, result) -> dict[str, Path]:
    good = tmp_path / "good.h5"
    write_study(good, result)
    size = good.stat().st_size
    out = {}
    half = tmp_path / "half.h5"
    shutil.copy(good, half)
    os.truncate(half, size // 2)
    out["truncated"] = half
    killed = tmp_path / "killed-half.h5"  # a killed writer's file, then cut short
    shutil.copy(good, killed)
    set_open_flags(killed)
    os.truncate(killed, size // 2)
    out["killed-truncated"] = killed
    noise = tmp_path / "noise.h5"
    noise.write_bytes(np.random.default_rng(1).bytes(40_000))
    out["random"] = noise
    empty = tmp_path / "empty.h5"
    empty.write_bytes(b"")
    out["empty"] = empty
    return out


def test_header_checks_match_hdf5(tmp_path, result):
    files = damaged_files(tmp_path, result)
    good = tmp_path / "good.h5"
    header = inspect_file(good)
    assert header.superblock_version == 3 and header.open_flags == 0
    assert header.stored_eof == good.stat().st_size
    with pytest.raises(StoreError, match=r"is damaged: truncated at \d+ of \d+ bytes"):
        inspect_file(files["truncated"])
    with pytest.raises(OSError, match="truncated file"):  # HDF5 agrees
        h5py.File(files["truncated"], "r")
    with pytest.raises(StoreError, match="is damaged: no HDF5 signature"):
        inspect_file(files["random"])
    with pytest.raises(StoreError, match="is damaged: the file is empty"):
        inspect_file(files["empty"])
    bad_sum = tmp_path / "sum.h5"
    shutil.copy(good, bad_sum)
    with open(bad_sum, "r+b") as fh:
        fh.seek(30)
        fh.write(b"\xff")
    with pytest.raises(StoreError, match="superblock checksum"):
        inspect_file(bad_sum)


@pytest.mark.slow
def test_probe_bounds_an_swmr_open_that_would_hang(tmp_path, result):
    """An SWMR read of a truncated file retries for minutes inside HDF5; the probe
    gives up after its time limit and says so."""
    good = tmp_path / "good.h5"
    write_study(good, result)
    cut = tmp_path / "cut.h5"
    shutil.copy(good, cut)
    set_open_flags(cut)
    os.truncate(cut, 3000)  # superblock intact, root group cut off
    t0 = time.monotonic()
    problem = probe_open(cut, timeout=3.0)
    assert problem is not None and "within 3 s" in problem and time.monotonic() - t0 < 10
    assert probe_open(good) is None


@pytest.mark.slow
@pytest.mark.subprocess
def test_every_command_answers_a_damaged_file_in_one_line_within_5_s(tmp_path, result):
    files = damaged_files(tmp_path, result)
    study = tmp_path / "dmg.toml"
    study.write_text(TEXT)
    script = textwrap.dedent("""
        import contextlib, io, json, sys, time
        from fptmpc.cli import main
        out = []
        for path in sys.argv[2:]:
            for cmd in (["status", path], ["check", path], ["summary", path],
                        ["figures", path, "-o", path + ".figs"],
                        ["upgrade", path, "-o", path + ".up.h5"],
                        ["run", sys.argv[1], "-o", path]):
                err, std = io.StringIO(), io.StringIO()
                t0 = time.monotonic()
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
                    rc = main(cmd)
                out.append([cmd[0], path, rc, time.monotonic() - t0, err.getvalue(),
                            std.getvalue()])
        print(json.dumps(out))
    """)
    res = subprocess.run([sys.executable, "-c", script, str(study),
                          *map(str, files.values())], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    for cmd, path, rc, secs, err, std in json.loads(res.stdout.splitlines()[-1]):
        where = f"{cmd} {Path(path).name}: {err!r}"
        assert rc == 2, where
        assert secs < 5.0, where
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err and std == "", where
        assert "is damaged" in lines[0], where
        # every other command points to `fptmpc check`; check itself does not (circular)
        assert ("`fptmpc check" in lines[0]) == (cmd != "check"), where
        assert "--overwrite" not in lines[0], where
        if "truncated" in Path(path).name or "half" in Path(path).name:
            assert "truncated at" in lines[0], where
        assert not Path(path + ".figs").exists()
    assert sorted(p.name for p in tmp_path.glob("*.lock")) == []


@pytest.mark.slow
@pytest.mark.subprocess
def test_ok_rows_with_unreadable_or_nan_arrays_are_found_and_resume_refuses(tmp_path,
                                                                            result):
    path = tmp_path / "s.h5"
    st, sc = write_study(path, result)
    assert check_study(path).ok
    with h5py.File(path, "r+") as f:  # what a second, unlocked writer left behind
        f["arrays/g0/x_realized"][1] = np.nan
        f["scenarios/metrics/rms_force"][2] = np.nan
    rep = check_study(path)
    assert not rep.ok and rep.bad_rows() == [1, 2]
    text = "\n".join(rep.lines())
    assert "x_realized has non-finite values in an ok row" in text and "rms_force" in text
    assert subprocess.run([sys.executable, "-m", "fptmpc.cli", "check", str(path)],
                          capture_output=True, text=True, timeout=120).returncode == 1
    with pytest.raises(StoreError, match="2 finished rows cannot be read back") as info:
        StudyStore.open(path, st, sc)
    assert "--overwrite" not in str(info.value)


@pytest.mark.parametrize("tamper,problem", [
    (lambda f: f["scenarios/status"].__setitem__(0, b"okay"),
     "1 rows have a status that is none of ok, diverged, failed, pending"),
    (lambda f: f["scenarios/id"].__setitem__(1, "deadbeefdeadbeef"),
     "1 rows have an id that is not the hash of their stored config"),
    (lambda f: f["scenarios/row"].__setitem__(2, 99), "1 rows point outside /arrays/g0"),
    ("header", "/scenarios/params/T cannot be read"),
])
@pytest.mark.slow
@pytest.mark.subprocess
def test_check_finds_a_damaged_or_altered_table_and_resume_refuses(tmp_path, result, tamper,
                                                                   problem):
    """Damage outside the finished rows' arrays: an unknown status, an id that is not its
    config's hash, a row index outside its group, a garbled object header of a parameter
    column.  `fptmpc check` names it (exit 1, no traceback) and a resume refuses."""
    path = tmp_path / "t.h5"
    st, sc = write_study(path, result)
    if tamper == "header":
        with h5py.File(path, "r") as f:
            addr = h5py.h5o.get_info(f["scenarios/params/T"].id).addr
        with open(path, "r+b") as fh:  # the object header's signature and version
            fh.seek(addr)
            fh.write(b"\xff" * 8)
    else:
        with h5py.File(path, "r+") as f:
            tamper(f)
    res = subprocess.run([sys.executable, "-m", "fptmpc.cli", "check", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 1, res.stdout + res.stderr
    assert problem in res.stdout and "Traceback" not in res.stderr
    with pytest.raises(StoreError) as info:
        StudyStore.open(path, st, sc)
    assert "--overwrite" not in str(info.value) and "fptmpc check" in str(info.value)


@pytest.mark.slow
@pytest.mark.subprocess
def test_file_held_by_a_reader_is_named_and_never_overwrite(tmp_path, result):
    path = tmp_path / "held.h5"
    st, sc = write_study(path, result)
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import h5py, time; f = h5py.File({str(path)!r}, 'r'); "
                               f"print('open', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(StoreError) as info:
            StudyStore.open(path, st, sc)
        msg = str(info.value)
        assert f"pid {holder.pid}" in msg and "for reading" in msg
        assert "fuser" in msg and "--overwrite" not in msg and "are safe" in msg
    finally:
        holder.kill()
        holder.wait()
    with StudyStore.open(path, st, sc) as store:  # closed there: resumes
        assert store.pending() == [4, 5]


@pytest.mark.slow
@pytest.mark.subprocess
def test_read_only_file_and_directory_get_messages(tmp_path, result):
    path = tmp_path / "ro.h5"
    st, sc = write_study(path, result)
    path.chmod(0o444)
    with pytest.raises(StoreError, match="the file is read-only") as info:
        StudyStore.open(path, st, sc)
    assert "chmod u+w" in str(info.value) and "--overwrite" not in str(info.value)
    path.chmod(0o644)
    with read_only_dir(tmp_path / "ro") as d:
        rc = subprocess.run([sys.executable, "-m", "fptmpc.cli", "run",
                             str(ROOT / "studies" / "paper.toml"), "-o", str(d / "x.h5")],
                            capture_output=True, text=True, timeout=120)
        assert rc.returncode == 2 and "Traceback" not in rc.stderr
        assert "cannot write in" in rc.stderr and "-o" in rc.stderr
        assert len(rc.stderr.strip().splitlines()) == 1


@contextlib.contextmanager
def read_only_dir(d: Path):
    """A directory this process cannot write in: a read-only tmpfs as root, else 0555."""
    d.mkdir()
    mounted = False
    if os.geteuid() == 0:
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs",
                                  str(d)], capture_output=True).returncode == 0
    if not mounted:
        d.chmod(0o555)
    try:
        if not mounted and os.access(d, os.W_OK):
            raise AssertionError("cannot make a read-only directory here")
        yield d
    finally:
        if mounted:
            subprocess.run(["umount", str(d)], check=True)
        else:
            d.chmod(0o755)


@contextlib.contextmanager
def small_disk(d: Path, size: str):
    """A small file system at ``d`` (tmpfs as root); yields a function that enlarges it,
    or None if none can be mounted here."""
    d.mkdir()
    ok = os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
        capture_output=True).returncode == 0

    def grow(new: str) -> None:
        subprocess.run(["mount", "-o", f"remount,size={new}", str(d)], check=True)

    try:
        yield grow if ok else None
    finally:
        if ok:
            subprocess.run(["umount", str(d)], check=True)


@pytest.mark.slow
@pytest.mark.subprocess
def test_disk_full_keeps_finished_rows_and_resumes(tmp_path, result):
    """ENOSPC at a write: StoreDiskFull names the finished rows, the store keeps the file
    open until a close after space was freed succeeds, and the same study then resumes
    with those rows intact.  On a real small tmpfs where possible, else by injecting the
    OSError at the write.  (In a subprocess: after a failed flush the HDF5 library of
    that process is not to be trusted, which is why the command exits at once.)"""
    text = TEXT.replace("repeats = 6", "repeats = 400")
    saved = tmp_path / "result.pkl"
    saved.write_bytes(pickle.dumps(result))
    with small_disk(tmp_path / "disk", "3m") as grow:
        out = (tmp_path / "disk" if grow else tmp_path) / "full.h5"
        inject = "" if grow else textwrap.dedent("""
            import h5py
            real_setitem = h5py.Dataset.__setitem__
            calls = {"n": 0}
            def failing(self, key, value):
                calls["n"] += 1
                if calls["n"] > 400:
                    raise OSError(28, "No space left on device")
                return real_setitem(self, key, value)
            h5py.Dataset.__setitem__ = failing
        """)
        script = inject + textwrap.dedent(f"""
            import pickle, sys
            from fptmpc.studies.spec import parse_study
            from fptmpc.store.writer import StoreDiskFull, StudyStore
            st = parse_study({text!r}, source="dmg.toml")
            sc = st.expand()
            result = pickle.loads(open({str(saved)!r}, "rb").read())
            store = StudyStore.open({str(out)!r}, st, sc)
            written = 0
            try:
                with store:
                    for j in range(0, len(sc), 5):
                        store.write([(i, result, 0.1) for i in range(j, j + 5)])
                        written = j + 5
            except StoreDiskFull as exc:
                print("FULL", written, exc, flush=True)
            sys.stdin.readline()  # the test frees space
            store.close()
            print("CLOSED", store.is_open, flush=True)
            import os
            os._exit(0)  # as the command does: HDF5 may crash at shutdown after ENOSPC
        """)
        proc = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            line = proc.stdout.readline()
            assert line.startswith("FULL"), proc.stderr.read()
            _, written, msg = line.split(" ", 2)
            assert "disk full after" in msg and "free space and rerun" in msg
            n_ok = int(msg.split("disk full after ")[1].split()[0])
            assert 0 < n_ok <= int(written) < 400
            if grow:
                grow("64m")
            proc.stdin.write("go\n")
            proc.stdin.flush()
            assert proc.stdout.readline().strip() == "CLOSED False"
            assert proc.wait(timeout=60) == 0, proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert not lock_path(out).exists()
        rep = check_study(out)
        assert rep.ok and rep.counts["ok"] >= n_ok
        script = textwrap.dedent(f"""
            import pickle
            from fptmpc.studies.spec import parse_study
            from fptmpc.store.writer import StudyStore
            st = parse_study({text!r}, source="dmg.toml")
            sc = st.expand()
            result = pickle.loads(open({str(saved)!r}, "rb").read())
            with StudyStore.open({str(out)!r}, st, sc) as store:
                pending = store.pending()
                store.write([(i, result, 0.1) for i in pending])
            print(len(pending))
        """)
        res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 0, res.stderr
        assert int(res.stdout.split()[-1]) == 400 - rep.counts["ok"]
        assert check_study(out).counts["ok"] == 400
        assert not lock_path(out).exists()


@pytest.mark.slow
@pytest.mark.subprocess
def test_cli_run_on_a_full_disk_exits_with_the_message_and_resumes(tmp_path):
    text = ('[study]\nname = "disk"\nrepeats = 80\n[store]\nlevel = "full"\n'
            '[base]\nT = 1.0\n')
    study = tmp_path / "disk.toml"
    study.write_text(text)
    with small_disk(tmp_path / "disk", "2m") as grow:
        if grow is None:
            return _cli_disk_full_injected(tmp_path, study)
        out = tmp_path / "disk" / "disk.h5"
        cmd = [sys.executable, "-m", "fptmpc.cli", "run", str(study), "-o", str(out),
               "--workers", "1", "--max-file-bytes", "1G"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert res.returncode == 2, res.stderr  # a message, not a segfault (139)
        err = res.stderr.strip().splitlines()
        assert "disk full after" in err[-1] and "free space and rerun" in err[-1]
        assert "Traceback" not in res.stderr
        grow("64m")
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        assert check_study(out).counts["ok"] == 80


def _cli_disk_full_injected(tmp_path: Path, study: Path) -> None:
    out = tmp_path / "disk.h5"
    script = textwrap.dedent(f"""
        import h5py, sys
        from fptmpc.cli import main
        real = h5py.Dataset.__setitem__
        n = {{"n": 0}}
        def failing(self, key, value):
            n["n"] += 1
            if n["n"] > 200:
                raise OSError(28, "No space left on device")
            return real(self, key, value)
        h5py.Dataset.__setitem__ = failing
        sys.exit(main(["run", {str(study)!r}, "-o", {str(out)!r}, "--workers", "1"]))
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 2 and "disk full after" in res.stderr, res.stderr
    res = subprocess.run([sys.executable, "-m", "fptmpc.cli", "run", str(study),
                          "-o", str(out), "--workers", "1"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert check_study(out).counts["ok"] == 80





@pytest.mark.slow
@pytest.mark.subprocess
def test_a_study_file_given_for_results_is_named_as_such(tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(TEXT)
    res = subprocess.run([sys.executable, "-m", "fptmpc.cli", "check", str(study)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert "is a study file (TOML text), not a study's results; `fptmpc show" in res.stderr
    assert "damaged" not in res.stderr


@pytest.mark.subprocess
def test_holder_messages_stay_on_one_line(tmp_path):
    """A holder whose command line has a newline in an argument (python -c "...\n...")
    is named on one line, the newline escaped, in /proc listings and lock records."""
    path = tmp_path / "held.h5"
    path.write_bytes(b"x")
    code = "import sys, time\nf = open(sys.argv[1], 'r+b')\nprint('open', flush=True)\n" \
           "time.sleep(60)"
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "open"
        holders = processes_holding(path)
        assert [h.pid for h in holders] == [proc.pid]
        text = holders[0].describe()
        assert "\n" not in text and "import sys, time\\nf = open" in text
        assert text.endswith("has it open for writing")
    finally:
        proc.kill()
        proc.wait()
    rec = LockRecord(123, "host", "2026-12-18T03:00:00", "fptmpc run a.toml\n-o b.h5")
    assert rec.describe() == ("pid 123 on host host, started 2026-12-18T03:00:00: "
                              "fptmpc run a.toml\\n-o b.h5")
    assert one_line("x" * 130) == "x" * 120 + "..."
