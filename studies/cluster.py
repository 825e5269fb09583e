"""Where a study runs: an embedded local cluster, an external Dask scheduler, or this process.

* Embedded (the default): a ``LocalCluster`` of worker processes x 1 thread on 127.0.0.1,
  secured by TLS with temporary credentials made for this run
  (``Security.temporary()``): only this client can connect to its scheduler and workers.
* External: ``host:port``, ``tcp://host:port``, ``tls://host:port`` or a scheduler file
  (``dask scheduler --scheduler-file``).  The client connects *before* anything is
  written, fails within ``connect_timeout`` seconds with a message, waits for the first
  worker (a notice after a few seconds; ``wait_workers`` bounds the wait) and refuses
  workers whose fptmpc differs from the client's (:func:`package_fingerprint`).
* ``"synchronous"``: no cluster; :class:`InProcess` runs every task in this process, one
  after another (for debuggers and profilers).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import json
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from distributed import Client
    from distributed.security import Security

__all__ = [
    "SYNCHRONOUS",
    "ClusterError",
    "InProcess",
    "TLSFiles",
    "WorkerVersionError",
    "check_worker_versions",
    "version_mismatch",
    "normalize_address",
    "open_client",
    "package_fingerprint",
    "read_scheduler_file",
    "security_for",
]

#: the ``--scheduler`` value that runs everything in this process
SYNCHRONOUS = "synchronous"
#: seconds to reach an external scheduler before giving up
DEFAULT_CONNECT_TIMEOUT_S = 10.0
#: seconds without workers before the run says it is waiting for them
NO_WORKERS_NOTICE_S = 5.0
_SCHEMES = ("tcp", "tls")

log = logging.getLogger("fptmpc")


class ClusterError(Exception):
    """A cluster cannot be used; the message says why and what to do."""


class WorkerVersionError(RuntimeError):
    """A worker runs another fptmpc than the client (raised inside a task).

    ``args``: (message, the worker's address or "" outside a Dask worker)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""

    @property
    def address(self) -> str:
        return str(self.args[1]) if len(self.args) > 1 else ""


class InProcess:
    """Stand-in for a Dask client: tasks run here, one after another (``--serial``)."""

    def __repr__(self) -> str:
        return "InProcess()"


# ------------------------------------------------------------------------- addresses


def normalize_address(text: str) -> str:
    """``host:port`` -> ``tcp://host:port``; ``tcp://``/``tls://`` addresses checked.

    Raises :class:`ClusterError` naming the value and the expected form.
    """
    from distributed.comm.addressing import parse_address, parse_host_port

    value = text.strip()
    form = "HOST:PORT, tcp://HOST:PORT or tls://HOST:PORT (IPv6: tcp://[::1]:8786)"
    if not value:
        raise ClusterError(f"--scheduler: empty address; expected {form}")
    if "://" not in value:
        value = f"tcp://{value}"
    try:
        scheme, loc = parse_address(value)
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise ClusterError(f"--scheduler: cannot read {text!r} as an address ({exc}); "
                           f"expected {form}") from None
    if scheme not in _SCHEMES:
        raise ClusterError(f"--scheduler: unsupported protocol {scheme}:// in {text!r}; "
                           f"expected {form}")
    if not host:
        raise ClusterError(f"--scheduler: no host in {text!r}; expected {form}")
    if not isinstance(port, int) or not 0 < port < 65536:
        raise ClusterError(f"--scheduler: port must be 1-65535 in {text!r}; expected {form}")
    return value


def read_scheduler_file(path: str | Path, wait_s: float = 0.0) -> str:
    """The scheduler address in a scheduler file (JSON with an ``address`` key).

    ``wait_s``: seconds to wait for the file to appear and be complete (a scheduler
    started by the same job script may not have written it yet).
    """
    p = Path(path)
    fix = f"start the scheduler with: dask scheduler --scheduler-file {p}"
    deadline = time.monotonic() + wait_s
    while True:
        try:
            text = p.read_text(encoding="utf-8")
            address = json.loads(text)["address"]
            break
        except FileNotFoundError:
            problem = f"no such file{f' after {wait_s:g} s' if wait_s else ''}"
        except (OSError, UnicodeDecodeError) as exc:
            raise ClusterError(f"--scheduler-file: {p}: cannot read it ({exc})") from None
        except (ValueError, KeyError, TypeError):
            problem = "not a Dask scheduler file (JSON with an \"address\" key)"
        if time.monotonic() >= deadline:
            raise ClusterError(f"--scheduler-file: {p}: {problem}; {fix}")
        time.sleep(0.1)
    if not isinstance(address, str):
        raise ClusterError(f"--scheduler-file: {p}: \"address\" is not a string")
    return normalize_address(address)


# -------------------------------------------------------------------------- security


@dataclass(frozen=True)
class TLSFiles:
    """Client credentials for a ``tls://`` scheduler (PEM files).

    ca_file: the CA that signed the scheduler's and workers' certificates;
    cert / key: this client's certificate and private key (key may be inside ``cert``).
    """

    ca_file: str | None = None
    cert: str | None = None
    key: str | None = None

    def given(self) -> bool:
        return any((self.ca_file, self.cert, self.key))

    def check(self) -> None:
        """Every named file exists; the CA and the certificate are both given."""
        for flag, value in (("--tls-ca-file", self.ca_file), ("--tls-cert", self.cert),
                            ("--tls-key", self.key)):
            if value is not None and not Path(value).is_file():
                raise ClusterError(f"{flag}: {value}: no such file")
        if self.given() and not (self.ca_file and self.cert):
            raise ClusterError("--tls-ca-file and --tls-cert go together (and --tls-key "
                               "unless the key is inside the certificate file)")
        if self.given():
            self._check_pem()

    def _check_pem(self) -> None:
        """Load the files as the TLS handshake will, so a wrong file is named here and not
        as a failed connection later."""
        import ssl

        ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
        try:
            ctx.load_verify_locations(cafile=self.ca_file)
        except (ssl.SSLError, ValueError) as exc:
            raise ClusterError(f"--tls-ca-file: {self.ca_file}: not a PEM certificate "
                               f"({_ssl_reason(exc)}); give the CA certificate that signed "
                               f"the cluster's certificates") from None
        try:  # an encrypted key would prompt for a password: refuse it instead
            ctx.load_cert_chain(self.cert, self.key, password=lambda: b"")
        except (ssl.SSLError, ValueError) as exc:
            reason = _ssl_reason(exc)
            key = self.key or self.cert
            if "KEY_VALUES_MISMATCH" in str(exc):
                raise ClusterError(f"--tls-key: {key} is not the private key of the "
                                   f"certificate in --tls-cert {self.cert}") from None
            raise ClusterError(f"--tls-cert/--tls-key: {self.cert}"
                               f"{'' if self.key is None else ' and ' + self.key}: not a PEM "
                               f"certificate and unencrypted private key ({reason})") from None


def _ssl_reason(exc: BaseException) -> str:
    """OpenSSL's short reason ('no certificate or crl found'), else the message."""
    text = str(exc)
    if "] " in text:
        text = text.split("] ", 1)[1]
    return text.split(" (_ssl.c", 1)[0].strip() or type(exc).__name__


#: seconds the TLS probe waits for the server's first bytes
TLS_PROBE_TIMEOUT_S = 3.0


def speaks_tls(hostport: str, timeout_s: float = TLS_PROBE_TIMEOUT_S) -> bool | None:
    """Does the server at ``HOST:PORT`` answer a TLS ClientHello with a TLS record?

    Sends the ClientHello that Python's ssl module makes (no certificates involved) over a
    plain socket and reads the first 5 bytes of the reply: a TLS server answers with a
    handshake (0x16) or alert (0x15) record of version 3.x.  A plain Dask scheduler waits
    for a frame length or closes the connection.  True/False; None if the server cannot
    be reached at all (then nothing is known about it).
    """
    import socket
    import ssl

    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    incoming, outgoing = ssl.MemoryBIO(), ssl.MemoryBIO()
    tls = ctx.wrap_bio(incoming, outgoing, server_side=False)
    try:
        tls.do_handshake()
    except ssl.SSLWantReadError:  # the ClientHello is written, the reply is awaited
        pass
    hello = outgoing.read()
    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout_s)
    except (OSError, ValueError):
        return None
    try:
        sock.settimeout(timeout_s)
        sock.sendall(hello)
        head = b""
        while len(head) < 5:
            chunk = sock.recv(5 - len(head))
            if not chunk:
                break
            head += chunk
    except OSError:  # timeout or reset: no TLS record came back
        head = b""
    finally:
        sock.close()
    return len(head) == 5 and head[0] in (0x15, 0x16) and head[1] == 0x03


