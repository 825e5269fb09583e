"""Study files: TOML text -> validated :class:`StudySpec` -> list of :class:`ScenarioSpec`.

A study file has these tables (nothing in it is evaluated as code)::

    [study]                      # required
    name = "sensitivity"         # letters, digits, "-", "_", "."; names the output file
    description = "..."          # optional
    repeats = 1                  # optional, >= 1; repeats of every scenario (timing studies)

    [base]                       # optional: scenario fields, nested tables or dotted keys
    T = 1.0
    cost.A_x = 0.1

    [grid]                       # optional: Cartesian product of the listed values
    "controller.A" = [-3.0, -0.3]

    [zip]                        # optional: equal-length lists varied together
    N = [6, 8]
    "solver.iterations" = [100, 150]

    [[scenario]]                 # optional: named scenarios, each with field overrides
    name = "fast-loose-sharp"
    controller.A = -3.0

    [plants.pendulum]            # optional: a plant defined once, used by several roles
    kind = "expression"          # the keys a role takes: kind, f, coords, inputs,
    f = "-(g/l)*sin(x) - c*v + u/(m*l**2)"   # params.<name>, units.<name>
    params = { g = 9.81, l = 0.5, c = 0.2, m = 1.0 }
    # used as  exact.plant = "pendulum"  (in [base] or a [[scenario]]), with the role's
    # own params/units on top:  approximate.plant = "pendulum"  approximate.params.m = 1.2

    [sample]                     # optional: a sampled design (studies/sampling.py)
    n = 1000                     # draws; method random | lhs | sobol | halton | saltelli
    method = "lhs"
    seed = 7                     # integer >= 0: the draws are a function of the file
    "exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }

    [store]                      # optional: what the HDF5 file keeps
                                 # (fptmpc.store.inputs.StoreOptions)
    level = "summary"            # "metrics" | "summary" (default) | "full"
    trajectory_step = 0.05       # s, summary level: trajectory sample step (default dt_h)
    float32 = false              # store trajectories as float32

Expansion order: named scenarios (outermost), grid (product in file order), zip, the
draws of [sample], repeat.  So every named scenario x grid point x zip position gets the
same n draws (draw i has the same values everywhere); without named scenarios, grid and
zip, the study is the draws alone.  A sampled field may be set in [base] (the draws
replace it) but not be a [grid]/[zip] axis or a named scenario's override.  The draws are
made once, when the file is parsed, from its [sample] table alone, so expanding the same
file gives the same table on any machine, and a resume the same scenario ids.  When the
config declares ``noise.seed`` and the file sets it nowhere, every scenario of a sampled
study gets ``noise.seed = [sample] seed``.  ``[zip]`` lists may repeat a value; two zip
positions that are equal in every list (the same scenario twice) are refused.

Plant references are resolved when the study is parsed: ``<role>.plant = "NAME"`` stands
for the keys of ``[plants.NAME]`` written in that table under ``<role>.`` (the role's own
``params``/``units`` keys win), so the expanded scenarios, their config JSON and ids are
those of the same study written without ``[plants]``.  A role that references a plant may
not set kind, f, coords or inputs itself.  Axes: ``exact.params.X`` varies one role, as
always; ``plants.NAME.params.X`` varies the shared definition: every role referencing NAME
that does not set params.X itself.
Every error is a ``StudyError`` (a ``ValueError``) whose text names the file, the key
and the fix.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import os
import re
import stat
import tomllib
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fptmpc.engine.config import (
    PLANT_ROLES,
    ConfigError,
    NameList,
    ScalarOrList,
    ScenarioConfig,
    TextOrList,
    config_replace,
    config_to_flat,
    field_declaration,
    field_paths,
    is_plant_path,
    plant_coordinates,
)
from fptmpc.engine.expression_tree import parse_expression
from fptmpc.store.inputs import StoreOptions, scenario_id
from fptmpc.studies.sampling import SampleDesign, SampleError, SampleWarning, parse_sample

__all__ = ["StudySpec", "ScenarioSpec", "StudyError", "load_study", "parse_study",
           "check_store_level",
           "MAX_STUDY_BYTES"]

#: largest study file load_study reads [bytes] (1 MiB; the paper study is about 3 kB)
MAX_STUDY_BYTES = 1 << 20

_TABLES = ("study", "base", "grid", "zip", "scenario", "sample", "store", "plants")
#: keys of a [plants.NAME] table besides params.<name> and units.<name>
_PLANT_KEYS = ("kind", "f", "coords", "inputs")
_STORE_KEYS = ("level", "trajectory_step", "float32")
_STUDY_KEYS = ("name", "description", "repeats")
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_TYPE_FIX = {
    float: "write a number, e.g. 0.1",
    int: "write a whole number without a decimal point, e.g. 6",
    bool: "write true or false",
    str: 'write a quoted string, e.g. "fpt"',
    tuple: "write a list of numbers, e.g. [0.0, 0.1]",
    ScalarOrList: "write a number, e.g. 0.1, or a list with one number per coordinate, "
                  "e.g. [0.1, 0.2]",
    NameList: 'write a list of names, e.g. ["q1", "q2"]',
    TextOrList: 'write a quoted string, or a list of them (one per coordinate)',
}


_LABEL = {ScalarOrList: "float", NameList: "a list of names",
          TextOrList: "str or a list of str"}


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class StudyError(ValueError):
    """A study file is invalid; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class ScenarioSpec:
    """One expanded scenario of a study: what to run (its results, read back from the
    study file, are :class:`fptmpc.analysis.reader.Scenario`).

    ``index`` is its row in the HDF5 scenario table; ``id`` the 16-hex content hash
    (see :func:`fptmpc.store.inputs.scenario_id`); ``config_json`` the canonical flat
    config JSON.
    """

    index: int
    id: str
    name: str
    repeat: int
    config: ScenarioConfig
    config_json: str


