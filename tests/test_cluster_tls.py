"""An external TLS cluster: real `dask scheduler` and `dask worker` processes started with
certificates, reached with --tls-ca-file/--tls-cert/--tls-key (or the Dask config); a
client without the cluster's credentials is refused with a message."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import dask
import pytest
from distributed.security import Security

from fptmpc.cli import main
from fptmpc.store.read import read_status
from fptmpc.studies.cluster import ClusterError, security_for

STUDY = """
[study]
name = "tls"
[base]
T = 0.2
[grid]
"controller.A" = [-3.0, -0.3]
"""

pytestmark = [pytest.mark.slow]


def write_credentials(folder: Path, sec: Security) -> dict[str, str]:
    """PEM files of a self-signed certificate that is its own CA (what a site CA issues)."""
    files = {"ca": sec.tls_ca_file, "cert": sec.tls_scheduler_cert,
             "key": sec.tls_scheduler_key}
    out = {}
    for name, text in files.items():
        path = folder / f"{name}.pem"
        path.write_text(text)
        path.chmod(0o600)
        out[name] = str(path)
    return out


@pytest.fixture(scope="module")
def tls_cluster(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tls")
    creds = write_credentials(folder, Security.temporary())
    flags = ["--tls-ca-file", creds["ca"], "--tls-cert", creds["cert"], "--tls-key",
             creds["key"]]
    # the scheduler picks its own free port (--port 0) and writes its address to a file:
    # no port is chosen here and then raced for by another process or pytest-xdist worker
    import json

    sched_file = folder / "scheduler.json"
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                              "--protocol", "tls", "--host", "127.0.0.1", "--port", "0",
                              "--scheduler-file", str(sched_file), "--no-dashboard", *flags],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    addr = ""
    deadline = time.time() + 60
    while time.time() < deadline and not addr:
        try:
            addr = json.loads(sched_file.read_text())["address"]
        except (OSError, ValueError, KeyError):
            time.sleep(0.2)
    if not addr:  # the file is written once the scheduler listens
        sched.kill()
        sched.wait()
        pytest.fail(f"the TLS scheduler wrote no {sched_file.name} within 60 s")
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr,
                               "--nthreads", "1", "--nworkers", "1", "--host", "127.0.0.1",
                               "--no-dashboard", *flags],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield addr, flags, folder
    finally:
        for p in (worker, sched):
            p.send_signal(signal.SIGTERM)
        for p in (worker, sched):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.cluster
@pytest.mark.subprocess
def test_run_on_a_tls_cluster_with_certificate_options(tls_cluster, tmp_path, capsys):
    addr, flags, _ = tls_cluster
    study = tmp_path / "tls.toml"
    study.write_text(STUDY)
    out = tmp_path / "tls.h5"
    rc = main(["run", str(study), "-o", str(out), "--scheduler", addr, *flags])
    printed, err = capsys.readouterr()
    assert rc == 0, printed + err
    assert f"to run on {addr}" in printed and "ran 2 scenarios" in printed
    assert read_status(out).counts["ok"] == 2


@pytest.mark.cluster
@pytest.mark.subprocess
def test_a_tls_cluster_refuses_clients_without_its_credentials(tls_cluster, tmp_path, capsys):
    addr, _, _ = tls_cluster
    study = tmp_path / "tls.toml"
    study.write_text(STUDY)
    # no credentials at all: a message before any connection attempt
    rc = main(["run", str(study), "-o", str(tmp_path / "a.h5"), "--scheduler", addr])
    err = capsys.readouterr().err
    assert rc == 2 and "a tls:// scheduler needs credentials" in err
    # credentials the cluster's CA did not sign: the handshake fails, in a message
    other = write_credentials(tmp_path, Security.temporary())
    rc = main(["run", str(study), "-o", str(tmp_path / "b.h5"), "--scheduler", addr,
               "--tls-ca-file", other["ca"], "--tls-cert", other["cert"], "--tls-key",
               other["key"], "--connect-timeout", "3"])
    err = capsys.readouterr().err
    assert rc == 2 and f"cannot connect to the scheduler at {addr} within 3 s" in err
    assert "is not signed by the CA of --tls-ca-file" in err
    assert "Traceback" not in err
    assert not list(tmp_path.glob("*.h5*"))


@pytest.mark.cluster
@pytest.mark.subprocess
def test_tls_credentials_from_the_dask_config(tls_cluster):
    addr, _, folder = tls_cluster
    with pytest.raises(ClusterError, match="a tls:// scheduler needs credentials"):
        security_for(addr)
    with dask.config.set({"distributed.comm.tls.ca-file": str(folder / "ca.pem"),
                          "distributed.comm.tls.client.cert": str(folder / "cert.pem"),
                          "distributed.comm.tls.client.key": str(folder / "key.pem")}):
        sec = security_for(addr)
    assert sec is not None and sec.tls_ca_file == str(folder / "ca.pem")
    from distributed import Client

    with Client(addr, security=sec, timeout=10) as c:
        c.wait_for_workers(1, timeout=30)
        assert c.run(lambda: 7) == {w: 7 for w in c.nthreads()}


@pytest.mark.cluster
@pytest.mark.subprocess
def test_tls_mistakes_name_the_flag_to_fix(tls_cluster, tmp_path):
    """Each common TLS mistake gets its own message: files that are not PEM or do not
    belong together are named before any connection; a failed handshake says which side
    refused what; tcp:// to a TLS scheduler and tls:// to a plain one say so."""
    from distributed import LocalCluster

    from fptmpc.studies.cluster import TLSFiles, _connect

    addr, _, folder = tls_cluster
    ca, cert, key = (str(folder / f"{n}.pem") for n in ("ca", "cert", "key"))
    other = write_credentials(tmp_path, Security.temporary())
    junk = tmp_path / "junk.pem"
    junk.write_text("not a certificate\n")

    def refused(address, files):
        with pytest.raises(ClusterError) as info:
            _connect(address, security_for(address, files), 5.0)
        return str(info.value)

    msg = refused(addr, TLSFiles(str(junk), cert, key))
    assert msg.startswith(f"--tls-ca-file: {junk}: not a PEM certificate")
    msg = refused(addr, TLSFiles(ca, cert, other["key"]))
    assert msg == f"--tls-key: {other['key']} is not the private key of the certificate " \
                  f"in --tls-cert {cert}"
    msg = refused(addr, TLSFiles(ca, str(junk), None))
    assert msg.startswith(f"--tls-cert/--tls-key: {junk}: not a PEM certificate")
    # the scheduler's certificate is not signed by the CA given
    msg = refused(addr, TLSFiles(other["ca"], cert, key))
    assert "is not signed by the CA of --tls-ca-file" in msg
    # this client's certificate is not signed by the cluster's CA
    msg = refused(addr, TLSFiles(ca, other["cert"], other["key"]))
    assert "does not accept this client's certificate" in msg
    # plain tcp to the TLS scheduler
    plain = addr.replace("tls://", "tcp://")
    msg = refused(plain, None)
    assert f"if it uses TLS, write {addr}" in msg
    # tls:// to a plain scheduler
    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as lc:
        tcp = lc.scheduler_address
        msg = refused(tcp.replace("tcp://", "tls://"), TLSFiles(ca, cert, key))
    assert f"does not speak TLS: if it is a plain one, write {tcp}" in msg
    assert "Traceback" not in msg