def _connect_hint(address: str, exc: BaseException) -> str:
    """What to change when connecting to ``address`` failed with ``exc`` (its cause
    included: Dask wraps ssl errors in CommClosedError)."""
    text = " ".join(str(e) for e in (exc, exc.__cause__, exc.__context__) if e is not None)
    tls = address.startswith("tls://")
    hostport = address.split("://", 1)[-1]
    if tls and speaks_tls(hostport) is False:  # asked of the server, not of the error text
        return (f"the scheduler does not speak TLS: if it is a plain one, write "
                f"tcp://{hostport} without --tls-*")
    if "CERTIFICATE_VERIFY_FAILED" in text or "certificate does not match" in text:
        return ("the scheduler's certificate is not signed by the CA of --tls-ca-file (or "
                "distributed.comm.tls.ca-file): give the CA that signed the cluster's "
                "certificates")
    if "WRONG_VERSION_NUMBER" in text or "wrong version number" in text:
        return (f"the scheduler does not speak TLS: if it is a plain one, write "
                f"tcp://{hostport} without --tls-*")
    if tls and ("EOF occurred" in text or "alert" in text or "Connection reset" in text):
        return ("the scheduler ended the TLS handshake: it does not accept this client's "
                "certificate (--tls-cert must be signed by the cluster's CA)")
    if not tls and ("Connection reset" in text or "closed" in text.lower()):
        return (f"the scheduler closed the connection: if it uses TLS, write "
                f"tls://{hostport} and give --tls-ca-file, --tls-cert and --tls-key")
    return "check that `dask scheduler` runs there and that its port is reachable from here"


