"""Dask execution with real parts: an embedded LocalCluster, an external `dask scheduler`
+ `dask worker` pair, and a worker killed mid-study."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.cli import main
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.read import open_reader, text
from fptmpc.store.writer import StudyStore
from fptmpc.studies.runner import open_client, run_batch, run_study
from fptmpc.studies.spec import load_study, parse_study

GRID = """
[study]
name = "grid"
[store]
level = "full"                # every array, compared below with direct runs
[base]
T = 0.3
[grid]
"controller.A" = [-3.0, -1.0, -0.3]
"cost.A_x" = [0.1, 0.05]
"cost.alpha_x" = [6.0, 2.0]
bound_x = [100.0, 0.05]       # 0.05 m is below the 0.4 m nominal amplitude: diverges
"""


@pytest.fixture(scope="module")
def client():
    with open_client(None, workers=2) as c:
        yield c


def stored_equals_direct(path: Path, scenarios) -> int:
    """Assert every stored row equals run_scenario run here; return the number checked."""
    with open_reader(path) as f:
        t = f["scenarios"]
        status = text(t["status"])
        for s in scenarios:
            res = run_scenario(s.config)
            i = s.index
            assert status[i] == res.status, s.name
            assert text(t["reason"], i) == res.reason
            assert t["diverged_step"][i] == res.diverged_step
            with open_study(path) as st:  # maps t, t_horizon, x_nominal (stored per group)
                scn = st.at(i)
                for name, arr in res.arrays.items():
                    np.testing.assert_array_equal(scn[name], np.asarray(arr, dtype=np.float64))
            for m, v in res.metrics.items():
                if m != "wall_time_s":
                    np.testing.assert_array_equal(t[f"metrics/{m}"][i], v)
    return len(scenarios)


@pytest.mark.slow
@pytest.mark.cluster
def test_local_cluster_study_equals_direct_runs(client, tmp_path):
    study = parse_study(GRID, source="grid.toml")
    sc = study.expand()
    assert len(sc) == 24
    path = tmp_path / "grid.h5"
    with StudyStore.open(path, study, sc) as store:
        report = run_study(sc, store, client, progress_every_s=0.0)
    assert report.ran == 24 and report.skipped == 0
    assert report.counts == {"ok": 12, "diverged": 12}
    assert report.n_tasks < 24  # scenarios travelled in batches
    assert max(report.batch_sizes) > 1
    assert stored_equals_direct(path, sc) == 24
    with open_reader(path) as f:
        t = f["scenarios"]
        status = text(t["status"])
        bound = t["params/bound_x"][:]
        # every diverging row is the tiny-bound one, with its reason and NaN padding
        assert ((status == "diverged") == (bound == 0.05)).all()
        for i in np.flatnonzero(status == "diverged"):
            assert "bound_x = 0.05" in text(t["reason"], i)
            g, r = int(t["group"][i]), int(t["row"][i])
            assert np.isnan(f[f"arrays/g{g}/x_realized"][r][-1])
        for i in np.flatnonzero(status == "ok"):
            g, r = int(t["group"][i]), int(t["row"][i])
            assert np.isfinite(f[f"arrays/g{g}/x_realized"][r]).all()
            assert t["wall_time_s"][i] > 0
    # the same study again: nothing left to do
    with StudyStore.open(path, study, sc) as store:
        again = run_study(sc, store, client)
    assert again.ran == 0 and again.skipped == 24


def test_a_raising_scenario_is_recorded_and_the_batch_goes_on():
    """run_scenario never raises, but the task guards anyway: a raising run function
    yields a failed row with the error text while its batch neighbours complete."""
    sc = parse_study(GRID, source="grid.toml").expand()[:3]

    def flaky(cfg):
        if cfg.controller.A == -3.0 and cfg.cost.alpha_x == 2.0:
            raise RuntimeError("boom")
        return run_scenario(cfg)

    items = [(s.index, s.config) for s in sc]
    rows, _, pid = run_batch(items, flaky)
    assert pid == os.getpid()
    assert [r[1].status for r in rows] == ["ok", "diverged", "failed"]
    assert rows[2][1].reason == "RuntimeError: boom"
    assert rows[2][1].arrays["x_realized"].shape == rows[0][1].arrays["x_realized"].shape


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.cluster
@pytest.mark.subprocess
def test_scheduler_option_uses_an_external_dask_cluster(tmp_path, capsys):
    """A real `dask scheduler` + `dask worker` pair, reached as HOST:PORT (no scheme) and
    through the scheduler file the scheduler writes."""
    port = _free_port()
    addr = f"127.0.0.1:{port}"
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", str(port),
                                     "--no-dashboard", "--scheduler-file", str(sched_file)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker",
                               "--scheduler-file", str(sched_file), "--nthreads", "1",
                               "--nworkers", "1", "--host", "127.0.0.1", "--no-dashboard",
                               "--name", "external-worker"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        study_file = tmp_path / "ext.toml"
        study_file.write_text(GRID.replace('name = "grid"', 'name = "ext"').replace(
            '"cost.alpha_x" = [6.0, 2.0]\n', ""))
        out = tmp_path / "ext.h5"
        deadline = time.time() + 60
        while time.time() < deadline and not sched_file.exists():
            time.sleep(0.2)  # the scheduler writes its file once it listens
        rc = main(["run", str(study_file), "-o", str(out), "--scheduler", addr,
                   "--workers", "4"])
        printed, err = capsys.readouterr()
        assert rc == 0, printed + err
        assert f"to run on tcp://{addr}" in printed and "ran 12 scenarios" in printed
        assert "warning: --workers 4 is ignored" in err
        # --no-dashboard: its HTTP port is listed but serves no dashboard
        assert "fptmpc run: dashboard: not available (the scheduler serves none" in err
        sc = load_study(study_file).expand()
        assert stored_equals_direct(out, sc) == 12
        from distributed import Client

        with Client(f"tcp://{addr}", timeout="10s") as c:  # the work really ran there
            info = c.scheduler_info()["workers"]
            assert [w["name"] for w in info.values()] == ["external-worker"]
        # the same cluster through its scheduler file, for a second study
        second = tmp_path / "ext2.toml"
        second.write_text(study_file.read_text().replace('name = "ext"', 'name = "ext2"')
                          .replace("T = 0.3", "T = 0.2"))
        out2 = tmp_path / "ext2.h5"
        rc = main(["run", str(second), "-o", str(out2), "--scheduler-file", str(sched_file)])
        printed, err = capsys.readouterr()
        assert rc == 0, printed + err
        assert f"to run on tcp://{addr}" in printed and "ran 12 scenarios" in printed
        assert stored_equals_direct(out2, load_study(second).expand()[:4]) == 4
    finally:
        for p in (worker, sched):
            p.send_signal(signal.SIGTERM)
        for p in (worker, sched):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.slow
@pytest.mark.cluster
def test_study_completes_when_a_worker_is_killed(client, tmp_path):
    """SIGKILL one worker process after the first batch: its tasks are rescheduled on
    the restarted/remaining worker and every scenario still finishes."""
    study = parse_study(GRID.replace("T = 0.3", "T = 0.5").replace('name = "grid"',
                                                                     'name = "kill"'))
    sc = study.expand()
    killed: list[int] = []

    def kill_one(report):
        if not killed:
            pids = client.run(os.getpid)
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    path = tmp_path / "kill.h5"
    with StudyStore.open(path, study, sc) as store:
        report = run_study(sc, store, client, batch_size=2, on_batch=kill_one)
        assert store.pending() == []
    assert killed and report.ran == len(sc) == 24
    assert report.counts == {"ok": 12, "diverged": 12}
    deadline = time.time() + 30
    while time.time() < deadline and len(client.run(os.getpid)) < 2:
        time.sleep(0.5)  # the nanny restarts the killed worker
    assert killed[0] not in client.run(os.getpid).values()
    assert stored_equals_direct(path, sc[:6]) == 6


def test_a_config_this_process_cannot_rebuild_fails_alone():
    """A scenario whose plant kind the worker does not know is recorded as failed with
    that reason; neither its warm-up copy nor its batch neighbours are taken down."""
    from fptmpc.engine import registry
    from fptmpc.engine.models import Duffing

    class Other(Duffing):
        pass

    registry.register_plant("test-other", Other)
    try:
        unknown = parse_study('[study]\nname = "o"\n[base]\nT = 0.3\nexact.kind = '
                              '"test-other"\n').expand()[0].config
    finally:
        registry.unregister_plant("test-other")
    known = parse_study(GRID, source="grid.toml").expand()[0].config
    rows, warm, _ = run_batch([(0, unknown), (1, known)])
    assert rows[0][1].status == "failed"
    assert "unknown plant 'test-other'" in rows[0][1].reason
    assert rows[1][1].status == "ok"


def test_a_worker_is_left_out_only_for_another_fptmpc():
    """What the check of a new worker returned decides: another fingerprint, or fptmpc not
    importable there, leaves it out (with a message naming it and the fix); the same
    fingerprint, or a check that failed for another reason (unreachable), does not."""
    from fptmpc.studies.cluster import version_mismatch

    mine = "fptmpc 0.2.0 (source abc)"
    assert version_mismatch("tcp://a:1", mine, mine) is None
    assert version_mismatch("tcp://a:1", OSError("timed out"), mine) is None
    why = version_mismatch("tcp://a:1", "fptmpc 0.1.0 (source def)", mine)
    assert why == ("worker tcp://a:1 runs fptmpc 0.1.0 (source def) but the client runs "
                   "fptmpc 0.2.0 (source abc); install the client's fptmpc on every worker "
                   "machine and restart the workers")
    why = version_mismatch("tcp://b:2", ModuleNotFoundError("No module named 'fptmpc'"), mine)
    assert why == ("worker tcp://b:2 cannot import fptmpc (ModuleNotFoundError(\"No module "
                   "named 'fptmpc'\")) and the client runs fptmpc 0.2.0 (source abc); install "
                   "the client's fptmpc on every worker machine and restart the workers")


def test_scenarios_out_of_row_order_are_refused_before_any_work(tmp_path):
    """Rows are addressed by position: a reordered scenario list would store results in
    other scenarios' rows, so run_study refuses it with one line naming the argument."""
    from fptmpc.studies.runner import InProcess

    study = parse_study('[study]\nname = "order"\n[base]\nT = 0.1\n'
                        '[grid]\n"controller.A" = [-3.0, -0.3]\n', source="order.toml")
    sc = study.expand()
    with StudyStore.open(tmp_path / "order.h5", study, sc) as store:
        with pytest.raises(ValueError, match=r"^scenarios: entry 0 is row 1"):
            run_study(sc[::-1], store, InProcess(), progress_every_s=1e9)
        assert list(store.pending()) == [0, 1]  # nothing ran
