"""The sampled design of a study file, read back from the study text the file keeps.

A study file stores its study file's text verbatim (root attribute ``study_text``); its
``[sample]`` table says which fields were sampled, with which distributions, method and
seed.  The drawn values themselves are ordinary parameter columns of the scenario table
(``exact.params.m``).  A sampled shared plant parameter ``plants.NAME.params.X`` is stored
under the role that references the plant (``exact.params.X``): :func:`sample_design`
names that column, and :meth:`fptmpc.analysis.reader.Study.to_dataframe` adds the dotted
name as a column too.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from typing import Any

__all__ = ["SampledDesign", "sample_design", "DESIGN_KEYS"]

#: the design keys of [sample]; every other key is a sampled field
DESIGN_KEYS = ("n", "method", "seed")
_ROLES = ("exact", "approximate", "generator")


@dataclass(frozen=True)
class SampledDesign:
    """``n``, ``method``, ``seed`` of a [sample] table; ``fields`` maps each sampled
    dotted name to its distribution table as written; ``columns`` maps it to the
    scenario-table column that holds its draws."""

    n: int
    method: str
    seed: int
    fields: dict[str, dict[str, Any]] = field(default_factory=dict)
    columns: dict[str, str] = field(default_factory=dict)

    @property
    def rows_per_group(self) -> int:
        """Draws per grid point: n, or n·(D + 2) for a saltelli design."""
        d = len(self.fields)
        return self.n * (d + 2) if self.method == "saltelli" else self.n


def _flatten(table: dict[str, Any], parts: tuple[str, ...] = ()) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in table.items():
        here = parts + (k,)
        if isinstance(v, dict):
            out.update(_flatten(v, here))
        else:
            out[".".join(here)] = v
    return out


def _sampled(table: dict[str, Any]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}

    def walk(sub: dict[str, Any], parts: list[str]) -> None:
        for k, v in sub.items():
            here = parts + [k]
            if isinstance(v, dict) and "dist" not in v and v and all(
                    isinstance(x, dict) for x in v.values()):
                walk(v, here)
            elif isinstance(v, dict):
                out[".".join(here)] = v

    walk({k: v for k, v in table.items() if k not in DESIGN_KEYS}, [])
    return out


def _plant_column(key: str, data: dict[str, Any], params: list[str]) -> str:
    """The role column a sampled ``plants.NAME.params.X`` is stored under."""
    _, name, _, param = key.split(".", 3)
    tables = [_flatten(data.get("base", {}))] + [
        _flatten(s) for s in data.get("scenario", []) if isinstance(s, dict)]
    for role in _ROLES:
        col = f"{role}.params.{param}"
        if col in params and any(t.get(f"{role}.plant") == name and col not in t
                                 for t in tables):
            return col
    return next((f"{r}.params.{param}" for r in _ROLES if f"{r}.params.{param}" in params),
                key)


def sample_design(study: Any) -> SampledDesign | None:
    """The [sample] design of ``study`` (a :class:`fptmpc.analysis.reader.Study`), None
    for a study without one (or whose text the file does not keep)."""
    text = study.attrs.get("study_text", "")
    if not isinstance(text, str) or "sample" not in text:
        return None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None
    table = data.get("sample")
    if not isinstance(table, dict):
        return None
    fields = _sampled(table)
    params = study.param_names
    columns = {k: (_plant_column(k, data, params) if k.startswith("plants.") else k)
               for k in fields}
    return SampledDesign(n=int(table.get("n", 0)), method=str(table.get("method", "random")),
                         seed=int(table.get("seed", 0)), fields=fields, columns=columns)
