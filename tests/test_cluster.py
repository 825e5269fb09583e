"""The embedded cluster and how a run chooses where it runs: TLS with temporary
credentials (another process is refused), package versions checked on the workers,
user plant registrations that travel with each task and never outlive it, the
in-process mode, scheduler addresses and their messages, the progress line.

One embedded LocalCluster serves the whole module."""

from __future__ import annotations

import io
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from fptmpc.cli import main
from fptmpc.engine import Param, Plant, registry
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.read import open_reader, read_status, text
from fptmpc.store.writer import StudyStore
from fptmpc.studies import cluster
from fptmpc.studies.cluster import (
    ClusterError,
    InProcess,
    check_worker_versions,
    normalize_address,
    open_client,
)
from fptmpc.studies.runner import Progress, run_batch, run_study
from fptmpc.studies.spec import parse_study

SMALL = """
[study]
name = "small"
[store]
level = "full"
[base]
T = 0.3
[grid]
"controller.A" = [-3.0, -0.3]
"cost.alpha_x" = [6.0, 2.0]
bound_x = [100.0, 0.05]       # 0.05 m is below the nominal amplitude: diverges
"""

PENDULUM = """
[study]
name = "pendulum"
[store]
level = "full"
[base]
T = 0.3
[base.exact]
kind = "test-pendulum"
params = { m = 1.0, k = 100.0, c = 1.2 }
[base.approximate]
kind = "test-pendulum"
params = { m = 0.8, k = 80.0, c = 1.0 }
[base.generator]
kind = "test-pendulum"
params = { m = 0.9, k = 90.0, c = 0.7 }
[grid]
"controller.A" = [-3.0, -0.3]
"""


@pytest.fixture(scope="module")
def client():
    with open_client(None, workers=2) as c:
        yield c


def make_pendulum() -> type:
    """A damped pendulum m ẍ = −m k sin x − m c ẋ + u, built inside a function as a user's
    script would (so Dask pickles the class and its jitted derivs by value)."""

    @njit(cache=False, nogil=True)
    def pendulum_derivs(x, v, u, th):
        m, k, c = th[0], th[1], th[2]
        s, co = np.sin(x), np.cos(x)
        return (-k * s - c * v + u / m, -k * co, -c, 1.0 / m, k * s, 0.0, 0.0, 0.0, 0.0, 0.0)

    return type("Pendulum", (Plant,), {
        "derivs": staticmethod(pendulum_derivs), "X_UNIT": "rad", "U_UNIT": "N m",
        "PARAMS": (Param("m", 1.0, "kg m^2", "inertia", lo=0.0, lo_open=True),
                   Param("k", 100.0, "1/s^2", "g/l"), Param("c", 1.2, "1/s", "damping"))})


def assert_file_equals_direct(path: Path, scenarios) -> None:
    """Every stored row (a full-level file) equals run_scenario of its config here."""
    from fptmpc.analysis import open_study

    with open_study(path) as st:
        for s in scenarios:
            res = run_scenario(s.config)
            row = st.at(s.index)
            assert row.status == res.status, s.name
            for name, arr in res.arrays.items():
                np.testing.assert_array_equal(row[name], arr, err_msg=name)
            for m, v in res.metrics.items():
                if m != "wall_time_s":
                    np.testing.assert_array_equal(row.metrics[m], v, err_msg=m)


def stored(path: Path) -> dict[str, np.ndarray]:
    """Every array and scenario column of a study file except the wall times and the run
    history (its start and end times)."""
    out: dict[str, np.ndarray] = {}
    with open_reader(path) as f:
        def visit(name, obj):
            if hasattr(obj, "shape") and "wall_time" not in name and obj.dtype.kind != "O" \
                    and not name.startswith("runs"):
                out[name] = obj[()]
        f.visititems(visit)
        out["status"] = text(f["scenarios/status"])
    return out


# ------------------------------------------------------------------------- security


REFUSAL_PROBE = """
import sys
from distributed import Client
from distributed.security import Security
addr = sys.argv[1]
attempts = {
    "no credentials": dict(address=addr),
    "plain tcp": dict(address=addr.replace("tls://", "tcp://")),
    "own temporary certificate": dict(address=addr, security=Security.temporary()),
}
for what, kw in attempts.items():
    try:
        with Client(timeout=3, **kw) as c:
            c.run(lambda: 1)
    except Exception as exc:
        print(f"refused ({what}): {type(exc).__name__}")
    else:
        print(f"CONNECTED ({what})")
"""