def test_speaks_tls_asks_the_server_not_the_error_text(tmp_path):
    """The tls-to-plain diagnosis probes the socket with a ClientHello: a TLS server
    answers with a TLS record, a silent or closing plain server does not, a closed port
    tells nothing (None)."""
    import ssl
    import threading

    from fptmpc.studies.cluster import speaks_tls

    creds = write_credentials(tmp_path, Security.temporary())
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    ctx.load_cert_chain(creds["cert"], creds["key"])

    def serve(kind: str) -> tuple[str, threading.Thread]:
        srv = socket.socket()
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        srv.settimeout(10)

        def run() -> None:
            with srv:
                conn, _ = srv.accept()
                with conn:
                    if kind == "tls":
                        try:
                            with ctx.wrap_socket(conn, server_side=True) as tls:
                                tls.recv(1)
                        except (ssl.SSLError, OSError):
                            pass
                    elif kind == "silent":  # a plain Dask comm waits for a frame length
                        conn.settimeout(5)
                        try:
                            conn.recv(65536)
                            time.sleep(1.0)
                        except OSError:
                            pass
                    # "closing": close at once

        th = threading.Thread(target=run, daemon=True)
        th.start()
        return f"127.0.0.1:{srv.getsockname()[1]}", th

    for kind, want in (("tls", True), ("silent", False), ("closing", False)):
        hostport, th = serve(kind)
        assert speaks_tls(hostport, timeout_s=0.5) is want, kind
        th.join(10)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    assert speaks_tls(f"127.0.0.1:{free}", timeout_s=0.5) is None
