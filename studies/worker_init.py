"""Preload of the embedded cluster's worker processes (``LocalCluster(preload=...)``).

The embedded workers share the terminal's process group with the ``fptmpc`` command,
so a Ctrl-C reaches them too; each would print a ``KeyboardInterrupt`` traceback while
the client is already stopping the run.  They ignore SIGINT instead: the client
handles the interrupt, keeps the finished results and shuts the workers down.  (They
start with SIGINT ignored, see ``fptmpc.studies.cluster._spawned_ignore_sigint``; this
hook keeps it so once Dask has set up the worker.)
"""

from __future__ import annotations

import signal
import threading

__all__ = ["dask_setup"]


def dask_setup(worker: object) -> None:
    """Dask preload hook, run in each worker process as it starts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
