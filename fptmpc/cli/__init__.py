"""The ``fptmpc`` command.

    fptmpc --version
    fptmpc run STUDY.toml [-o data/NAME.h5] [--workers N | --scheduler ADDR |
                          --scheduler-file FILE | --serial] [--tls-ca-file F --tls-cert F
                          --tls-key F] [--wait-workers S] [--overwrite] [--figures DIR]
                                                             (fptmpc/cli/run.py)
    fptmpc status FILE.h5 [--json]                          (fptmpc/cli/store.py)
    fptmpc show STUDY.toml [--configs K] [--workers N] [--calibrate]   (fptmpc/cli/show.py)
    fptmpc scenario NAME [--json]                           (fptmpc/cli/scenario.py)
    fptmpc fields [PATTERN ...] [--markdown | --json]       (fptmpc/cli/fields.py)
    fptmpc check FILE.h5 [--quick]                          (fptmpc/cli/store.py)
    fptmpc upgrade FILE.h5 [-o OUT.h5] [--no-backup]        (fptmpc/cli/store.py)
    fptmpc figures FILE.h5 -o DIR                           (fptmpc/cli/analysis.py)
    fptmpc summary FILE.h5 [-o DIR]                         (fptmpc/cli/analysis.py)
    fptmpc sensitivity FILE.h5 --metric NAME [--method M]   (fptmpc/cli/analysis.py)
    fptmpc robustness FILE.h5 [--by AXIS] [-o DIR]          (fptmpc/cli/analysis.py)

:data:`COMMANDS` is the table of subcommands: each name with the function (of the module
that implements the command) that adds its parser; the parser's ``func`` default is the
handler, ``handler(args) -> int`` the exit code.  ``python -m fptmpc.cli`` runs the same
command as the ``fptmpc`` console script.

Exit codes: 0 success, 2 bad input or an unusable cluster (a one-line message on
stderr, no traceback), 130 interrupted by Ctrl-C (SIGINT), 143 stopped by SIGTERM, 129
stopped by SIGHUP (the terminal or ssh session closed); in these cases finished scenarios
are kept and the lock released: run again to resume.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Iterator

from fptmpc.cli import analysis, fields, run, scenario, show, store, usage  # noqa: F401
from fptmpc.cli.errors import BadInput, Terminated

__all__ = ["main", "build_parser", "COMMANDS"]

#: subcommand name -> the function that adds its parser to ``add_subparsers()``, in the
#: order ``fptmpc --help`` lists them
COMMANDS: dict[str, Callable[[argparse._SubParsersAction], argparse.ArgumentParser]] = {
    "run": run.add_run_parser,
    "status": store.add_status_parser,
    "show": show.add_show_parser,
    "scenario": scenario.add_scenario_parser,
    "fields": fields.add_fields_parser,
    "check": store.add_check_parser,
    "upgrade": store.add_upgrade_parser,
    "figures": analysis.add_figures_parser,
    "summary": analysis.add_summary_parser,
    "sensitivity": analysis.add_sensitivity_parser,
    "robustness": analysis.add_robustness_parser,
}


def _version() -> str:
    import fptmpc

    return f"fptmpc {fptmpc.__version__}"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand of :data:`COMMANDS`."""
    parser = argparse.ArgumentParser(
        prog="fptmpc",
        description="Receding-horizon control by fixed-point iteration: run study grids "
                    "and inspect their HDF5 results.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, add_parser in COMMANDS.items():
        added = add_parser(sub)
        if added.prog.split()[-1] != name:
            raise RuntimeError(f"COMMANDS[{name!r}] added the command {added.prog!r}")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fptmpc`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    with _sigterm_as_interrupt(), warnings.catch_warnings():
        # a study's notes (e.g. a Sobol size off a power of two) are printed as "note:"
        warnings.filterwarnings("ignore", message=r".*\[sample\] ")
        try:
            return int(args.func(args) or 0)
        except BadInput as exc:
            print(f"fptmpc {args.command}: error: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # `fptmpc show ... | head`: the reader left; say nothing
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # (Python's exit flush would raise again)
            return 1
        except KeyboardInterrupt as exc:
            if isinstance(exc, Terminated):
                what, rc = f"stopped by {exc.signame}", 128 + exc.signum
            else:
                what, rc = "interrupted", 130
            resume = "; finished scenarios are kept, run the same command again to " \
                "resume" if args.command == "run" else ""
            try:
                print(f"fptmpc: {what}{resume}", file=sys.stderr)
            except OSError:  # SIGHUP: the terminal may be gone
                pass
            return rc


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`Terminated` in the main thread while a command
    runs, so the run flushes its finished results, shuts its cluster down and releases
    its lock as on Ctrl-C (a closed terminal or ssh session sends SIGHUP)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(signum)

    caught = [signal.SIGTERM] + ([signal.SIGHUP] if hasattr(signal, "SIGHUP") else [])
    previous = {s: signal.signal(s, handler) for s in caught}
    try:
        yield
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