@pytest.mark.slow
@pytest.mark.cluster
@pytest.mark.subprocess
def test_embedded_cluster_is_tls_and_refuses_another_process(client):
    addr = client.scheduler.address
    assert addr.startswith("tls://127.0.0.1:")
    assert all(w.startswith("tls://") for w in client.nthreads())
    probe = subprocess.run([sys.executable, "-c", REFUSAL_PROBE, addr], capture_output=True,
                           text=True, timeout=120)
    lines = probe.stdout.splitlines()
    assert len(lines) == 3 and all(line.startswith("refused (") for line in lines), \
        probe.stdout + probe.stderr
    assert client.run(lambda: 1)  # the owner still can


# ------------------------------------------------------------------ package versions


def _set_version(value: str) -> None:
    import fptmpc

    fptmpc.__version__ = value


@pytest.mark.slow
@pytest.mark.cluster
def test_workers_with_another_fptmpc_are_refused(client, tmp_path):
    import fptmpc

    study = parse_study(SMALL, source="small.toml")
    sc = study.expand()
    client.run(_set_version, "0.0.0-other")
    try:
        with pytest.raises(ClusterError) as info:
            check_worker_versions(client)
        msg = str(info.value)
        assert "2 of 2 workers run another fptmpc than this client" in msg
        assert "fptmpc 0.0.0-other" in msg and f"fptmpc {fptmpc.__version__}" in msg
        assert "install the same fptmpc on every worker machine" in msg
        path = tmp_path / "v.h5"
        with StudyStore.open(path, study, sc) as store:
            err = io.StringIO()
            with pytest.raises(ClusterError, match=r"no worker runs the client's fptmpc .*: 2 "
                                                   r"excluded \((tls|tcp)://127\.0\.0\.1:\d+"):
                run_study(sc, store, client, batch_size=2, progress_stream=err)
            # each worker is named with what it runs, before anything is computed
            lines = err.getvalue().splitlines()
            assert len(lines) == 2 and all(
                re.match(r"fptmpc: worker (tls|tcp)://127\.0\.0\.1:\d+ runs fptmpc "
                         r"0\.0\.0-other .* but the client runs", ln) for ln in lines), lines
        assert read_status(path).counts["pending"] == len(sc)  # nothing recorded as failed
    finally:
        client.run(_set_version, fptmpc.__version__)
    check_worker_versions(client)  # restored: no error


@pytest.mark.slow
@pytest.mark.cluster
def test_a_worker_joining_mid_run_with_another_fptmpc_is_left_out(tmp_path):
    """A worker that joins during a run and runs another fptmpc gets no task: it is
    checked when first seen, named on the progress stream and in the report, and every
    row finishes on the others.  (Before, its first task stopped the whole run.)"""
    from distributed.diagnostics.plugin import WorkerPlugin

    class OtherFptmpcOnNewWorkers(WorkerPlugin):  # pickled by value (a local class)
        name = "other-fptmpc-on-new-workers"

        def __init__(self, keep: list[str]) -> None:
            self.keep = keep

        def setup(self, worker) -> None:
            if worker.address not in self.keep:
                import fptmpc

                fptmpc.__version__ = "0.0.0-other"

    values = ", ".join(f"{-3.0 + 0.1 * i:.1f}" for i in range(24))
    text = f'[study]\nname = "join"\n[base]\nT = 0.1\n[grid]\n"controller.A" = [{values}]\n'
    study = parse_study(text, source="join.toml")
    sc = study.expand()
    path = tmp_path / "join.h5"
    stream = io.StringIO()
    with open_client(None, workers=1) as client:
        first = sorted(client.nthreads())
        client.register_plugin(OtherFptmpcOnNewWorkers(first))
        joined: list[str] = []

        def join(report) -> None:
            if not joined:  # after the first batch: a second worker joins
                client.cluster.scale(2)
                client.wait_for_workers(2, timeout=120)
                joined.extend(a for a in client.nthreads() if a not in first)

        with StudyStore.open(path, study, sc) as store:
            report = run_study(sc, store, client, batch_size=1, on_batch=join,
                               progress_stream=stream)
    counts = read_status(path).counts
    assert counts["ok"] == 24 and counts["pending"] == 0, counts
    assert len(joined) == 1 and list(report.excluded_workers) == joined
    assert "0.0.0-other" in report.excluded_workers[joined[0]]
    assert f"fptmpc: worker {joined[0]} runs fptmpc 0.0.0-other" in stream.getvalue()
    assert "it gets no more tasks of this run" in stream.getvalue()


