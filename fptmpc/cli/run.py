"""``fptmpc run STUDY.toml``: run (or resume) a study file into one HDF5 file.

    fptmpc run STUDY.toml [-o data/NAME.h5] [--workers N | --scheduler ADDR |
                          --scheduler-file FILE | --serial] [--tls-ca-file F --tls-cert F
                          --tls-key F] [--wait-workers S] [--overwrite] [--figures DIR]

The study is validated and its limits checked before any cluster starts or any file is
created; user errors raise :class:`fptmpc.cli.errors.BadInput` (exit code 2).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
from pathlib import Path

from fptmpc.cli.errors import BadInput
from fptmpc.studies.limits import add_run_limit_arguments

__all__ = ["add_run_parser"]


def add_run_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register the ``run`` subcommand on an argparse ``add_subparsers()`` object."""
    run = subparsers.add_parser(
        "run", help="run (or resume) a study file into one HDF5 file",
        description="Run every pending scenario of STUDY.toml on a Dask cluster and store the "
                    "results in one HDF5 file. Re-running the same study on the same file "
                    "resumes.")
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
    add_run_limit_arguments(run)
    run.set_defaults(func=_cmd_run)
    return run


def _say(text: str) -> None:
    print(f"fptmpc run: {text}", file=sys.stderr, flush=True)


def _cluster_options(args: argparse.Namespace) -> dict:
    """open_client keyword arguments from the run options (bad input -> BadInput)."""
    from fptmpc.studies.cluster import SYNCHRONOUS, TLSFiles

    scheduler = SYNCHRONOUS if args.serial else args.scheduler
    if args.serial and args.scheduler not in (None, SYNCHRONOUS):
        raise BadInput("--serial and --scheduler: give one of them")
    if scheduler is not None and args.scheduler_file is not None:
        raise BadInput("--scheduler and --scheduler-file: give one of them")
    external = scheduler not in (None, SYNCHRONOUS) or args.scheduler_file is not None
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers: must be >= 1, got {args.workers}")
    if args.workers is not None and (scheduler is not None or external):
        why = "--serial runs in this process" if scheduler == SYNCHRONOUS else \
            "an external cluster has the workers its own `dask worker` processes give it"
        _say(f"warning: --workers {args.workers} is ignored: it sizes the embedded cluster "
             f"only, and {why}")
    tls = TLSFiles(args.tls_ca_file, args.tls_cert, args.tls_key)
    if tls.given() and not external:
        raise BadInput("--tls-*: only for an external tls:// scheduler (--serial needs "
                        "none, the embedded cluster makes its own credentials)")
    for flag, value in (("--connect-timeout", args.connect_timeout),
                        ("--wait-workers", args.wait_workers)):
        if value is not None and not 0 < value < math.inf:
            raise BadInput(f"{flag}: must be a finite number of seconds > 0, got {value:g}")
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

    from fptmpc.store.health import StoreError
    from fptmpc.store.writer import StoreDiskFull, StudyStore
    from fptmpc.studies.cluster import ClusterError, open_client
    from fptmpc.studies.limits import LimitError, check_limits, limits_from_args
    from fptmpc.studies.runner import WARMUP_SHOWN_S, run_study
    from fptmpc.studies.spec import StudyError, check_store_level, load_study

    try:
        study = load_study(args.study)
    except StudyError as exc:
        raise BadInput(str(exc)) from None
    for note in getattr(study, "notes", []):
        _say(f"note: {note}")
    if args.batch_size is not None and args.batch_size < 1:
        raise BadInput(f"--batch-size: must be >= 1, got {args.batch_size}")
    out = Path(args.output) if args.output else Path("data") / f"{study.name}.h5"
    if out.suffix not in (".h5", ".hdf5"):
        raise BadInput(f"-o: the output file should end in .h5, got {str(out)!r}")
    _check_output_path(out)
    options = study.store if getattr(args, "store", None) is None else \
        dataclasses.replace(study.store, level=args.store)
    limits = limits_from_args(args)
    try:  # before expanding the study and before any cluster starts
        check_store_level(study, options)
        check_limits(study, out, options, limits)
        scenarios = study.expand()
    except (StudyError, LimitError) as exc:
        raise BadInput(str(exc)) from None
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
                raise BadInput(str(exc)) from None
            # ----
            n_pending = len(store.pending())
            print(f"fptmpc run: study {study.name!r}: {len(scenarios)} scenarios, "
                  f"{len(scenarios) - n_pending} already finished, {n_pending} to run on "
                  f"{where} -> {out}", flush=True)
            if n_pending:
                if client is None:
                    client = stack.enter_context(open_client(**cluster))
                if not external:  # on the embedded workers (or here, --serial), in parallel
                    _compile_phase(client, [scenarios[i].config for i in store.pending()],
                                   [scenarios[i] for i in store.pending()])
                try:
                    report = run_study(scenarios, store, client, batch_size=args.batch_size)
                except StoreDiskFull as exc:  # finished rows are kept; a rerun resumes
                    disk_full = exc
        except ClusterError as exc:
            raise BadInput(str(exc)) from None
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
        from fptmpc.cli.analysis import write_figures, write_paper_outputs
        from fptmpc.engine.presets import PAPER_SCENARIOS

        paper = set(PAPER_SCENARIOS) <= {s.name for s in scenarios}
        try:  # the paper's set for the paper study, else the study's default figures
            paths = (write_paper_outputs if paper else write_figures)(out, Path(args.figures))
        except ValueError as exc:
            raise BadInput(f"--figures: {exc}") from None
        print(f"fptmpc run: wrote {len(paths)} figure/table files into {args.figures}:")
        for p in paths:
            print(f"  {p}")
    return 0


