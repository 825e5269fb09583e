"""``fptmpc fields [PATTERN ...] [--markdown | --json]``: the configuration field reference.

Every field of a scenario (the dotted paths a study file sets, e.g. ``cost.A_x``) with its
type, default, unit, allowed range, one-line meaning and whether the paper gives its value,
read from ``fptmpc.engine.config.describe_fields()``; then the parameters of every
registered plant kind (set as ``exact.params.k``, ``approximate.params.k``,
``generator.params.k``) with the scenario's default in each role.

Defaults are written as they are written in a study file (TOML: ``"tamed"``, ``true``,
``inf``, ``[]``).  ``--markdown`` prints the same reference as Markdown; docs/fields.md is
exactly that output (``fptmpc fields --markdown > docs/fields.md``).  ``PATTERN`` keeps
only the fields whose path contains one of the patterns.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = ["add_fields_parser", "field_rows", "format_text", "format_markdown", "cmd_fields",
           "REGENERATE"]

#: the command that writes docs/fields.md
REGENERATE = "fptmpc fields --markdown > docs/fields.md"

_PLANT_PARAM = re.compile(r"^<role>\.(?P<what>params|units)\.(?P<name>[^ ]+) "
                          r"\((?P<kind>[^)]+)\)$")


@dataclass(frozen=True)
class FieldRow:
    """One line of the reference: a scenario field, or one parameter of one plant kind
    (``kind`` set, ``path`` = the parameter's name, ``by_role`` = the scenario's
    default in each role whose plant is of that kind)."""

    path: str
    type: str
    default: str
    unit: str
    range: str
    doc: str
    paper: bool
    kind: str = ""
    by_role: str = ""


def toml_value(value: Any) -> str:
    """``value`` as a study file (TOML) writes it: ``"text"``, ``true``, ``1e-06``, ``inf``,
    ``[0.1, 0.2]``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        if math.isnan(value):
            return "nan"
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if value is None:
        return ""
    return str(value)


def _role_defaults(kind: str, name: str) -> str:
    """``exact 1.0, approximate 1.2, generator 0.9``: the scenario defaults of parameter
    ``name`` in every role whose default plant is of ``kind``."""
    from fptmpc.engine.config import PLANT_ROLES, ScenarioConfig

    default = ScenarioConfig()
    parts = []
    for role in PLANT_ROLES:
        plant = getattr(default, role)
        if plant.kind == kind and name in plant.params:
            parts.append(f"{role} {toml_value(float(plant.params[name]))}")
    return ", ".join(parts)


def field_rows(patterns: Sequence[str] = ()) -> list[FieldRow]:
    """The reference rows in ``describe_fields()`` order, filtered by ``patterns``
    (substrings of the dotted path; for plant parameters of ``<kind>.<name>`` and of
    ``params.<name>``)."""
    from fptmpc.engine.config import describe_fields

    rows = []
    for info in describe_fields():
        match = _PLANT_PARAM.match(info.path)
        if match:
            kind, name, what = match["kind"], match["name"], match["what"]
            label = name if what == "params" else f"units.{name}"
            row = FieldRow(label, info.type, toml_value(info.default), info.unit, info.range,
                           info.doc, info.paper, kind=kind, by_role=_role_defaults(kind, name))
            keys = (f"{kind}.{label}", f"{what}.{name}")
        else:
            row = FieldRow(info.path, info.type, toml_value(info.default), info.unit,
                           info.range, info.doc, info.paper)
            keys = (info.path,)
        if not patterns or any(p in k for p in patterns for k in keys):
            rows.append(row)
    return rows


def _split(rows: Iterable[FieldRow]) -> tuple[list[FieldRow], dict[str, list[FieldRow]]]:
    fields: list[FieldRow] = []
    plants: dict[str, list[FieldRow]] = {}
    for row in rows:
        if row.kind:
            plants.setdefault(row.kind, []).append(row)
        else:
            fields.append(row)
    return fields, plants


def _yes(flag: bool) -> str:
    return "yes" if flag else ""


def _columns(table: list[list[str]]) -> list[str]:
    """Rows of cells, every column but the last padded to its widest cell."""
    widths = [max(len(r[i]) for r in table) for i in range(len(table[0]) - 1)]
    return ["  ".join([c.ljust(w) for c, w in zip(r, widths, strict=False)] + [r[-1]]).rstrip()
            for r in table]