@dataclass(frozen=True)
class StudySpec:
    """A validated study file (see the module docstring for the format): the definition
    of a study (its results, read back from the study file, are
    :class:`fptmpc.analysis.reader.Study`)."""

    name: str
    description: str
    source: str
    text: str
    repeats: int = 1
    base: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    zip: dict[str, list[Any]] = field(default_factory=dict)
    named: tuple[tuple[str, dict[str, Any]], ...] = ()
    store: StoreOptions = field(default_factory=StoreOptions)
    #: [plants.NAME] definitions (flat keys: kind, f, params.<name>, ...)
    plants: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: per named scenario (one entry without them): role -> the plant it references
    plant_refs: tuple[dict[str, str], ...] = ()
    #: per named scenario: a plants.NAME.params.X axis -> the role paths it sets
    plant_axes: tuple[dict[str, tuple[str, ...]], ...] = ()
    #: the [sample] design (None: no sampled fields)
    sample: SampleDesign | None = None

    @property
    def notes(self) -> list[str]:
        """Remarks about the study that do not stop a run (printed by show and run)."""
        return self.sample.notes() if self.sample is not None else []

    @property
    def sampled(self) -> list[str]:
        """The sampled fields' dotted paths as written in [sample] (file order)."""
        return list(self.sample.fields) if self.sample is not None else []

    @property
    def axes(self) -> list[str]:
        """Dotted config paths that vary across the study (grid, zip, named overrides; a
        ``plants.NAME.params.X`` axis as the role paths it sets)."""
        out: list[str] = []
        for k in list(self.grid) + list(self.zip):
            targets = [t for per in self.plant_axes for t in per.get(k, ())] \
                if k.startswith("plants.") else [k]
            out += [t for t in targets if t not in out]
        for _, over in self.named:
            out += [k for k in over if k not in out]
        return out

    def n_scenarios(self) -> int:
        """Number of scenarios :meth:`expand` produces, without building them."""
        n = max(1, len(self.named))
        for values in self.grid.values():
            n *= len(values)
        if self.zip:
            n *= len(next(iter(self.zip.values())))
        if self.sample is not None:
            n *= self.sample.size
        return n * self.repeats

    def n_configs(self) -> int:
        """Number of distinct configurations (scenarios without the repeats)."""
        return self.n_scenarios() // self.repeats

    def expand(self) -> list[ScenarioSpec]:
        """All scenarios, in table order, each with a validated ScenarioConfig."""
        return list(self.iter_scenarios())

    def iter_scenarios(self) -> Iterator[ScenarioSpec]:
        """The scenarios of :meth:`expand` one at a time (nothing kept)."""
        for c in range(self.n_configs()):
            yield from self._repeats(c)

    def scenario(self, index: int) -> ScenarioSpec:
        """Scenario number ``index`` of :meth:`expand`, built without the others."""
        n = self.n_scenarios()
        if not 0 <= index < n:
            raise IndexError(f"scenario index {index} out of range (the study has {n})")
        c, r = divmod(index, self.repeats)
        return self._repeats(c, only=r)[0]

    def _repeats(self, c: int, only: int | None = None) -> list[ScenarioSpec]:
        """The repeats of configuration number ``c`` (named scenario outermost, then the
        grid in file order with the last axis fastest, then the zip); ``only``: just
        that repeat."""
        grid_keys, zip_keys = list(self.grid), list(self.zip)
        zip_len = len(self.zip[zip_keys[0]]) if zip_keys else 1
        n_draws = self.sample.size if self.sample is not None else 1
        n_combos = self.n_configs() // max(1, len(self.named))
        i_named, j = divmod(c, n_combos)
        g, rest = divmod(j, zip_len * n_draws)
        zi, di = divmod(rest, n_draws)
        changes: dict[str, Any] = {}
        for k in reversed(grid_keys):  # mixed radix: the last grid axis varies fastest
            g, pos = divmod(g, len(self.grid[k]))
            changes[k] = self.grid[k][pos]
        changes = {k: changes[k] for k in grid_keys}
        changes.update({k: self.zip[k][zi] for k in zip_keys})
        if self.sample is not None:
            changes.update(self.sample.row(di))
        sname = self.named[i_named][0] if self.named else None
        if sname is None:
            label = f"{self.name}-{j:05d}"
        elif n_combos == 1:
            label = sname
        else:
            label = f"{sname}-{j:05d}"
        described = dict(changes)

        def where() -> str:  # for an error message only
            return f"scenario {label} ({_describe(described)})" if described else label

        changes = _plant_axis_changes(changes, self.plant_axes, i_named)
        if self.sample is not None and _seeds_noise(self):
            changes["noise.seed"] = self.sample.seed
        changes["name"] = label
        cfg, cjson = self._builder(i_named).build(changes, where)
        first = c * self.repeats
        which = range(self.repeats) if only is None else [only]
        return [ScenarioSpec(first + r, scenario_id(cjson, r),
                             label if r == 0 else f"{label}-r{r}", r, cfg, cjson)
                for r in which]

    def _builder(self, i: int) -> _Builder:
        """The scenario builder of named scenario ``i`` (cached per study object)."""
        cache = self.__dict__.setdefault("_builders", {})
        if i not in cache:
            shape = any(k.rsplit(".", 1)[-1] in _SHAPE_KEYS for k in self.axes + self.sampled)
            cache[i] = _Builder(self._named_config(i), self.source, fast=not shape)
        return cache[i]

    def _named_config(self, i: int) -> ScenarioConfig:
        """[base] with named scenario ``i``'s overrides (cached per study object)."""
        cache = self.__dict__.setdefault("_configs", {})
        if i not in cache:
            if "base" not in cache:
                cache["base"] = _apply(ScenarioConfig(), self.base, self.source, "[base]")
            if self.named:
                sname, over = self.named[i]
                cache[i] = _apply(cache["base"], over, self.source, f"[[scenario]] {sname}")
            else:
                cache[i] = cache["base"]
        return cache[i]