# ------------------------------------------------------------------ in-process mode


@pytest.mark.slow
@pytest.mark.cluster
def test_serial_mode_gives_the_files_a_local_cluster_gives(client, tmp_path, capsys):
    study_file = tmp_path / "small.toml"
    study_file.write_text(SMALL)
    serial = tmp_path / "serial.h5"
    rc = main(["run", str(study_file), "-o", str(serial), "--scheduler", "synchronous"])
    out = capsys.readouterr().out
    assert rc == 0 and "to run on this process (serial)" in out
    assert "ran 8 scenarios" in out and "(ok 4, diverged 4, failed 0)" in out
    study = parse_study(SMALL, source=str(study_file))
    sc = study.expand()
    local = tmp_path / "local.h5"
    with StudyStore.open(local, study, sc) as store:
        run_study(sc, store, client)
    a, b = stored(serial), stored(local)
    assert a.keys() == b.keys() and len(a) > 20
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    # --serial is the same switch; an InProcess run needs no cluster at all
    again = tmp_path / "again.h5"
    with StudyStore.open(again, study, sc) as store:
        report = run_study(sc, store, InProcess(), batch_size=3)
    assert report.n_tasks == 3
    np.testing.assert_array_equal(stored(again)["status"], a["status"])


@pytest.mark.slow
@pytest.mark.cluster
def test_run_study_file_on_your_own_client(client, tmp_path):
    """The Python route of docs/cluster.md for users who build their own Client."""
    from fptmpc.studies.runner import run_study_file

    study_file = tmp_path / "small.toml"
    study_file.write_text(SMALL)
    report = run_study_file(study_file, tmp_path / "own.h5", client)
    assert report.counts == {"ok": 4, "diverged": 4} and report.ran == 8
    again = run_study_file(study_file, tmp_path / "own.h5", client)  # resumes: nothing left
    assert again.ran == 0 and again.skipped == 8
    assert "run_study_file(" in (Path(__file__).parents[1] / "docs" / "cluster.md").read_text()


# ---------------------------------------------------- registrations travel with tasks


@pytest.mark.slow
@pytest.mark.cluster
def test_registered_plant_travels_with_the_task_and_does_not_outlive_it(client, tmp_path):
    registry.register_plant("test-pendulum", make_pendulum())
    try:
        study = parse_study(PENDULUM, source="pendulum.toml")
        sc = study.expand()
        path = tmp_path / "pendulum.h5"
        # the reference runs below compile the plant's kernels in this process too (it is
        # not importable, so nothing is cached): compile them while a worker compiles its own
        local = {}
        here = threading.Thread(target=lambda: local.setdefault("res", run_scenario(
            sc[0].config)))
        here.start()
        with StudyStore.open(path, study, sc) as store:  # one task: one worker compiles
            report = run_study(sc, store, client, batch_size=2)
        here.join()
        assert report.counts == {"ok": 2} and local["res"].status == "ok"
        assert_file_equals_direct(path, sc)
        # the workers never registered it: it lived only inside the tasks
        for kinds in client.run(registry.plant_kinds).values():
            assert "test-pendulum" not in kinds
        for addr in client.nthreads():  # a task without the snapshot cannot build it
            bare = client.submit(run_batch, [(0, sc[0].config)], None, workers=[addr],
                                 allow_other_workers=False, pure=False).result()
            assert bare[0][0][1].status == "failed"
            assert "unknown plant 'test-pendulum'" in bare[0][0][1].reason
    finally:
        registry.unregister_plant("test-pendulum")
    # a built-in study next, on the same workers, equals a fresh process's runs
    built_in = parse_study(SMALL, source="small.toml")
    sb = built_in.expand()
    path = tmp_path / "after.h5"
    with StudyStore.open(path, built_in, sb) as store:
        run_study(sb, store, client)
    assert_file_equals_direct(path, sb)


# ------------------------------------------------------------- addresses and options