def format_text(rows: Sequence[FieldRow]) -> str:
    """The reference as aligned plain-text columns (what ``fptmpc fields`` prints)."""
    fields, plants = _split(rows)
    out: list[str] = []
    if fields:
        head = ["FIELD", "TYPE", "DEFAULT", "UNIT", "RANGE", "PAPER", "MEANING"]
        out += _columns([head] + [[r.path, r.type, r.default, r.unit, r.range, _yes(r.paper),
                                   r.doc] for r in fields])
    for kind, params in plants.items():
        if out:
            out.append("")
        out.append(f"plant kind {kind!r}: set as <role>.params.NAME, <role> = exact, "
                   "approximate or generator")
        head = ["NAME", "TYPE", "KIND DEFAULT", "UNIT", "RANGE", "PAPER", "SCENARIO DEFAULT",
                "MEANING"]
        out += _columns([head] + [[r.path, r.type, r.default, r.unit, r.range, _yes(r.paper),
                                   r.by_role or "-", r.doc] for r in params])
    return "\n".join(out) + "\n"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _code(text: str) -> str:
    return f"`{text}`" if text else ""


def _md_table(head: list[str], body: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in body]
    return lines


def format_markdown(rows: Sequence[FieldRow]) -> str:
    """The reference as Markdown: docs/fields.md is this text for all fields."""
    fields, plants = _split(rows)
    out = [
        "# Configuration fields",
        "",
        f"Generated from the code by `{REGENERATE}`; do not edit by hand.",
        "",
        "Every scenario field is a dotted path that a study file sets in `[base]`, "
        "`[grid]` or a `[[scenario]]` table (for example `cost.A_x = 0.05`). *Paper* "
        "marks the fields whose value the paper gives; every other default is this "
        "project's choice, explained in [method.md](method.md) §6. Units `m` and `N` are "
        "those of the default (Duffing) plants.",
    ]
    groups: dict[str, list[FieldRow]] = {}
    for row in fields:
        group = row.path.split(".", 1)[0] if "." in row.path else ""
        groups.setdefault(group, []).append(row)
    head = ["field", "type", "default", "unit", "range", "paper", "meaning"]
    for group, members in groups.items():
        out += ["", f"## `{group}`" if group else "## Scenario", ""]
        out += _md_table(head, [[_code(r.path), r.type, _code(r.default), r.unit, r.range,
                                 _yes(r.paper), r.doc] for r in members])
    for kind, params in plants.items():
        out += ["", f"## Plant kind `{kind}`", "",
                f"Parameters of {'an' if kind[0] in 'aeiou' else 'a'} `{kind}` plant, set as "
                "`exact.params.NAME`, "
                "`approximate.params.NAME` or `generator.params.NAME`. *Kind default* is "
                "the value a plant of this kind takes when its parameter is left out; "
                "*scenario default* is the value each role has when the study does not set "
                "it.", ""]
        out += _md_table(["parameter", "type", "kind default", "unit", "range", "paper",
                          "scenario default", "meaning"],
                         [[_code(r.path), r.type, _code(r.default), r.unit, r.range,
                           _yes(r.paper), r.by_role, r.doc] for r in params])
    return "\n".join(out) + "\n"


def format_json(rows: Sequence[FieldRow]) -> str:
    """The reference as a JSON list of objects (defaults as TOML text)."""
    keys = ("path", "type", "default", "unit", "range", "doc", "paper", "kind", "by_role")
    return json.dumps([{k: getattr(r, k) for k in keys} for r in rows], ensure_ascii=False,
                      indent=1) + "\n"


def add_fields_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``fields`` subcommand on an argparse ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "fields", help="list every configuration field: type, default, unit, range, meaning",
        description="List every scenario field a study file can set (dotted paths such as "
                    "cost.A_x) with its type, default, unit, allowed range, one-line meaning "
                    "and whether the paper gives it, then the parameters of every plant kind. "
                    f"docs/fields.md is generated by: {REGENERATE}")
    p.add_argument("patterns", nargs="*", metavar="PATTERN",
                   help="show only fields whose path contains PATTERN (e.g. cost, solver.phi)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--markdown", action="store_true", help="print Markdown tables")
    fmt.add_argument("--json", action="store_true", help="print a JSON list")
    p.set_defaults(func=cmd_fields)
    return p


def cmd_fields(args: argparse.Namespace) -> int:
    """Handler of ``fptmpc fields``; prints the reference, returns the exit code
    (2 when no field matches the patterns)."""
    import sys

    rows = field_rows(args.patterns)
    if not rows:
        print(f"fptmpc fields: error: no field path contains {' or '.join(args.patterns)}; "
              f"run `fptmpc fields` for the full list", file=sys.stderr)
        return 2
    if args.markdown:
        text = format_markdown(rows)
    elif args.json:
        text = format_json(rows)
    else:
        text = format_text(rows)
    sys.stdout.write(text)
    return 0
