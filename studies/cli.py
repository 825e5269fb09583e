"""The ``fptmpc`` command.

    fptmpc --version
    fptmpc run STUDY.toml [-o data/NAME.h5] [--workers N | --scheduler ADDR |
                          --scheduler-file FILE | --serial] [--tls-ca-file F --tls-cert F
                          --tls-key F] [--wait-workers S] [--overwrite] [--figures DIR]
    fptmpc show STUDY.toml [--configs K] [--workers N] [--calibrate]   (studies.cli_show)
    fptmpc status FILE.h5 [--json]
    fptmpc scenario NAME [--json]          (studies.cli_scenario)
    fptmpc fields [PATTERN ...] [--markdown | --json]   (studies.cli_fields)
    fptmpc figures FILE.h5 -o DIR          (analysis.cli)
    fptmpc summary FILE.h5                 (analysis.cli)

Exit codes: 0 success, 2 bad input or an unusable cluster (a one-line message on
stderr, no traceback), 130 interrupted by Ctrl-C (SIGINT), 143 stopped by SIGTERM
(in both cases finished scenarios are kept; run again to resume).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
from pathlib import Path

__all__ = ["main", "build_parser", "Terminated"]


class _BadInput(Exception):
    """Raised for user errors; main() prints it and returns 2."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so a run stops exactly as on Ctrl-C."""


