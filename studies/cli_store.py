"""``fptmpc check FILE.h5`` and ``fptmpc upgrade FILE.h5``.

``check`` verifies that every finished row of a study file is readable and finite
where its status says it should be (studies/store_read.py :func:`check_study`); exit
code 0 if so, 1 if not, 2 if the file cannot be opened at all.  ``upgrade`` converts a
schema 1 file to schema 2 (studies/store_upgrade.py).
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["add_store_parsers", "cmd_check", "cmd_upgrade"]


def add_store_parsers(subparsers) -> None:
    """Register ``check`` and ``upgrade`` on an argparse ``add_subparsers()`` object."""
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

    up = subparsers.add_parser(
        "upgrade", help="convert a study file of schema 1 to the current schema",
        description="Convert a study file written by fptmpc 0.1 (schema 1) to schema 2, in "
                    "place (the original is kept as NAME.schema1.h5) or into -o OUT.h5.")
    up.add_argument("file", metavar="FILE.h5")
    up.add_argument("-o", "--output", metavar="OUT.h5", help="write the upgraded file here "
                    "and leave FILE.h5 as it is")
    up.add_argument("--no-backup", action="store_true",
                    help="in place: do not keep the original as NAME.schema1.h5")
    up.set_defaults(func=cmd_upgrade)


def cmd_check(args: argparse.Namespace) -> int:
    from fptmpc.studies.store_read import StoreError, check_study_isolated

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
    from fptmpc.studies.store_read import StoreError
    from fptmpc.studies.store_upgrade import upgrade_file

    try:
        rep = upgrade_file(args.file, output=args.output, keep_backup=not args.no_backup)
    except StoreError as exc:
        print(f"fptmpc upgrade: error: {exc}", file=sys.stderr)
        return 2
    kept = f"; the original is kept as {rep['backup']}" if rep["backup"] else ""
    print(f"fptmpc upgrade: {rep['path']}: {rep['rows']} scenarios converted to schema 2 "
          f"({rep['groups_before']} array groups -> {rep['groups_after']}){kept}")
    return 0
