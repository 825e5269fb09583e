"""``fptmpc status FILE.h5``, ``fptmpc check FILE.h5`` and ``fptmpc upgrade FILE.h5``.

``status`` counts the scenarios of a study file by status, also while a run writes it
(fptmpc/store/read.py :func:`read_status`).  ``check`` verifies that every finished row
of a study file is readable and finite where its status says it should be
(fptmpc/store/read.py :func:`check_study`); exit code 0 if so, 1 if not, 2 if the file
cannot be opened at all.  ``upgrade`` converts a schema 1 or 2 file to schema 3
(fptmpc/store/upgrade.py).
"""

from __future__ import annotations

import argparse
import json
import sys

from fptmpc.cli.errors import BadInput

__all__ = ["add_status_parser", "add_check_parser", "add_upgrade_parser", "cmd_status",
           "cmd_check", "cmd_upgrade"]


def add_status_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``status`` on an argparse ``add_subparsers()`` object."""
    status = subparsers.add_parser(
        "status", help="counts by status of a study file (also while it is being written)",
        description="Print how many scenarios of FILE.h5 are ok, diverged, failed and "
                    "pending, and the reason of each failed one. Safe while a run writes "
                    "the file.")
    status.add_argument("file", metavar="FILE.h5")
    status.add_argument("--json", action="store_true",
                        help="print one JSON object: total, ok, diverged, failed, pending")
    status.set_defaults(func=cmd_status)
    return status


def add_check_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``check`` on an argparse ``add_subparsers()`` object."""
    check = subparsers.add_parser(
        "check", help="verify that every finished row of a study file is readable",
        description="Read every finished row of a study file: its table entries and arrays "
                    "must be readable, and an ok row's trajectories, plans, residuals and "
                    "metrics finite. Exit code 0 if so, 1 if not, 2 if the file cannot be "
                    "opened.")
    check.add_argument("file", metavar="FILE.h5")
    check.add_argument("--quick", action="store_true",
                       help="read each array only at the first and last finished row of "
                            "its group (what a resume does after a clean close)")
    check.set_defaults(func=cmd_check)
    return check


def add_upgrade_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``upgrade`` on an argparse ``add_subparsers()`` object."""
    up = subparsers.add_parser(
        "upgrade", help="convert a study file of schema 1 or 2 to the current schema",
        description="Convert a study file of schema 1 (fptmpc 0.1) or 2 to the current schema "
                    "(3), in place (the original is kept as NAME.schema1.h5 or "
                    "NAME.schema2.h5) or into -o OUT.h5.")
    up.add_argument("file", metavar="FILE.h5")
    up.add_argument("-o", "--output", metavar="OUT.h5", help="write the upgraded file here "
                    "and leave FILE.h5 as it is")
    up.add_argument("--no-backup", action="store_true",
                    help="in place: do not keep the original as NAME.schema<v>.h5")
    up.set_defaults(func=cmd_upgrade)
    return up


def cmd_status(args: argparse.Namespace) -> int:
    """Handler of ``fptmpc status``; prints the counts, returns the exit code."""
    from fptmpc.store.health import StoreError
    from fptmpc.store.read import read_status

    try:
        summary = read_status(args.file)
    except StoreError as exc:
        raise BadInput(str(exc)) from None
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


def cmd_check(args: argparse.Namespace) -> int:
    """Handler of ``fptmpc check``: 0 every finished row readable, 1 not, 2 unopenable."""
    from fptmpc.store.health import StoreError
    from fptmpc.store.read import check_study_isolated

    try:  # in a subprocess: a damaged file can crash the HDF5 library
        report = check_study_isolated(args.file, thorough=not args.quick)
    except StoreError as exc:
        text = str(exc).replace(f"; `fptmpc check {args.file}` reports what is readable", "")
        print(f"fptmpc check: error: {text}", file=sys.stderr)
        return 2
    for line in report.lines():
        print(line)
    return 0 if report.ok else 1


def cmd_upgrade(args: argparse.Namespace) -> int:
    """Handler of ``fptmpc upgrade``; returns the exit code (0 also for a file that is
    already current, 2 if it cannot convert)."""
    from fptmpc.store.format import SCHEMA_VERSION
    from fptmpc.store.health import StoreError
    from fptmpc.store.upgrade import upgrade_file

    try:
        rep = upgrade_file(args.file, output=args.output, keep_backup=not args.no_backup)
    except StoreError as exc:
        print(f"fptmpc upgrade: error: {exc}", file=sys.stderr)
        return 2
    if rep.get("current"):
        print(f"fptmpc upgrade: {args.file}: already schema version {SCHEMA_VERSION} (the "
              f"current one); nothing to do")
        return 0
    kept = f"; the original is kept as {rep['backup']}" if rep["backup"] else ""
    print(f"fptmpc upgrade: {rep['path']}: {rep['rows']} scenarios converted to schema "
          f"{SCHEMA_VERSION} ({rep['groups_before']} array groups -> {rep['groups_after']}){kept}")
    return 0