def load_study(path: str | Path) -> StudySpec:
    """Read and validate a study file; raises :class:`StudyError`.

    Only a regular file of at most :data:`MAX_STUDY_BYTES` (1 MiB) is read (a device such
    as /dev/zero or a FIFO is refused before any byte is read)."""
    path = Path(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; refused below anyway
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            st = os.fstat(fh.fileno())
            if not stat.S_ISREG(st.st_mode):
                what = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file"
                raise StudyError(f"{path}: {what}; give a study file (TOML text, see "
                                 f"studies/paper.toml)")
            if st.st_size > MAX_STUDY_BYTES:
                raise StudyError(f"{path}: {st.st_size} bytes; a study file is at most "
                                 f"{MAX_STUDY_BYTES} bytes (1 MiB) of TOML text: give the "
                                 f"study's .toml file, not its results or data")
            data = fh.read(MAX_STUDY_BYTES + 1)  # bounded, also if the file grows meanwhile
    except OSError as exc:
        raise StudyError(f"{path}: cannot read the study file ({exc.strerror})") from None
    if len(data) > MAX_STUDY_BYTES:
        raise StudyError(f"{path}: more than {MAX_STUDY_BYTES} bytes; a study file is at most "
                         f"1 MiB of TOML text")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise StudyError(f"{path}: not UTF-8 text (byte 0x{data[exc.start]:02x} on line "
                         f"{line}); save the study file as UTF-8") from None
    return parse_study(text, source=str(path))


def parse_study(text: str, source: str = "<study>") -> StudySpec:
    """Validate study TOML ``text``; ``source`` names the file in error messages."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        hint = "; a key is given twice (T and \"T\" are the same key): keep one" \
            if "overwrite a value" in str(exc) else ""
        raise StudyError(f"{source}: not valid TOML: {exc}{hint}") from None
    for key in data:
        if key not in _TABLES:
            raise StudyError(f"{source}: unknown table [{key}]{_suggest(key, _TABLES)}; "
                             f"a study file has the tables {', '.join(_TABLES)}")
    head = data.get("study")
    if not isinstance(head, dict):
        raise StudyError(f'{source}: missing [study] table; add [study] with name = "my-study"')
    for key in head:
        if key not in _STUDY_KEYS:
            raise StudyError(f"{source}: [study] {key}: unknown key{_suggest(key, _STUDY_KEYS)}; "
                             f"[study] takes {', '.join(_STUDY_KEYS)}")
    name = head.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise StudyError(f"{source}: [study] name: must be a string of letters, digits, '-', "
                         f"'_' or '.' (it names the output file), got {name!r}")
    description = head.get("description", "")
    if not isinstance(description, str):
        raise StudyError(f"{source}: [study] description: {_TYPE_FIX[str]}")
    repeats = head.get("repeats", 1)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise StudyError(f"{source}: [study] repeats: must be a whole number >= 1, "
                         f"got {repeats!r}")

    plants = _plants(data.get("plants", {}), source)
    base_refs: dict[str, tuple[str, frozenset[str]]] = {}
    base = _fields(data.get("base", {}), source, "[base]", plants, base_refs)
    grid = _axes(data.get("grid", {}), source, "[grid]", plants)
    zipped = _axes(data.get("zip", {}), source, "[zip]", plants, unique=False)
    lengths = {k: len(v) for k, v in zipped.items()}
    if len(set(lengths.values())) > 1:
        listing = ", ".join(f"{k} has {n}" for k, n in lengths.items())
        raise StudyError(f"{source}: [zip]: all zipped axes must have the same length "
                         f"({listing}); give every [zip] list the same number of values "
                         f"or move an axis to [grid]")
    for k in zipped:
        if k in grid:
            raise StudyError(f"{source}: [zip] {k}: also a [grid] axis; list it in one only")
    _check_zip_positions(zipped, source)
    sample = _sample(data["sample"], source, plants) if "sample" in data else None
    for k in (sample.fields if sample is not None else ()):
        if k in grid or k in zipped:
            table = "[grid]" if k in grid else "[zip]"
            raise StudyError(f"{source}: [sample] {k}: also a {table} axis; a field is "
                             f"either sampled or an axis: remove it from one of them")

    store = _store_options(data.get("store", {}), source)
    named_refs: list[tuple[dict[str, tuple[str, frozenset[str]]], set[str]]] = []
    named = _named(data.get("scenario", []), source, plants, named_refs)
    for (sname, _), (_, written) in zip(named, named_refs, strict=True):
        for k in written:  # the keys written there (not those a plant reference wrote)
            if k in grid or k in zipped:
                table = "[grid]" if k in grid else "[zip]"
                raise StudyError(f"{source}: [[scenario]] {sname}: {k} is also a {table} axis; "
                                 f"set it in one place only")
            if sample is not None and k in sample.fields:
                raise StudyError(f"{source}: [[scenario]] {sname}: {k} is also sampled in "
                                 f"[sample] (the draws would replace it); set it in one "
                                 f"place only")
    refs = _effective_refs(base_refs, named_refs)
    plant_axes = _plant_axes(plants, refs, grid, zipped, named, source,
                             {k: [] for k in sample.fields} if sample is not None else {})
    study = StudySpec(name=name, description=description, source=source, text=text,
                      repeats=repeats, base=base, grid=grid, zip=zipped, named=named,
                      store=store, plants=plants,
                      plant_refs=tuple({r: n for r, (n, _) in e.items()} for e in refs),
                      plant_axes=plant_axes if any(plant_axes) else (), sample=sample)
    _check_sweeps(study)
    if sample is not None:
        _check_draws(study)
        for note in sample.notes():  # the CLI prints study.notes instead
            warnings.warn(f"{source}: {note}", SampleWarning, stacklevel=2)
    return study


def _sample(table: Any, source: str, plants: dict[str, dict[str, Any]]) -> SampleDesign:
    """The validated [sample] design (the draws themselves are made on first use)."""
    from fptmpc.studies.limits import Limits

    types: dict[str, type] = {}

    def kind(key: str) -> str:
        types[key] = _plant_axis_type(key, plants, source, "[sample]")
        return "real" if types[key] in (float, ScalarOrList) else "other"

    try:
        design = parse_sample(table, kind, Limits.max_scenarios)
    except SampleError as exc:
        where = "[sample]" if exc.key == "[sample]" else f"[sample] {exc.key}"
        raise StudyError(f"{source}: {where}: {exc.problem}") from None
    for key, dist in design.fields.items():
        if dist.kind == "choice":
            for v in dist.args["values"]:
                _check_value(key, v, types[key], source, "[sample]")
            twins = [v for i, v in enumerate(dist.args["values"])
                     if any(_same_value(v, w) for w in dist.args["values"][:i])]
            if twins:
                raise StudyError(f"{source}: [sample] {key}: value {twins[0]!r} appears "
                                 f"twice in values; list each value once (weights set how "
                                 f"often each is drawn)")
    return design


def _check_draws(study: StudySpec) -> None:
    """Refuse drawn values a field's declaration refuses (its range: checked on the
    column's extremes), and a design whose draws repeat (only choices: the same
    scenario twice)."""
    design = study.sample
    assert design is not None
    draws = design.draws()
    for key, dist in design.fields.items():
        decl = None if is_plant_path(key) or key.startswith("plants.") else \
            field_declaration(key)
        if decl is None or dist.kind == "choice":
            continue
        col = draws[key]
        for v in (min(col), max(col)):
            try:
                decl.check.check(key, v)
            except ConfigError as exc:
                raise StudyError(f"{study.source}: [sample] {key}: a draw of {v!r} is "
                                 f"refused: {exc.problem}; narrow or truncate the "
                                 f"distribution (low/high)") from None
    if all(d.kind == "choice" for d in design.fields.values()):
        seen: dict[tuple, int] = {}
        for i in range(design.size):
            row = tuple(repr(draws[k][i]) for k in design.fields)
            if row in seen:
                listing = ", ".join(f"{k} = {draws[k][i]!r}" for k in draws)
                raise StudyError(f"{study.source}: [sample]: draws {seen[row]} and {i} are "
                                 f"equal ({listing}), the same scenario twice; with only "
                                 f"choice fields make them [grid] axes, or lower n")
            seen[row] = i


def _seeds_noise(study: StudySpec) -> bool:
    """True when the config declares noise.seed and the file sets it nowhere."""
    cache = study.__dict__.get("_seeds_noise")
    if cache is None:
        cache = "noise.seed" in field_paths() and not (
            "noise.seed" in study.base or "noise.seed" in study.grid
            or "noise.seed" in study.zip or "noise.seed" in study.sampled
            or any("noise.seed" in over for _, over in study.named))
        object.__setattr__(study, "_seeds_noise", cache)
    return cache


def _check_zip_positions(zipped: dict[str, list[Any]], source: str) -> None:
    """[zip] lists may repeat values, but not a whole position (the same scenario)."""
    if not zipped:
        return
    keys = list(zipped)
    seen: list[tuple[int, list[Any]]] = []
    for i in range(len(zipped[keys[0]])):
        pos = [zipped[k][i] for k in keys]
        for j, other in seen:
            if _same_value(pos, other):
                listing = ", ".join(f"{k} = {v!r}" for k, v in zip(keys, pos, strict=True))
                raise StudyError(f"{source}: [zip]: positions {j + 1} and {i + 1} are equal "
                                 f"in every list ({listing}), the same scenario twice; "
                                 f"change one, or use [study] repeats")
        seen.append((i, pos))


def _check_sweeps(study: StudySpec) -> None:
    """Refuse a [grid]/[zip] axis over an expression plant's parameter that f uses in no
    scenario (declared-but-unused parameters are allowed, but sweeping one changes
    nothing: most likely a typo of the name)."""
    from fptmpc.engine.expression_tree import parse_expression

    configs = None
    for table, axes in (("[grid]", study.grid), ("[zip]", study.zip),
                        ("[sample]", {k: [] for k in study.sampled})):
        for key in axes:
            parts = key.split(".")
            if len(parts) != 3 or parts[0] not in PLANT_ROLES or parts[1] != "params":
                continue
            role, name = parts[0], parts[2]
            if configs is None:
                configs = [study._named_config(i) for i in range(max(1, len(study.named)))]
            kinds = {getattr(c, role).kind for c in configs} | set(
                study.grid.get(f"{role}.kind", [])) | set(study.zip.get(f"{role}.kind", []))
            if kinds != {"expression"}:
                continue  # a built-in or registered kind checks its parameter names itself
            texts = {getattr(c, role).f for c in configs} | set(
                study.grid.get(f"{role}.f", [])) | set(study.zip.get(f"{role}.f", []))
            used = set()
            for text in texts:
                used |= set(parse_expression(text).params)
            if name not in used:
                raise StudyError(
                    f"{study.source}: {table} {key}: {role}.f uses no parameter {name!r} in "
                    f"any scenario, so this axis would change nothing; sweep one it uses "
                    f"({', '.join(sorted(used)) or 'none'})")


# ----------------------------------------------------------------------------- helpers


def _suggest(key: str, options) -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.6)
    if not close:
        leaf = key.split(".")[-1].lower()
        close = [p for p in options if p.split(".")[-1].lower() == leaf][:1]
    return f" (did you mean {close[0]}?)" if close else ""


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _spell(parts: list[str]) -> str:
    """How a key path reads in TOML: bare segments dotted, others quoted."""
    return ".".join(p if _BARE_KEY.match(p) else json.dumps(p) for p in parts)


def _flatten(data: dict[str, Any], source: str, where: str) -> dict[str, Any]:
    """Nested tables and dotted keys -> ``{"a.b.c": value}``.

    TOML refuses a key written twice the same way, but ``"controller.A"`` (one quoted
    key) and ``controller.A`` (a dotted key or a table) both flatten to controller.A:
    that is refused here, naming both spellings, instead of one silently winning.
    """
    out: dict[str, Any] = {}
    spelled: dict[str, str] = {}

    def walk(table: dict[str, Any], parts: list[str]) -> None:
        for k, v in table.items():
            here = parts + [k]
            if isinstance(v, dict):
                walk(v, here)
                continue
            path = ".".join(here)
            if path in out:
                raise StudyError(f"{source}: {where} {path}: given twice, as {spelled[path]} "
                                 f"and as {_spell(here)}; keep one of them")
            out[path] = v
            spelled[path] = _spell(here)

    walk(data, [])
    return out


def _check_path(key: str, source: str, where: str) -> type:
    paths = field_paths()
    if is_plant_path(key):
        # a plant's own parameters depend on its kind: checked when the scenarios are built
        return float if key.split(".")[1] == "params" else str
    if key == "name":
        raise StudyError(f"{source}: {where} name: scenario names are set by the study "
                         f"(use [[scenario]] name = ... for named scenarios); remove this key")
    if key not in paths:
        head, _, leaf = key.partition(".")
        if head in ("exact", "approximate", "generator") and leaf in ("params", "units"):
            what, example = ("parameters", "100.0") if leaf == "params" else \
                ("parameter units", '"N/m"')
            raise StudyError(f"{source}: {where} {key}: a table of the plant's {what}; "
                             f"name each one, e.g. {head}.{leaf}.k = {example}")
        if head in ("exact", "approximate", "generator") and leaf.split(".")[0] in (
                "param", "parameters", "unit") and "." in leaf:
            right = "params" if leaf.startswith("param") else "units"
            raise StudyError(f"{source}: {where} {key}: no such plant field (did you mean "
                             f"{head}.{right}.{leaf.split('.', 1)[1]}?)")
        if head in ("approximate", "generator") and f"exact.{leaf}" in paths:
            raise StudyError(f"{source}: {where} {key}: only the exact plant (the one the "
                             f"controller drives) has {leaf}; set exact.{leaf}")
        if head in ("exact", "approximate", "generator") and leaf and "." not in leaf:
            raise StudyError(f"{source}: {where} {key}: no such plant field; a plant's own "
                             f"parameters live under {head}.params (did you mean "
                             f"{head}.params.{leaf}?)")
        groups = sorted({p.split(".")[0] for p in paths if "." in p})
        if key in groups:
            raise StudyError(f"{source}: {where} {key}: is a group of fields, not a field; "
                             f"name a field such as {key}.{_first_field(key)}")
        raise StudyError(f"{source}: {where} {key}: no such scenario field"
                         f"{_suggest(key, paths)}; valid fields are dotted paths like "
                         f"cost.A_x, controller.A, solver.method, N, T")
    return paths[key]


def _first_field(group: str) -> str:
    return next(p.split(".", 1)[1] for p in field_paths() if p.startswith(group + "."))


def _check_value(key: str, value: Any, typ: type, source: str, where: str) -> Any:
    ok = {
        float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
        int: lambda v: isinstance(v, int) and not isinstance(v, bool),
        bool: lambda v: isinstance(v, bool),
        str: lambda v: isinstance(v, str),
        tuple: lambda v: isinstance(v, list) and (all(_is_number(x) for x in v) or all(
            isinstance(x, list) and all(_is_number(y) for y in x) for x in v)),
        ScalarOrList: lambda v: _is_number(v) or (isinstance(v, list) and all(
            _is_number(x) for x in v)),
        NameList: lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v),
        TextOrList: lambda v: isinstance(v, str) or (isinstance(v, list) and all(
            isinstance(x, str) for x in v)),
    }[typ]
    if not ok(value):
        raise StudyError(f"{source}: {where} {key}: expected {_LABEL.get(typ, typ.__name__)}, "
                         f"got {value!r}; {_TYPE_FIX[typ]}")
    if typ in (float, tuple, ScalarOrList):
        flat = [value] if not isinstance(value, list) else \
            [y for x in value for y in (x if isinstance(x, list) else [x])]
        for v in flat:
            if isinstance(v, int) and not _fits_float(v):
                raise StudyError(f"{source}: {where} {key}: a {len(str(abs(v)))}-digit number "
                                 f"is beyond the largest float (about 1.8e308); write a "
                                 f"finite number in the field's range")
    if key.endswith(".f") and key.split(".")[0] in PLANT_ROLES + ("plants",) \
            and isinstance(value, str) and value.strip():
        try:  # the expression's syntax and whitelist; its names need the plant's params
            parse_expression(value)
        except ConfigError as exc:
            raise StudyError(f"{source}: {where} {key}: {exc.problem}") from None
        return value
    if is_plant_path(key):
        return value  # depends on the plant kind: validated when the scenarios are built
    decl = field_declaration(key)
    try:  # this one value against its declaration; rules between fields are checked
        if decl is not None:  # when the scenarios are built
            decl.check.check(key, value)
    except ConfigError as exc:
        raise StudyError(f"{source}: {where} {key}: {exc.problem}") from None
    return value


def _fits_float(v: int) -> bool:
    try:
        float(v)
    except OverflowError:
        return False
    return True


def _fields(table: Any, source: str, where: str, plants: dict[str, dict[str, Any]] | None = None,
            refs: dict[str, tuple[str, frozenset[str]]] | None = None) -> dict[str, Any]:
    """The validated flat fields of ``table``, plant references resolved (``refs`` gets
    role -> (plant name, the role's own keys))."""
    if not isinstance(table, dict):
        raise StudyError(f"{source}: {where} must be a table of scenario fields")
    flat = _flatten(table, source, where)
    flat = _resolve_plants(flat, plants or {}, source, where, {} if refs is None else refs)
    for key, value in flat.items():
        typ = _check_path(key, source, where)
        _check_value(key, value, typ, source, where)
    return flat


def _axes(table: Any, source: str, where: str,
          plants: dict[str, dict[str, Any]] | None = None,
          unique: bool = True) -> dict[str, list[Any]]:
    if not isinstance(table, dict):
        raise StudyError(f"{source}: {where} must be a table of axes, e.g. "
                         f'"controller.A" = [-3.0, -0.3]')
    out: dict[str, list[Any]] = {}
    for key, values in _flatten(table, source, where).items():
        typ = _plant_axis_type(key, plants or {}, source, where)
        if not isinstance(values, list) or (typ is tuple and values and
                                            not all(isinstance(v, list) for v in values)):
            raise StudyError(f"{source}: {where} {key}: an axis is a list of values, "
                             f"e.g. {key} = [{_example(typ)}]; got {values!r}")
        if not values:
            raise StudyError(f"{source}: {where} {key}: empty axis; give at least one value "
                             f"or remove the axis")
        seen: list[Any] = []
        for v in values:
            _check_value(key, v, typ, source, where)
            twin = next((s for s in seen if _same_value(v, s)), _NONE) if unique else _NONE
            if twin is not _NONE:
                same = f"value {v!r} appears twice" if repr(v) == repr(twin) else \
                    f"values {twin!r} and {v!r} are equal (the same scenario twice)"
                raise StudyError(f"{source}: {where} {key}: {same}; list each value once")
            seen.append(v)
        out[key] = values
    return out


_NONE = object()


def _same_value(a: Any, b: Any) -> bool:
    """Equal as scenario values: numbers by numeric value (2 == 2.0), lists element-wise."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same_value(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    return a == b


def _example(typ: type) -> str:
    return {float: "0.1, 0.2", int: "6, 8", bool: "true, false", str: '"fpt", "newton"',
            tuple: "[0.0, 0.1], [0.0, 0.2]", ScalarOrList: "0.1, [0.1, 0.2]",
            NameList: '["q1", "q2"]', TextOrList: '"(-k*x + u)/m"'}[typ]


def _named(entries: Any, source: str, plants: dict[str, dict[str, Any]] | None = None,
           refs: list | None = None) -> tuple[tuple[str, dict[str, Any]], ...]:
    if not isinstance(entries, list):
        raise StudyError(f"{source}: scenario: write named scenarios as [[scenario]] tables")
    out: list[tuple[str, dict[str, Any]]] = []
    names: set[str] = set()
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise StudyError(f"{source}: scenario: entry #{i + 1} is {entry!r}, not a table; "
                             f"write each named scenario as a [[scenario]] table with "
                             f'name = "..." and its field overrides')
        sname = entry.get("name")
        if not isinstance(sname, str) or not _NAME_RE.match(sname):
            raise StudyError(f"{source}: [[scenario]] #{i + 1} name: every named scenario "
                             f'needs name = "..." (letters, digits, "-", "_", "."), '
                             f"got {sname!r}")
        if sname in names:
            raise StudyError(f"{source}: [[scenario]] {sname}: name used twice; "
                             f"give each scenario its own name")
        names.add(sname)
        over = {k: v for k, v in entry.items() if k != "name"}
        mine: dict[str, tuple[str, frozenset[str]]] = {}
        out.append((sname, _fields(over, source, f"[[scenario]] {sname}", plants, mine)))
        if refs is not None:
            refs.append((mine, set(_flatten(over, source, f"[[scenario]] {sname}"))))
    return tuple(out)


def _store_options(table: Any, source: str) -> StoreOptions:
    if not isinstance(table, dict):
        raise StudyError(f"{source}: [store] must be a table, e.g. [store] level = \"full\"")
    for key in table:
        if key not in _STORE_KEYS:
            raise StudyError(f"{source}: [store] {key}: unknown key{_suggest(key, _STORE_KEYS)};"
                             f" [store] takes {', '.join(_STORE_KEYS)}")
    try:
        return StoreOptions(**table)
    except ValueError as exc:
        raise StudyError(f"{source}: [store] {exc}") from None


# ----------------------------------------------------------------------------- [plants]


def _plants(table: Any, source: str) -> dict[str, dict[str, Any]]:
    """The validated [plants.NAME] definitions as flat dicts (kind, f, params.<name>, ...)."""
    if not isinstance(table, dict):
        raise StudyError(f"{source}: [plants] must hold one table per plant, e.g. "
                         f'[plants.pendulum] with kind = "expression" and f = "..."')
    out: dict[str, dict[str, Any]] = {}
    for name, defn in table.items():
        where = f"[plants.{name}]"
        if not _NAME_RE.match(name):
            raise StudyError(f"{source}: {where}: a plant name is letters, digits, '-', '_' "
                             f"or '.' (starting with a letter or digit); rename the table")
        if not isinstance(defn, dict):
            raise StudyError(f"{source}: plants.{name}: expected a table of plant keys (kind, "
                             f"f, params, units, ...), got {defn!r}; write [plants.{name}]")
        flat = _flatten(defn, source, where)
        for key, value in flat.items():
            head = key.split(".")[0]
            if key in ("integrator", "u_min", "u_max"):
                raise StudyError(f"{source}: {where} {key}: belongs to the exact role, not to "
                                 f"the plant; set exact.{key} next to exact.plant = \"{name}\"")
            if key == "plant":
                raise StudyError(f"{source}: {where} plant: a plant definition cannot "
                                 f"reference another plant; write its keys here")
            if key not in _PLANT_KEYS and not (head in ("params", "units")
                                               and key.count(".") == 1):
                raise StudyError(f"{source}: {where} {key}: not a plant key; a plant takes "
                                 f"the keys a role takes: {', '.join(_PLANT_KEYS)}, "
                                 f"params.<name>, units.<name>{_suggest(key, _PLANT_KEYS)}")
            typ = _check_path(f"generator.{key}", source, where)
            _check_value(f"plants.{name}.{key}", value, typ, source, where)
        if "kind" not in flat:
            raise StudyError(f'{source}: {where} kind: missing; add kind = "expression" '
                             f"(or the kind of a built-in or registered plant)")
        out[name] = flat
    return out


def _resolve_plants(flat: dict[str, Any], plants: dict[str, dict[str, Any]], source: str,
                    where: str, refs: dict[str, tuple[str, frozenset[str]]]) -> dict[str, Any]:
    """``flat`` with each ``<role>.plant = "NAME"`` replaced by [plants.NAME]'s keys under
    ``<role>.`` (keys the role sets itself win); ``refs`` gets role -> (NAME, own keys)."""
    for role in PLANT_ROLES:
        key = f"{role}.plant"
        if key not in flat:
            continue
        name = flat[key]
        if not isinstance(name, str):
            raise StudyError(f"{source}: {where} {key}: expected the name of a [plants.NAME] "
                             f"table as a quoted string, got {name!r}")
        if name not in plants:
            known = (f"the study defines {', '.join(f'[plants.{n}]' for n in plants)}"
                     if plants else "the study defines no [plants] tables")
            raise StudyError(f"{source}: {where} {key}: no plant {name!r}"
                             f"{_suggest(name, plants)}; {known}: define [plants.{name}] "
                             f"or name one of them")
        own = frozenset(k[len(role) + 1:] for k in flat if k.startswith(role + ".")
                        and k != key)
        for k in _PLANT_KEYS:
            if k in own:
                raise StudyError(f"{source}: {where} {role}.{k}: {role} takes its {k} from "
                                 f'[plants.{name}] ({key} = "{name}"); remove {role}.{k}, or '
                                 f"remove {key} and write the whole plant in this table")
        refs[role] = (name, own)
    if not refs:
        return flat
    out: dict[str, Any] = {}
    for k, v in flat.items():
        role = k.split(".")[0]
        if role in refs and k == f"{role}.plant":
            for pk, pv in plants[refs[role][0]].items():
                if pk not in refs[role][1]:
                    out[f"{role}.{pk}"] = pv
        else:
            out[k] = v
    return out


def _effective_refs(base: dict[str, tuple[str, frozenset[str]]],
                    named: list[tuple[dict[str, tuple[str, frozenset[str]]], set[str]]]
                    ) -> list[dict[str, tuple[str, frozenset[str]]]]:
    """Per named scenario (one entry without them): role -> (plant, the role's own keys),
    [base]'s references updated by the scenario's (one that sets kind or f drops it)."""
    if not named:
        return [dict(base)]
    out = []
    for refs, keys in named:
        eff = {}
        for role in PLANT_ROLES:
            if role in refs:
                eff[role] = refs[role]
            elif role in base and not any(f"{role}.{k}" in keys for k in _PLANT_KEYS):
                own = {k[len(role) + 1:] for k in keys if k.startswith(role + ".")}
                eff[role] = (base[role][0], base[role][1] | own)
        out.append(eff)
    return out


def _plant_axis_type(key: str, plants: dict[str, dict[str, Any]], source: str,
                     where: str) -> type:
    """The value type of an axis: ``plants.NAME.params.X`` (float) or a scenario field."""
    parts = key.split(".")
    if len(parts) == 2 and parts[0] in PLANT_ROLES and parts[1] == "plant":
        raise StudyError(f"{source}: {where} {key}: a plant reference cannot be an axis; "
                         f"write one [[scenario]] per plant ({key} = \"a\" in one, \"b\" in "
                         f"the other)")
    if parts[0] != "plants":
        return _check_path(key, source, where)
    if len(parts) != 4 or parts[2] != "params" or not parts[3]:
        raise StudyError(f"{source}: {where} {key}: an axis over a shared plant is "
                         f"plants.NAME.params.X (a parameter); to vary one role only, use "
                         f"<role>.params.X")
    if parts[1] not in plants:
        known = ", ".join(plants) or "none"
        raise StudyError(f"{source}: {where} {key}: no [plants.{parts[1]}] table"
                         f"{_suggest(parts[1], plants)}; the study's plants: {known}")
    return float


def _plant_axes(plants: dict[str, dict[str, Any]],
                refs: list[dict[str, tuple[str, frozenset[str]]]], grid: dict[str, list[Any]],
                zipped: dict[str, list[Any]], named: tuple[tuple[str, dict[str, Any]], ...],
                source: str, sampled: dict[str, list[Any]] | None = None
                ) -> tuple[dict[str, tuple[str, ...]], ...]:
    """Per named scenario: each plants.NAME.params.X axis -> the role paths it sets (the
    roles referencing NAME that do not set params.X themselves); refused if it would
    change nothing or a role path it sets is also set elsewhere."""
    out: list[dict[str, tuple[str, ...]]] = [{} for _ in refs]
    sampled = sampled or {}
    for table, axes in (("[grid]", grid), ("[zip]", zipped), ("[sample]", sampled)):
        for key in axes:
            if not key.startswith("plants."):
                continue
            _, name, _, param = key.split(".")
            defn = plants[name]
            if defn.get("kind") == "expression" and isinstance(defn.get("f"), str) and \
                    defn["f"].strip() and param not in parse_expression(defn["f"]).params:
                raise StudyError(f"{source}: {table} {key}: plants.{name}.f uses no "
                                 f"parameter {param!r}, so this axis would change nothing")
            for i, eff in enumerate(refs):
                targets = tuple(f"{role}.params.{param}" for role, (n, own) in eff.items()
                                if n == name and f"params.{param}" not in own)
                for t in targets:
                    if t in grid or t in zipped or t in sampled:
                        raise StudyError(f"{source}: {table} {key}: also sets {t}, which is "
                                         f"set elsewhere in the study; set it in one place")
                if targets:
                    out[i][key] = targets
            if not any(key in per for per in out):
                raise StudyError(f"{source}: {table} {key}: no role uses [plants.{name}] "
                                 f"without setting params.{param} itself, so this axis would "
                                 f'change nothing; reference it (exact.plant = "{name}") or '
                                 f"sweep <role>.params.{param}")
    return tuple(out)


def _plant_axis_changes(changes: dict[str, Any],
                        plant_axes: tuple[dict[str, tuple[str, ...]], ...],
                        i_named: int) -> dict[str, Any]:
    """``changes`` with each plants.NAME.params.X axis replaced by the role paths it sets."""
    if not plant_axes:
        return dict(changes)
    targets = plant_axes[i_named]
    out: dict[str, Any] = {}
    for k, v in changes.items():
        if k.startswith("plants."):
            out.update({t: v for t in targets.get(k, ())})
        else:
            out[k] = v
    return out


#: group objects a builder keeps (beyond it, new ones are built as by the general path)
_BUILDER_CACHE = 1 << 16
#: builds checked against the general path's JSON before a builder trusts its pieces
_BUILDER_CHECKS = 4


class _Builder:
    """Scenario configs of one named configuration and their canonical JSON, as
    :func:`_apply` and ``json.dumps(config_to_flat(cfg), sort_keys=True)`` give them,
    bit for bit, with less work per scenario in large grids.

    * A config group that the scenario changes (``controller`` for ``controller.A``) is
      the one the general path built for the same changes of that group: the group
      objects are immutable and a function of the base group and those changes alone,
      so they are kept by (group, changes) and reused; the scenario's config is then the
      base with those groups and its top-level changes, validated as a whole
      (``ScenarioConfig`` checks every cross-field rule on every scenario, as before).
    * The JSON is joined from pieces: each group's entries of the flat dict depend only
      on the group object, so they are encoded once per object; sorted keys keep each
      group's entries together (its keys share the prefix ``group.``).  The first
      builds are compared with the general path's JSON; any difference turns the
      builder off (every scenario then takes the general path).

    ``fast=False`` (a study that sweeps a plant's kind, f, coords or inputs, whose
    number of coordinates may change from scenario to scenario): the general path."""

    def __init__(self, base: ScenarioConfig, source: str, fast: bool = True) -> None:
        self.base, self.source, self.fast = base, source, fast
        self.groups: dict[tuple, Any] = {}
        self.pieces: dict[int, tuple[Any, str]] = {}  # id(group object) -> (it, its JSON)
        self.checks = 0
        self.builds = 0
        self.misses: dict[str, int] = {}  # per group: builds that found no kept object
        names = [f.name for f in dataclasses.fields(base)]
        self.group_names = frozenset(n for n in names
                                     if dataclasses.is_dataclass(getattr(base, n)))
        # sort key of each field's piece: a group's entries sort as "group." does
        self.order = sorted(names, key=lambda n: n + "." if n in self.group_names else n)
        self.top: dict[str, tuple[Any, str]] = {}  # top-level field -> (value, its JSON)

    def general(self, changes: dict[str, Any], where: Any) -> tuple[ScenarioConfig, str]:
        cfg = _apply(self.base, changes, self.source, where())
        return cfg, json.dumps(config_to_flat(cfg), sort_keys=True)

    def build(self, changes: dict[str, Any], where: Any) -> tuple[ScenarioConfig, str]:
        """(config, config JSON) of the base with dotted-path ``changes``; ``where()``
        names the scenario in an error."""
        if not self.fast:
            return self.general(changes, where)
        by_group: dict[str, dict[str, Any]] = {}
        top: dict[str, Any] = {}
        for k, v in changes.items():
            head, dot, _ = k.partition(".")
            if isinstance(v, dict) or (dot and head not in self.group_names):
                return self.general(changes, where)  # a table value, an unknown key
            if dot:
                by_group.setdefault(head, {})[k] = v
            else:
                top[k] = v
        keys = {g: (g, tuple((k, type(v), repr(v)) for k, v in sub.items()))
                for g, sub in by_group.items()}
        self.builds += 1
        found = {g: self.groups.get(key) for g, key in keys.items()}
        if any(obj is None for obj in found.values()):
            cfg, cjson = self.general(changes, where)
            for g, key in keys.items():
                if found[g] is not None:
                    continue
                self.misses[g] = self.misses.get(g, 0) + 1
                # a group whose values rarely repeat (a sampled parameter) is not kept
                rare = self.misses[g] > 256 and 2 * self.misses[g] > self.builds
                if len(self.groups) < _BUILDER_CACHE and not rare:
                    self.groups[key] = getattr(cfg, g)
            return cfg, cjson
        start = copy.copy(self.base)
        for g, obj in found.items():
            object.__setattr__(start, g, obj)
        try:
            cfg = config_replace(start, top)
        except (ValueError, OverflowError):
            return self.general(changes, where)  # raises the general path's error
        cjson = self._json(cfg)
        if self.checks < _BUILDER_CHECKS:
            self.checks += 1
            cfg_ref, ref = self.general(changes, where)
            if ref != cjson or config_to_flat(cfg_ref) != config_to_flat(cfg):
                self.fast = False
                return cfg_ref, ref
        return cfg, cjson

    def _json(self, cfg: ScenarioConfig) -> str:
        """``json.dumps(config_to_flat(cfg), sort_keys=True)`` from cached pieces."""
        flat: dict[str, Any] | None = None
        out = []
        for name in self.order:
            v = getattr(cfg, name)
            if name in self.group_names:
                hit = self.pieces.get(id(v))
                if hit is None or hit[0] is not v:
                    if flat is None:
                        flat = config_to_flat(cfg)
                    entries = sorted(k for k in flat if k.split(".", 1)[0] == name)
                    hit = (v, ", ".join(f"{json.dumps(k)}: {json.dumps(flat[k])}"
                                        for k in entries))
                    if len(self.pieces) < _BUILDER_CACHE:
                        self.pieces[id(v)] = hit
                piece = hit[1]
            else:
                known = self.top.get(name)
                if known is not None and known[0] is v:
                    piece = known[1]
                else:
                    piece = f"{json.dumps(name)}: {json.dumps(v)}"
                    if name not in self.top:  # the base's value, kept
                        self.top[name] = (v, piece)
            if piece:
                out.append(piece)
        return "{" + ", ".join(out) + "}"


def _describe(changes: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v!r}" for k, v in changes.items())


def _apply(cfg: ScenarioConfig, changes: dict[str, Any], source: str,
           where: str) -> ScenarioConfig:
    try:
        return config_replace(cfg, changes)
    except (ValueError, OverflowError) as exc:  # OverflowError: a number beyond float
        msg = str(exc)
        field = exc.path if isinstance(exc, ConfigError) else ""
        if where.startswith("[") and changes and field not in changes:
            # the failing field was not written here (e.g. dt_h/dt after a tiny dt)
            listing = ", ".join(f"{k} = {v!r}" for k, v in list(changes.items())[:6])
            msg += f" ({where} sets {listing}{', ...' if len(changes) > 6 else ''})"
        raise StudyError(f"{source}: {where}: {msg}") from None


#: config paths whose sweep may change the plants' number of coordinates
_SHAPE_KEYS = ("kind", "f", "coords", "inputs")


def check_store_level(study: StudySpec, options: StoreOptions | None = None) -> None:
    """Refuse (StudyError naming ``[store] level``) a study whose scenarios have plants of
    different coordinates (names or number) with one of them d > 1, at a store level that
    keeps arrays ("summary", "full"): a study file labels its ``coord``/``input``
    dimensions once.  ``options`` (default: the study's own [store]) is what the file will
    use."""
    level = (options or study.store).level
    if level == "metrics":
        return
    swept = any(k.rsplit(".", 1)[-1] in _SHAPE_KEYS for k in study.axes + study.sampled)
    configs = (sc.config for sc in study.iter_scenarios()) if swept else \
        (study._named_config(i) for i in range(max(1, len(study.named))))
    seen: dict[tuple, str] = {}
    for cfg in configs:
        seen.setdefault(plant_coordinates(cfg), cfg.exact.kind)
    if len(seen) > 1 and any(len(c) > 1 for c, _ in seen):
        listing = "; ".join(f"{kind}: {', '.join(c)}" for (c, _), kind in seen.items())
        raise StudyError(f"{study.source}: [store] level = {level!r}: the scenarios' plants "
                         f"have different coordinates ({listing}), and a study file names "
                         f"its coordinates once; split the study by plant, or set [store] "
                         f"level = \"metrics\" (or run with --store metrics)")