def security_for(address: str, tls: TLSFiles | None = None) -> Security | None:
    """The ``distributed.Security`` to reach ``address``, or None for plain tcp.

    ``tls://`` needs credentials: from ``tls`` or else from the Dask configuration
    (``distributed.comm.tls.ca-file``, ``.client.cert``, ``.client.key``).
    """
    from distributed.security import Security

    tls = tls or TLSFiles()
    tls.check()
    if not address.startswith("tls://"):
        if tls.given():
            raise ClusterError(f"--tls-*: the scheduler address {address} is not tls://; "
                               f"write it as tls://HOST:PORT to use the certificates")
        return None
    if tls.given():
        return Security(tls_ca_file=tls.ca_file, tls_client_cert=tls.cert,
                        tls_client_key=tls.key, require_encryption=True)
    configured = Security()
    if configured.tls_ca_file and configured.tls_client_cert:
        return configured
    raise ClusterError(
        f"--scheduler {address}: a tls:// scheduler needs credentials: pass --tls-ca-file "
        f"(the CA that signed the cluster's certificates), --tls-cert and --tls-key (this "
        f"client's certificate and key), or set distributed.comm.tls.ca-file, "
        f"distributed.comm.tls.client.cert and distributed.comm.tls.client.key in your "
        f"Dask configuration")


# ----------------------------------------------------------------- package versions


#: the packages whose Python sources a worker runs (each folder with its subfolders)
_SOURCE_PACKAGES = ("fptmpc", "fptmpc.engine", "fptmpc.store", "fptmpc.studies",
                    "fptmpc.analysis", "fptmpc.cli")