@pytest.mark.parametrize("given, expected", [
    ("localhost:8786", "tcp://localhost:8786"),
    ("10.0.0.5:8786", "tcp://10.0.0.5:8786"),
    ("tcp://node7:8786", "tcp://node7:8786"),
    ("tls://node7:8786", "tls://node7:8786"),
    ("tcp://[::1]:8786", "tcp://[::1]:8786"),
])
def test_scheduler_address_forms(given, expected):
    assert normalize_address(given) == expected


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("extra, expected", [
    (["--scheduler", "tcp://[::1"], "--scheduler: cannot read 'tcp://[::1' as an address"),
    (["--scheduler", "localhost"], "missing port number"),
    (["--scheduler", "ftp://host:21"], "--scheduler: unsupported protocol ftp://"),
    (["--scheduler", "tcp://host:0"], "--scheduler: port must be 1-65535"),
    (["--scheduler", "tls://127.0.0.1:1"], "a tls:// scheduler needs credentials: pass "
                                           "--tls-ca-file"),
    (["--scheduler", "tcp://127.0.0.1:1", "--tls-ca-file", "ca.pem", "--tls-cert",
      "c.pem"], "--tls-ca-file: ca.pem: no such file"),
    (["--tls-cert", "c.pem"], "--tls-*: only for an external tls:// scheduler"),
    (["--serial", "--scheduler", "tcp://h:1"], "--serial and --scheduler: give one of them"),
    (["--scheduler", "h:1", "--scheduler-file", "s.json"], "--scheduler and --scheduler-file"),
    (["--scheduler-file", "missing.json", "--connect-timeout", "0.3"],
     "--scheduler-file: missing.json: no such file after 0.3 s; start the scheduler with: "
     "dask scheduler --scheduler-file missing.json"),
    (["--scheduler-file", "garbage.json", "--connect-timeout", "0.3"],
     "garbage.json: not a Dask scheduler file"),
    (["--wait-workers", "0", "--scheduler", "h:1"], "--wait-workers: must be a finite "
                                                    "number of seconds > 0"),
    (["--connect-timeout", "inf", "--scheduler", "h:1"], "--connect-timeout: must be a "
                                                         "finite number of seconds > 0"),
])
def test_bad_cluster_options_are_one_line_messages_before_any_file(extra, expected, tmp_path,
                                                                   capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "small.toml").write_text(SMALL)
    (tmp_path / "garbage.json").write_text("not json")
    rc, _, err = run_cli(capsys, "run", "small.toml", "-o", "out.h5", *extra)
    assert rc == 2, err
    assert expected in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert not list(tmp_path.glob("out.h5*"))  # no file, no lock


@pytest.mark.slow
def test_unreachable_scheduler_fails_fast_leaving_no_file(tmp_path, capsys):
    assert cluster.DEFAULT_CONNECT_TIMEOUT_S <= 30  # the bound for the default
    (tmp_path / "small.toml").write_text(SMALL)
    out = tmp_path / "u.h5"
    t0 = time.monotonic()
    rc, _, err = run_cli(capsys, "run", str(tmp_path / "small.toml"), "-o", str(out),
                         "--scheduler", "127.0.0.1:1", "--connect-timeout", "3")
    elapsed = time.monotonic() - t0
    assert rc == 2 and elapsed < 30
    assert "--scheduler: cannot connect to the scheduler at tcp://127.0.0.1:1 within 3 s" \
        in err
    assert "Traceback" not in err and not list(tmp_path.glob("u.h5*"))


@pytest.mark.slow
def test_a_port_that_is_no_scheduler_fails_within_the_timeout(tmp_path, capsys):
    """A port that accepts and then says nothing (or HTTP, like the dashboard's 8787) made
    the Dask client wait without end despite --connect-timeout."""
    import socket

    (tmp_path / "small.toml").write_text(SMALL)
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(4)  # the kernel accepts the connection; nobody ever answers
        port = srv.getsockname()[1]
        t0 = time.monotonic()
        rc, _, err = run_cli(capsys, "run", str(tmp_path / "small.toml"), "-o",
                             str(tmp_path / "p.h5"), "--scheduler", f"127.0.0.1:{port}",
                             "--connect-timeout", "2")
        elapsed = time.monotonic() - t0
    assert rc == 2 and elapsed < 15, (rc, elapsed, err)
    assert f"nothing at tcp://127.0.0.1:{port} answered as a Dask scheduler within 2 s" in err
    assert "Traceback" not in err and not list(tmp_path.glob("p.h5*"))


