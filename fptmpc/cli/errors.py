"""What the subcommands raise for :func:`fptmpc.cli.main` to turn into an exit code."""

from __future__ import annotations

__all__ = ["BadInput", "Terminated"]


class BadInput(Exception):
    """A user error; :func:`fptmpc.cli.main` prints ``fptmpc CMD: error: <text>`` on
    stderr and returns 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread so a run stops exactly as on Ctrl-C;
    ``signum`` is the signal (exit code 128 + signum)."""

    def __init__(self, signum: int = 15) -> None:
        super().__init__(signum)
        self.signum = int(signum)

    @property
    def signame(self) -> str:
        import signal

        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"