#: bytes the store adds to the output's name for its lock and temporary files
#: (".NAME.creating-PID", "NAME.lock")
_NAME_SLACK = 24


def _check_output_path(out: Path) -> None:
    """Refuse (BadInput, one line) an output path whose name the file system cannot hold
    (with room for the lock and temporary names), or whose directory cannot hold files
    at all (a pseudo file system such as /proc): said as what fails, before any size
    estimate blames the free space."""
    import errno
    import tempfile

    here = out.absolute().parent
    while not here.exists() and here != here.parent:
        here = here.parent
    try:
        name_max = os.pathconf(here, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    for part in out.absolute().parts:
        n = len(os.fsencode(part))
        if n > name_max:
            raise BadInput(f"-o: the name {part[:40]!r}... is {n} bytes, longer than the "
                           f"{name_max} bytes a file name can have on this file system; "
                           f"choose a shorter name")
    n = len(os.fsencode(out.name))
    if n + _NAME_SLACK > name_max:
        raise BadInput(f"-o: the file name is {n} bytes; at most {name_max - _NAME_SLACK} "
                       f"bytes fit on this file system (the run adds up to {_NAME_SLACK} for "
                       f"its lock and temporary files); choose a shorter name")
    if not here.is_dir():
        raise BadInput(f"-o: {here} is not a directory; choose a directory for the output")
    try:
        with tempfile.TemporaryFile(dir=here):
            pass
    except OSError as exc:
        if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            return  # read-only or not ours: the store names the place and the fix
        if exc.errno == errno.ENOSPC:
            return  # a full disk: the size check says how much is needed
        raise BadInput(f"-o: cannot create a file in {here} ({exc.strerror}); it does not "
                       f"hold ordinary files (e.g. /proc or /sys): choose a directory on a "
                       f"disk") from None


def _compile_phase(client, configs: list, specs: list) -> None:
    """Compile (first run on this machine) or load the scenario kernels before the run, in
    parts on the embedded cluster's workers at the same time (in this process for
    --serial): the run's timed scenarios then load them from the on-disk cache, and compile
    time stays out of the run's rate and ETA.  Says what it compiles, a heartbeat of every
    compile longer than 2 s, and how long it took."""
    from fptmpc.engine.prepare import describe, kernel_groups
    from fptmpc.studies.runner import prepare_kernels, study_plants

    groups = kernel_groups(configs)
    what = "; ".join(describe(c) for c in groups[:3]) + (" ..." if len(groups) > 3 else "")
    _say(f"preparing kernels: {len(groups)} kernel set{'s' if len(groups) != 1 else ''} "
         f"({what})")
    try:
        rep = prepare_kernels(client, configs, _say, study_plants(specs))
    except ValueError as exc:  # a plant whose kernel cannot be generated (its f's message)
        raise BadInput(str(exc)) from None
    split = ", ".join(f"{p.part} {p.seconds:.1f} s" for p in rep.parts)
    if rep.compiled:
        print(f"fptmpc run: kernels compiled in {rep.seconds:.1f} s ({rep.compiled} compiled, "
              f"{rep.loaded} loaded; {split}; cached on disk: later runs load them)",
              flush=True)
    elif rep.parts:  # --serial: loaded here
        print(f"fptmpc run: kernels loaded from the on-disk cache in {rep.seconds:.1f} s",
              flush=True)
    else:
        print(f"fptmpc run: kernels found in the on-disk cache ({rep.seconds:.1f} s); each "
              f"worker loads them", flush=True)
