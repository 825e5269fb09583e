"""Ctrl-C and SIGTERM stop `fptmpc run` the same way, also while its cluster starts:
finished results flushed, one line on stderr (no worker tracebacks), the embedded cluster
shut down, exit 130 or 143, and the file resumes."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest
from helpers import MESSAGE, finished, long_study, signal_run

from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import load_study

CLI = [sys.executable, "-m", "fptmpc.cli"]

pytestmark = [pytest.mark.slow, pytest.mark.subprocess]






def cluster_children(pgid: int) -> list[int]:
    """Processes of the group that multiprocessing started (the embedded cluster's
    workers and their resource tracker), not short-lived helpers such as the `git` call
    that records the checkout's commit."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        pid = int(stat.parent.name)
        if int(fields[2]) == pgid and pid != pgid and b"multiprocessing" in cmdline:
            found.append(pid)
    return found


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True




def assert_group_gone(pid: int) -> None:
    """No process of the run's group is left (within 20 s): the cluster went with it."""
    deadline = time.time() + 20
    while time.time() < deadline and group_alive(pid):
        time.sleep(0.2)
    assert not group_alive(pid)


@pytest.mark.parametrize("signum, to_group, rc, what", [
    (signal.SIGINT, True, 130, "interrupted"),        # Ctrl-C: the terminal signals the group
    (signal.SIGTERM, False, 143, "stopped by SIGTERM"),  # kill PID
])
def test_a_signal_flushes_and_stops_cleanly(signum, to_group, rc, what, tmp_path):
    study_file = long_study(tmp_path)
    out = tmp_path / "long.h5"
    seen = [0]

    def ten_finished(_proc) -> bool:
        seen[0] = finished(out) if out.exists() else 0
        return seen[0] >= 10

    proc, _, stderr = signal_run(study_file, out, 1, ten_finished, signum, to_group,
                                 poll_s=0.1)
    before = seen[0]
    assert proc.returncode == rc, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert lines[-1] == f"fptmpc: {what}; {MESSAGE}"
    assert lines[0].startswith("fptmpc run: dashboard: ")  # printed as the cluster starts
    # progress lines and the run's own status lines (e.g. "fptmpc run: preparing kernels")
    others = [x for x in lines[1:-1] if not x.startswith(("fptmpc: ", "fptmpc run: "))]
    assert others == [], stderr
    assert_group_gone(proc.pid)
    # finished results are in the file, the lock is free, the run resumes from there
    after = finished(out)
    assert 10 <= before <= after < 800
    study = load_study(study_file)
    sc = study.expand()
    with StudyStore.open(out, study, sc) as store:
        assert len(store.pending()) == 800 - after


@pytest.mark.parametrize("signum, to_group, rc, what", [
    (signal.SIGINT, True, 130, "interrupted"),
    (signal.SIGTERM, False, 143, "stopped by SIGTERM"),
])
@pytest.mark.cluster
def test_a_signal_while_the_cluster_starts_stops_the_run(signum, to_group, rc, what,
                                                         tmp_path):
    """Sent as the first worker process appears, the signal lands while LocalCluster starts
    (2-5 s): it is held until the cluster is up, then stops the run as at any other time
    (before, SIGINT was ignored there and the run went on; SIGTERM left Dask tracebacks)."""
    study_file = long_study(tmp_path)
    out = tmp_path / "long.h5"
    # the first process multiprocessing starts: LocalCluster is starting
    proc, stdout, stderr = signal_run(study_file, out, 2,
                                      lambda p: bool(cluster_children(p.pid)), signum,
                                      to_group)
    assert proc.returncode == rc, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert stderr.strip().splitlines() == [f"fptmpc: {what}; {MESSAGE}"], stderr
    assert "ran " not in stdout  # stopped before any scenario ran
    assert_group_gone(proc.pid)  # no worker of the half-started cluster is left
    study = load_study(study_file)
    with StudyStore.open(out, study, study.expand()) as store:
        assert len(store.pending()) == 800