def _version() -> str:
    import fptmpc

    return f"fptmpc {fptmpc.__version__}"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand whose module is importable."""
    parser = argparse.ArgumentParser(
        prog="fptmpc",
        description="Receding-horizon control by fixed-point iteration: run study grids "
                    "and inspect their HDF5 results.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = sub.add_parser("run", help="run (or resume) a study file into one HDF5 file",
                         description="Run every pending scenario of STUDY.toml on a Dask "
                                     "cluster and store the results in one HDF5 file. "
                                     "Re-running the same study on the same file resumes.")
    run.add_argument("study", metavar="STUDY.toml", help="study file (see studies/paper.toml)")
    run.add_argument("-o", "--output", metavar="FILE.h5",
                     help="output file (default: data/<study name>.h5)")
    where = run.add_argument_group(
        "where it runs", "default: an embedded cluster of --workers processes on this "
                         "machine, TLS-secured with credentials made for this run; see "
                         "docs/cluster.md for clusters of several machines")
    where.add_argument("--workers", type=int, metavar="N",
                       help="worker processes of the embedded cluster (default 2)")
    where.add_argument("--scheduler", metavar="ADDR",
                       help="an existing Dask scheduler: HOST:PORT, tcp://HOST:PORT or "
                            "tls://HOST:PORT; 'synchronous' runs in this process (= --serial)")
    where.add_argument("--scheduler-file", metavar="FILE",
                       help="read the scheduler address from FILE, as written by "
                            "`dask scheduler --scheduler-file FILE` or dask-jobqueue")
    where.add_argument("--serial", action="store_true",
                       help="no cluster: run every scenario in this process, one after "
                            "another (for debuggers and profilers)")
    where.add_argument("--tls-ca-file", metavar="PEM",
                       help="tls:// scheduler: the CA certificate that signed the cluster's "
                            "certificates")
    where.add_argument("--tls-cert", metavar="PEM", help="tls:// scheduler: this client's "
                                                         "certificate")
    where.add_argument("--tls-key", metavar="PEM", help="tls:// scheduler: this client's "
                                                        "private key")
    where.add_argument("--connect-timeout", type=float, metavar="S",
                       help="seconds to reach an external scheduler (default 10)")
    where.add_argument("--wait-workers", type=float, metavar="S",
                       help="give up when an external scheduler still has no worker after S "
                            "seconds (default: keep waiting, with a notice)")
    run.add_argument("--overwrite", action="store_true",
                     help="replace an existing output file that holds a different study")
    run.add_argument("--figures", metavar="DIR",
                     help="after the run, write figures into DIR: the paper's Figs. 2-25 "
                          "and tables for the paper study, else the study's default "
                          "figures (those of `fptmpc figures FILE.h5 -o DIR`)")
    run.add_argument("--batch-size", type=int, metavar="K",
                     help="scenarios per Dask task (default: sized from measured run times)")
    try:
        from fptmpc.studies.limits import add_run_limit_arguments
    except ImportError:
        pass
    else:
        add_run_limit_arguments(run)
    run.set_defaults(func=_cmd_run)

    status = sub.add_parser("status", help="counts by status of a study file (also while "
                                           "it is being written)",
                            description="Print how many scenarios of FILE.h5 are ok, "
                                        "diverged, failed and pending, and the reason of "
                                        "each failed one. Safe while a run writes the file.")
    status.add_argument("file", metavar="FILE.h5")
    status.add_argument("--json", action="store_true",
                        help="print one JSON object: total, ok, diverged, failed, pending")
    status.set_defaults(func=_cmd_status)

    try:
        from fptmpc.studies.cli_show import add_show_parser
    except ImportError:
        pass
    else:
        add_show_parser(sub)
    try:
        from fptmpc.studies.cli_scenario import add_scenario_parser
    except ImportError:
        pass
    else:
        add_scenario_parser(sub)
    try:
        from fptmpc.studies.cli_fields import add_fields_parser
    except ImportError:
        pass
    else:
        add_fields_parser(sub)
    try:
        from fptmpc.studies.cli_store import add_store_parsers
    except ImportError:
        pass
    else:
        add_store_parsers(sub)
    try:
        from fptmpc.analysis.cli import add_analysis_parsers
    except ImportError:
        pass
    else:
        add_analysis_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fptmpc`` console script; returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    with _sigterm_as_interrupt():
        try:
            return int(args.func(args) or 0)
        except _BadInput as exc:
            print(f"fptmpc {args.command}: error: {exc}", file=sys.stderr)
            return 2
        except BrokenPipeError:  # `fptmpc show ... | head`: the reader left; say nothing
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())  # (Python's exit flush would raise again)
            return 1
        except KeyboardInterrupt as exc:
            what, rc = ("stopped by SIGTERM", 143) if isinstance(exc, Terminated) else \
                ("interrupted", 130)
            resume = "; finished scenarios are kept, run the same command again to " \
                "resume" if args.command == "run" else ""
            print(f"fptmpc: {what}{resume}", file=sys.stderr)
            return rc


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM raises :class:`Terminated` in the main thread while a command runs, so the
    run flushes its finished results and shuts its cluster down as on Ctrl-C."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated()

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _say(text: str) -> None:
    print(f"fptmpc run: {text}", file=sys.stderr, flush=True)


def _cluster_options(args: argparse.Namespace) -> dict:
    """open_client keyword arguments from the run options (bad input -> _BadInput)."""
    from fptmpc.studies.cluster import SYNCHRONOUS, TLSFiles

    scheduler = SYNCHRONOUS if args.serial else args.scheduler
    if args.serial and args.scheduler not in (None, SYNCHRONOUS):
        raise _BadInput("--serial and --scheduler: give one of them")
    if scheduler is not None and args.scheduler_file is not None:
        raise _BadInput("--scheduler and --scheduler-file: give one of them")
    external = scheduler not in (None, SYNCHRONOUS) or args.scheduler_file is not None
    if args.workers is not None and args.workers < 1:
        raise _BadInput(f"--workers: must be >= 1, got {args.workers}")
    if args.workers is not None and (scheduler is not None or external):
        why = "--serial runs in this process" if scheduler == SYNCHRONOUS else \
            "an external cluster has the workers its own `dask worker` processes give it"
        _say(f"warning: --workers {args.workers} is ignored: it sizes the embedded cluster "
             f"only, and {why}")
    tls = TLSFiles(args.tls_ca_file, args.tls_cert, args.tls_key)
    if tls.given() and not external:
        raise _BadInput("--tls-*: only for an external tls:// scheduler (--serial needs "
                        "none, the embedded cluster makes its own credentials)")
    for flag, value in (("--connect-timeout", args.connect_timeout),
                        ("--wait-workers", args.wait_workers)):
        if value is not None and not 0 < value < math.inf:
            raise _BadInput(f"{flag}: must be a finite number of seconds > 0, got {value:g}")
    options = dict(external=external, scheduler=scheduler, workers=args.workers or 2,
                   scheduler_file=args.scheduler_file, tls=tls, wait_workers=args.wait_workers,
                   notify=_say)
    if args.connect_timeout is not None:
        options["connect_timeout"] = args.connect_timeout
    return options


def _where(options: dict) -> str:
    from fptmpc.studies.cluster import SYNCHRONOUS

    if options["scheduler"] == SYNCHRONOUS:
        return "this process (serial)"
    if options["scheduler"] or options["scheduler_file"]:
        return options["scheduler"] or options["scheduler_file"]
    n = options["workers"]
    return f"a local cluster of {n} worker process{'es' if n > 1 else ''}"


def _cmd_run(args: argparse.Namespace) -> int:
    import dataclasses

    from fptmpc.studies.cluster import ClusterError, open_client
    from fptmpc.studies.limits import LimitError, check_limits, limits_from_args
    from fptmpc.studies.runner import WARMUP_SHOWN_S, run_study
    from fptmpc.studies.spec import StudyError, load_study
    from fptmpc.studies.store import StoreDiskFull, StoreError, StudyStore

    try:
        study = load_study(args.study)
    except StudyError as exc:
        raise _BadInput(str(exc)) from None
    if args.batch_size is not None and args.batch_size < 1:
        raise _BadInput(f"--batch-size: must be >= 1, got {args.batch_size}")
    out = Path(args.output) if args.output else Path("data") / f"{study.name}.h5"
    if out.suffix not in (".h5", ".hdf5"):
        raise _BadInput(f"-o: the output file should end in .h5, got {str(out)!r}")
    options = study.store if getattr(args, "store", None) is None else \
        dataclasses.replace(study.store, level=args.store)
    limits = limits_from_args(args)
    try:  # before expanding the study and before any cluster starts
        check_limits(study, out, options, limits)
        scenarios = study.expand()
    except (StudyError, LimitError) as exc:
        raise _BadInput(str(exc)) from None
    cluster = _cluster_options(args)
    external = cluster.pop("external")
    report = None
    disk_full = None
    with contextlib.ExitStack() as stack:
        client = None
        where = _where(cluster)
        try:
            if external:  # connect before the store creates anything
                client = stack.enter_context(open_client(**cluster))
                where = client.scheduler.address
            # ---- the store (its opening and the study's limits)
            try:
                store = stack.enter_context(StudyStore.open(
                    out, study, scenarios, overwrite=args.overwrite, options=options,
                    max_scenario_bytes=limits.max_scenario_bytes))
            except StoreError as exc:
                raise _BadInput(str(exc)) from None
            # ----
            n_pending = len(store.pending())
            print(f"fptmpc run: study {study.name!r}: {len(scenarios)} scenarios, "
                  f"{len(scenarios) - n_pending} already finished, {n_pending} to run on "
                  f"{where} -> {out}", flush=True)
            if n_pending and not external:
                _compile_phase([scenarios[i].config for i in store.pending()])
            if n_pending:
                if client is None:
                    client = stack.enter_context(open_client(**cluster))
                try:
                    report = run_study(scenarios, store, client, batch_size=args.batch_size)
                except StoreDiskFull as exc:  # finished rows are kept; a rerun resumes
                    disk_full = exc
        except ClusterError as exc:
            raise _BadInput(str(exc)) from None
    if disk_full is not None:
        print(f"fptmpc run: error: {disk_full}", file=sys.stderr, flush=True)
        sys.stdout.flush()  # after a failed flush HDF5 can crash in its exit clean-up:
        os._exit(2)  # leave at once (the file resumes; its finished rows are on disk)
    counts = report.counts if report else {}
    ran = report.ran if report else 0
    secs = f" in {report.wall_s:.1f} s" if report else ""
    where_warm = "in this process" if cluster["scheduler"] == "synchronous" else \
        "on the workers"
    warm = f"; kernel warm-up {report.warmup_s:.1f} s {where_warm} (not in the rate)" \
        if report and report.warmup_s >= WARMUP_SHOWN_S else ""
    print(f"fptmpc run: ran {ran} scenarios{secs} (ok {counts.get('ok', 0)}, diverged "
          f"{counts.get('diverged', 0)}, failed {counts.get('failed', 0)}); skipped "
          f"{len(scenarios) - n_pending} already finished{warm}; results in {out}",
          flush=True)
    if report and report.excluded_workers:
        print(f"fptmpc run: left out {len(report.excluded_workers)} worker(s) that run another "
              f"fptmpc: {', '.join(sorted(report.excluded_workers))}; install the client's "
              f"fptmpc there and restart them", file=sys.stderr)
    if args.figures:
        try:
            from fptmpc.analysis.cli import write_paper_outputs
        except ImportError as exc:
            raise _BadInput(f"--figures: the analysis package is not available ({exc})") \
                from None
        from fptmpc.analysis.cli import write_figures
        from fptmpc.engine.presets import PAPER_SCENARIOS

        paper = set(PAPER_SCENARIOS) <= {s.name for s in scenarios}
        try:  # the paper's set for the paper study, else the study's default figures
            paths = (write_paper_outputs if paper else write_figures)(out, Path(args.figures))
        except ValueError as exc:
            raise _BadInput(f"--figures: {exc}") from None
        print(f"fptmpc run: wrote {len(paths)} figure/table files into {args.figures}:")
        for p in paths:
            print(f"  {p}")
    return 0


def _compile_phase(configs: list) -> None:
    """Compile (first run on this machine) or load the scenario kernels in this process,
    before the workers start: they then load them from the on-disk cache, and compile time
    stays out of the run's rate and ETA."""
    from fptmpc.engine.closed_loop import compile_kernels

    print("fptmpc run: preparing kernels ...", end=" ", flush=True)
    try:
        rep = compile_kernels(configs)
    except ValueError as exc:  # a plant whose kernel cannot be generated (its f's message)
        print(flush=True)
        raise _BadInput(str(exc)) from None
    if rep.compiled:
        print(f"compiled in {rep.seconds:.1f} s (cached on disk: later runs load them)",
              flush=True)
    else:
        print(f"loaded from the on-disk cache in {rep.seconds:.1f} s", flush=True)


def _cmd_status(args: argparse.Namespace) -> int:
    from fptmpc.studies.store_read import StoreError, read_status

    try:
        summary = read_status(args.file)
    except StoreError as exc:
        raise _BadInput(str(exc)) from None
    if args.json:
        print(json.dumps(summary.to_json()))
        return 0
    c = summary.counts
    print(f"{args.file}: study {summary.study_name!r}: {c['total']} scenarios: ok {c['ok']}, "
          f"diverged {c['diverged']}, failed {c['failed']}, pending {c['pending']} "
          f"(store level {summary.level})")
    for name, status, reason in summary.problems:
        print(f"  {name}: {status}: {reason}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
