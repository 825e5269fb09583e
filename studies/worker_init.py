"""Preload of the embedded cluster's worker processes (``LocalCluster(preload=...)``).

The embedded workers share the terminal's process group with the ``fptmpc`` command,
so a Ctrl-C reaches them too; each would print a ``KeyboardInterrupt`` traceback while
the client is already stopping the run.  They ignore SIGINT instead: the client
handles the interrupt, keeps the finished results and shuts the workers down.  (They
start with SIGINT ignored, see ``fptmpc.studies.cluster._spawned_ignore_sigint``; this
hook keeps it so once Dask has set up the worker.)

Each worker also checks its code cache as it starts (the rules of
:mod:`fptmpc.engine.codegen`, the same in every process): a refused cache folder or key
is said on the worker's stderr in one line, and its scenarios then fail with that reason.
"""

from __future__ import annotations

import signal
import sys
import threading

__all__ = ["dask_setup"]


def dask_setup(worker: object) -> None:
    """Dask preload hook, run in each worker process as it starts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    from fptmpc.engine import codegen

    try:
        codegen.cache_dir()
        codegen.cache_key()
    except codegen.CacheSecurityError as exc:
        print(f"fptmpc worker: {exc}", file=sys.stderr, flush=True)