def test_version_option(capsys):
    import fptmpc

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"fptmpc {fptmpc.__version__}"


@pytest.mark.slow
@pytest.mark.cluster
def test_waiting_for_workers_says_so_then_gives_up(tmp_path, capsys, monkeypatch):
    """A scheduler without workers: a notice after a few seconds, then --wait-workers
    fails the run before any file is created."""
    from distributed import LocalCluster

    monkeypatch.setattr(cluster, "NO_WORKERS_NOTICE_S", 0.5)
    (tmp_path / "small.toml").write_text(SMALL)
    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as empty:
        addr = empty.scheduler_address
        rc, _, err = run_cli(capsys, "run", str(tmp_path / "small.toml"), "-o",
                             str(tmp_path / "w.h5"), "--scheduler", addr,
                             "--wait-workers", "1.5", "--workers", "3")
    assert rc == 2
    lines = err.strip().splitlines()
    assert lines[0].startswith("fptmpc run: warning: --workers 3 is ignored")
    assert lines[1] == (f"fptmpc run: the scheduler at {addr} has no workers yet; waiting "
                        f"for the first one (giving up after 1.5 s); start workers with: "
                        f"dask worker {addr}")
    assert lines[2] == (f"fptmpc run: error: the scheduler at {addr} has no workers after "
                        f"1.5 s (--wait-workers); start workers with: dask worker {addr}")
    assert not list(tmp_path.glob("w.h5*"))


# --------------------------------------------------------------------------- progress


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_progress_counts_apart_and_keeps_the_warm_up_out_of_the_rate():
    stream, clock = io.StringIO(), Clock()
    p = Progress(12, stream, every_s=0.0, clock=clock)
    clock.t = 9.0  # 9 s of compile before the first result
    p.update(["ok", "ok"], warmup_s=8.5)
    clock.t = 11.0
    p.update(["diverged", "ok", "failed", "ok"], warmup_s=0.0)
    clock.t = 13.0
    p.update(["ok", "ok"], warmup_s=0.0)
    lines = stream.getvalue().splitlines()
    assert lines[0] == ("fptmpc: 2/12 done (ok 2, diverged 0, failed 0), rate pending, "
                        "ETA ?; warm-up 8.5 s (not in the rate)")
    # 4 scenarios in the 2 s after the first result: 2/s, 6 left: 3 s
    assert lines[1] == ("fptmpc: 6/12 done (ok 4, diverged 1, failed 1), 2.00 scenarios/s, "
                        "ETA 0m03s; warm-up 8.5 s (not in the rate)")
    assert lines[2] == ("fptmpc: 8/12 done (ok 6, diverged 1, failed 1), 1.50 scenarios/s, "
                        "ETA 0m03s; warm-up 8.5 s (not in the rate)")


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_starts_at_the_first_result():
    stream = Terminal()
    p = Progress(10, stream)
    p.update(["ok", "diverged"], warmup_s=3.0)
    assert p.bar is not None and p.bar.n == 2 and p.bar.format_dict["initial"] == 2
    p.update(["failed"])
    p.close()
    text = stream.getvalue()
    assert "ok 1, diverged 1, failed 1, warm-up 3.0 s" in text
    assert "3/10" in text


@pytest.mark.slow
def test_the_dashboard_line_of_an_external_scheduler_is_probed():
    """The link is printed only if it serves a page from here (a scheduler started with
    --no-dashboard still lists its HTTP port, which answers 404)."""
    import http.server

    from fptmpc.studies.cluster import _probe_dashboard

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 - http.server's name
            self.send_response(200 if self.path == "/status" else 404)
            self.end_headers()
            self.wfile.write(b"ok")

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        base = f"http://127.0.0.1:{server.server_address[1]}"
        assert _probe_dashboard(f"{base}/status") == f"{base}/status"
        assert _probe_dashboard(f"{base}/other").startswith("not available (the scheduler "
                                                            "serves none")
    finally:
        server.shutdown()
        server.server_close()
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        closed = s.getsockname()[1]
    msg = _probe_dashboard(f"http://127.0.0.1:{closed}/status", timeout_s=1.0)
    assert msg.startswith(f"http://127.0.0.1:{closed}/status (not reachable from here")
