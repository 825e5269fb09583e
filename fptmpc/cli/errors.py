"""What the subcommands raise for :func:`fptmpc.cli.main` to turn into an exit code."""

from __future__ import annotations

__all__ = ["BadInput", "Terminated"]


class BadInput(Exception):
    """A user error; :func:`fptmpc.cli.main` prints ``fptmpc CMD: error: <text>`` on
    stderr and returns 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so a run stops exactly as on Ctrl-C."""