def _source_files() -> dict[str, Path]:
    """Every .py file of the fptmpc package tree, keyed by its module-relative name
    (``fptmpc/store/writer.py``), whether the packages are folders of a checkout or of an
    installed package.  The folders are located without importing the packages."""
    files: dict[str, Path] = {}
    for pkg in _SOURCE_PACKAGES:
        spec = importlib.util.find_spec(pkg)
        if spec is None or not spec.submodule_search_locations:
            raise ImportError(f"cannot find the package {pkg}")
        prefix = pkg.replace(".", "/")
        for folder in spec.submodule_search_locations:
            for path in Path(folder).rglob("*.py"):
                rel = path.relative_to(folder)
                if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
                    continue
                files.setdefault(f"{prefix}/{rel.as_posix()}", path)
    return files


@lru_cache(maxsize=1)
def _source_hash() -> str:
    """12-hex sha256 over every Python source of the fptmpc package tree (what a worker
    runs: fptmpc/, engine/, studies/, analysis/ and their subfolders), by name and bytes."""
    h = hashlib.sha256()
    for name, path in sorted(_source_files().items()):
        h.update(name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def package_fingerprint() -> str:
    """``"fptmpc <version> (source <hash>)"``: equal on client and workers iff they run
    the same fptmpc release and the same source files."""
    import fptmpc

    return f"fptmpc {fptmpc.__version__} (source {_source_hash()})"


def check_package(expected: str | None) -> None:
    """In a task: raise :class:`WorkerVersionError` unless this process runs ``expected``."""
    if expected is None:
        return
    mine = package_fingerprint()
    if mine != expected:
        import socket

        where = socket.gethostname()
        address = ""
        try:  # the worker's address names it among several on one host
            from distributed import get_worker

            address = get_worker().address
            where = f"{address} ({where})"
        except (ImportError, ValueError):
            pass  # not in a Dask worker (the in-process runner)
        raise WorkerVersionError(
            f"worker {where} runs {mine} but the client runs {expected}; install the "
            f"client's fptmpc on every worker machine and restart the workers", address)


def version_mismatch(address: str, got: Any, expected: str) -> str | None:
    """Why worker ``address`` must be left out, from what ``package_fingerprint`` gave
    there (``got``: its fingerprint, or the exception ``Client.run`` returned); None if it
    runs ``expected``, or if the check itself failed for another reason (e.g. the worker
    is unreachable): then its tasks check it again (run_batch's ``check_package``)."""
    if got == expected or not isinstance(got, (str, ImportError, AttributeError)):
        return None
    what = f"runs {got} but" if isinstance(got, str) else \
        f"cannot import fptmpc ({got!r}) and"
    return (f"worker {address} {what} the client runs {expected}; install the client's "
            f"fptmpc on every worker machine and restart the workers")


def check_worker_versions(client: Client) -> None:
    """Refuse (:class:`ClusterError`) when a current worker runs another fptmpc."""
    expected = package_fingerprint()
    try:
        found = client.run(package_fingerprint, on_error="return")
    except Exception as exc:  # noqa: BLE001 - e.g. the function cannot be unpickled there
        raise ClusterError(f"the workers cannot run fptmpc ({type(exc).__name__}: {exc}); "
                           f"install the client's fptmpc ({expected}) on every worker "
                           f"machine") from None
    bad = {addr: v for addr, v in found.items()
           if version_mismatch(addr, v, expected) is not None}
    if bad:
        listing = "; ".join(
            f"{addr}: {v if isinstance(v, str) else f'cannot import fptmpc ({v!r})'}"
            for addr, v in sorted(bad.items()))
        raise ClusterError(f"{len(bad)} of {len(found)} workers run another fptmpc than this "
                           f"client ({expected}): {listing}; install the same fptmpc on every "
                           f"worker machine and restart the workers")


# --------------------------------------------------------------------------- clients


def _say(notify: Callable[[str], None] | None, text: str) -> None:
    if notify is not None:
        notify(text)


def _probe_scheduler(address: str, security: Security | None, timeout_s: float) -> None:
    """Ask ``address`` for its identity within ``timeout_s`` seconds in all (a port that
    accepts but is no Dask scheduler, e.g. the dashboard's 8787, makes Client wait
    without end); ClusterError if no scheduler answers."""
    import asyncio

    from distributed.comm import connect

    async def identity() -> object:
        args = security.get_connection_args("client") if security is not None else {}
        comm = await connect(address, timeout=timeout_s, **args)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        asyncio.get_running_loop()
        return  # inside a running event loop (a notebook): Client's own timeout applies
    except RuntimeError:
        pass
    silent = ClusterError(
        f"--scheduler: nothing at {address} answered as a Dask scheduler within "
        f"{timeout_s:g} s; check the address and port (the scheduler listens on 8786 "
        f"by default; 8787 is its dashboard)")
    try:  # connect's own timeout first (refused, unreachable); then the silent port's
        reply = asyncio.run(asyncio.wait_for(identity(), timeout_s + 2.0))
    except TimeoutError as exc:
        if address.startswith("tls://") and speaks_tls(address.split("://", 1)[1]) is False:
            raise ClusterError(f"--scheduler: cannot connect to the scheduler at {address} "
                               f"within {timeout_s:g} s; {_connect_hint(address, exc)}") \
                from None
        raise silent from None
    except Exception as exc:  # noqa: BLE001 - OSError, ssl errors, a handshake timeout
        reason = str(exc) or type(exc).__name__
        if "handshake" in reason and not (address.startswith("tls://") and
                                          speaks_tls(address.split("://", 1)[1]) is False):
            raise silent from None
        raise ClusterError(f"--scheduler: cannot connect to the scheduler at {address} "
                           f"within {timeout_s:g} s ({reason}); "
                           f"{_connect_hint(address, exc)}") from None
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise ClusterError(f"--scheduler: {address} answered, but not as a Dask scheduler "
                           f"(it said {str(reply)[:80]!r}); check the address and port")


def _connect(address: str, security: Security | None, timeout_s: float) -> Client:
    from distributed import Client

    _probe_scheduler(address, security, timeout_s)
    try:
        return Client(address, security=security, timeout=timeout_s,
                      set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - OSError, ssl errors, TimeoutError, ...
        reason = str(exc) or type(exc).__name__
        raise ClusterError(f"--scheduler: cannot connect to the scheduler at {address} "
                           f"within {timeout_s:g} s ({reason}); "
                           f"{_connect_hint(address, exc)}") from None


def _wait_for_workers(client: Client, address: str, wait_workers: float | None,
                      notify: Callable[[str], None] | None) -> None:
    """Wait for the first worker: a notice after a few seconds, a ClusterError after
    ``wait_workers`` seconds (None: wait until one comes or the user interrupts)."""
    if client.nthreads():
        return
    first = NO_WORKERS_NOTICE_S if wait_workers is None else min(NO_WORKERS_NOTICE_S,
                                                                  wait_workers)
    give_up = (f"the scheduler at {address} has no workers after {wait_workers or 0:g} s "
               f"(--wait-workers); start workers with: dask worker {address}")
    try:
        client.wait_for_workers(1, timeout=first)
        return
    except TimeoutError:
        if wait_workers is not None and wait_workers <= first:
            raise ClusterError(give_up) from None
    until = "Ctrl-C to stop" if wait_workers is None else \
        f"giving up after {wait_workers:g} s"
    _say(notify, f"the scheduler at {address} has no workers yet; waiting for the first "
                 f"one ({until}); start workers with: dask worker {address}")
    try:
        client.wait_for_workers(1, timeout=None if wait_workers is None else
                                wait_workers - first)
    except TimeoutError:
        raise ClusterError(give_up) from None


def _dashboard(client: Client, embedded: bool) -> str:
    """The dashboard link, or why there is none (it needs bokeh where the scheduler runs)."""
    if embedded and importlib.util.find_spec("bokeh") is None:
        return "not available (pip install 'bokeh>=3.1' to get one)"
    if "dashboard" not in client.scheduler_info().get("services", {}):
        return "not available (the scheduler runs without one)"
    link = client.dashboard_link
    return link if embedded else _probe_dashboard(link)


def _probe_dashboard(link: str, timeout_s: float = 2.0) -> str:
    """``link`` if it serves a page from here; else why not (a scheduler started with
    --no-dashboard or without bokeh still lists its HTTP port, which then answers 404)."""
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(link, timeout=timeout_s):
            return link
    except urllib.error.HTTPError as exc:
        if exc.code == 404:
            return ("not available (the scheduler serves none: it was started with "
                    "--no-dashboard or without bokeh)")
        return f"{link} (it answered HTTP {exc.code})"
    except (OSError, ValueError) as exc:  # unreachable from this machine, a bad link
        reason = getattr(exc, "reason", None) or exc
        return f"{link} (not reachable from here: {reason})"


class _Deferred:
    """The first SIGINT/SIGTERM/SIGHUP that arrived while the signals were deferred (or None)."""

    signum: int | None = None


@contextlib.contextmanager
def _signals_deferred() -> Iterator[_Deferred]:
    """Hold Ctrl-C (SIGINT), SIGTERM and SIGHUP while the embedded cluster starts.

    An exception raised inside LocalCluster's start leaves Dask half-started (its
    tracebacks follow the run's own message), so a signal in this window is only recorded
    and the caller acts on it once the cluster is up (:func:`_raise_deferred`).  The
    workers themselves start with SIGINT ignored (:func:`_spawned_ignore_sigint`).
    """
    got = _Deferred()
    if threading.current_thread() is not threading.main_thread():
        yield got
        return

    def record(signum: int, frame: object) -> None:
        if got.signum is None:
            got.signum = signum

    held = [signal.SIGINT, signal.SIGTERM] + ([signal.SIGHUP] if hasattr(signal, "SIGHUP")
                                             else [])
    previous = {s: signal.signal(s, record) for s in held}
    try:
        yield got
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)


@contextlib.contextmanager
def _spawned_ignore_sigint() -> Iterator[None]:
    """Processes spawned meanwhile (the embedded workers) start with SIGINT ignored.

    Ctrl-C goes to the terminal's whole process group, so a worker that is still
    importing would print a ``KeyboardInterrupt`` traceback.  A process inherits an
    ignored signal across exec but not a Python handler, and the client must keep its
    handler; so multiprocessing's spawn executable is, meanwhile, a two-line sh script
    that ignores SIGINT and execs this Python.  Once a worker runs, its preload
    (:mod:`fptmpc.studies.worker_init`) keeps SIGINT ignored.
    """
    import shlex
    import shutil
    import tempfile
    from multiprocessing import spawn

    python = spawn.get_executable()
    if os.name != "posix" or not python or not Path("/bin/sh").exists():
        yield
        return
    folder = Path(tempfile.mkdtemp(prefix="fptmpc-spawn-"))
    script = folder / "python"
    script.write_text(f"#!/bin/sh\ntrap '' INT\nexec {shlex.quote(os.fsdecode(python))} "
                      f'"$@"\n')
    script.chmod(0o700)
    spawn.set_executable(str(script))
    try:
        yield
    finally:
        spawn.set_executable(python)
        shutil.rmtree(folder, ignore_errors=True)


def _raise_deferred(got: _Deferred) -> None:
    """Act on a signal :func:`_signals_deferred` recorded, as its own handler would have."""
    if got.signum is None:
        return
    handler = signal.getsignal(got.signum)
    if handler in (signal.SIG_IGN, None):  # ignored before the start (or not Python's)
        return
    if callable(handler):  # Python's KeyboardInterrupt; the CLI's SIGTERM -> Terminated
        handler(got.signum, None)
        return
    signal.raise_signal(got.signum)  # SIG_DFL: what the signal would have done


@contextlib.contextmanager
def _local_client(workers: int, secure: bool,
                  notify: Callable[[str], None] | None) -> Iterator[Client]:
    import dask
    from distributed import Client, LocalCluster
    from distributed.security import Security

    if workers < 1:
        raise ClusterError(f"--workers: must be >= 1, got {workers}")
    # the scheduler always serves HTTP (dashboard or not): on a free port of 127.0.0.1
    options = dict(n_workers=workers, threads_per_worker=1, processes=True,
                   host="127.0.0.1", dashboard_address="127.0.0.1:0",
                   # Dask's own log lines (shutdown races after Ctrl-C print tracebacks at
                   # ERROR) stay quiet: every failure a run meets reaches the user as a
                   # failed task or a message of the runner
                   silence_logs=logging.CRITICAL, preload=["fptmpc.studies.worker_init"])
    if secure:
        try:
            options["security"] = Security.temporary()
        except ImportError:
            raise ClusterError("the embedded cluster's TLS credentials need the cryptography "
                               "package: pip install 'cryptography>=41'") from None
    cluster = None
    with dask.config.set({"distributed.scheduler.allowed-failures": 5}), \
            _spawned_ignore_sigint():
        try:
            failure: Exception | None = None
            with _signals_deferred() as got:
                try:
                    cluster = LocalCluster(**options)  # closes itself if it fails
                except Exception as exc:
                    if got.signum is None:
                        raise
                    # a Ctrl-C to the whole group reached a worker in the moment before
                    # its sh wrapper ignored SIGINT: the signal, not the worker, decides
                    failure = exc
            _raise_deferred(got)  # a Ctrl-C or SIGTERM during the start: stop now
            if failure is not None:
                raise failure
            client = Client(cluster, set_as_default=False)
            try:
                _say(notify, f"dashboard: {_dashboard(client, embedded=True)}")
                yield client
            finally:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()


@contextlib.contextmanager
def open_client(scheduler: str | None = None, workers: int = 2, *,
                scheduler_file: str | Path | None = None, tls: TLSFiles | None = None,
                secure: bool = True, connect_timeout: float = DEFAULT_CONNECT_TIMEOUT_S,
                wait_workers: float | None = None,
                notify: Callable[[str], None] | None = None) -> Iterator[Client | InProcess]:
    """A client for a study run, closed on exit.

    scheduler: None (an embedded LocalCluster of ``workers`` processes x 1 thread on
        127.0.0.1, TLS-secured with temporary credentials unless ``secure=False``),
        ``"synchronous"`` (yields :class:`InProcess`: no cluster) or an address
        (``host:port``, ``tcp://``, ``tls://``); ``scheduler_file``: read the address
        from a Dask scheduler file instead.
    tls: client credentials for a ``tls://`` scheduler (else the Dask configuration).
    connect_timeout: seconds to reach an external scheduler (and to wait for its
        scheduler file to appear) [s].
    wait_workers: seconds to wait for an external scheduler's first worker
        (None: wait until one comes, with a notice after a few seconds).
    notify: called with one-line messages for the user (dashboard, waiting).
    Raises :class:`ClusterError` with a message for every problem of the cluster.
    """
    if scheduler is not None and scheduler_file is not None:
        raise ClusterError("--scheduler and --scheduler-file: give one of them")
    if scheduler == SYNCHRONOUS:
        yield InProcess()
        return
    if scheduler is None and scheduler_file is None:
        with _local_client(workers, secure, notify) as client:
            yield client
        return
    address = read_scheduler_file(scheduler_file, wait_s=connect_timeout) \
        if scheduler_file is not None else normalize_address(scheduler)
    security = security_for(address, tls)
    client = _connect(address, security, connect_timeout)
    try:
        _wait_for_workers(client, address, wait_workers, notify)
        check_worker_versions(client)
        _say(notify, f"dashboard: {_dashboard(client, embedded=False)}")
        yield client
    finally:
        client.close()
