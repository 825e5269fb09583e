"""``fptmpc show STUDY.toml``: what a study file will run, without running it.

Prints the scenario count and how it comes about, the axes with their values, the named
scenarios, a sampled design (n, method, seed, each field's distribution and the first few
draws), the store options, the first few expanded configurations (the fields that
differ from the engine defaults) and estimates of the run time (the runner's cost model,
:func:`fptmpc.studies.runner.cost_units`) and of the file size
(:func:`fptmpc.store.writer.estimate_scenario_bytes`).  Studies of more than
``EXACT_LIMIT`` configurations are estimated from an even sample of them.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from fptmpc.cli.errors import BadInput

__all__ = ["add_show_parser", "study_overview", "cmd_show", "EXACT_LIMIT"]

#: configurations evaluated one by one; above this an even sample of SAMPLE is used
EXACT_LIMIT = 5000
SAMPLE = 500
#: draws of a [sample] design printed by show
DRAWS_SHOWN = 5


def _sample_overview(study: Any) -> dict[str, Any] | None:
    design = getattr(study, "sample", None)
    if design is None:
        return None
    draws = design.draws()
    shown = min(DRAWS_SHOWN, design.size)
    return {"n": design.n, "method": design.method, "seed": design.seed,
            "rows": design.size,
            "fields": [{"path": k, "dist": d.kind, "args": d.args, "text": d.describe()}
                       for k, d in design.fields.items()],
            "first_draws": [{k: draws[k][i] for k in design.fields} for i in range(shown)]}


def add_show_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``show`` subcommand on an argparse ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "show", help="dry run: what a study file will run, with run-time and size estimates",
        description="Validate STUDY.toml and print its scenario count, axes, named "
                    "scenarios, the first expanded configurations and estimates of the run "
                    "time and the HDF5 file size. Nothing is run or written.")
    p.add_argument("study", metavar="STUDY.toml")
    p.add_argument("--configs", type=int, default=3, metavar="K",
                   help="expanded configurations to print (default 3)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="workers the run-time estimate assumes (default 2)")
    p.add_argument("--calibrate", action="store_true",
                   help="measure this machine's speed on a short copy of the first scenario "
                        "(compiles the kernels: a few seconds) instead of the built-in figure")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_show)
    return p


def _changed_fields(cfg: Any, defaults: dict[str, Any]) -> dict[str, Any]:
    from fptmpc.engine.config import config_to_flat

    flat = config_to_flat(cfg)
    other_kind = {k.split(".")[0] for k, v in flat.items()
                  if k.endswith(".kind") and defaults.get(k, _MISSING) != v}
    # a role with another plant kind: all its fields (a parameter that happens to equal
    # the default Duffing's, like l = 0.4, is still this plant's own)
    return {k: v for k, v in flat.items() if k != "name" and (
        defaults.get(k, _MISSING) != v or (k.split(".")[0] in other_kind and k.split(".")[1]
                                            in ("kind", "f", "params", "units")))}


_MISSING = object()


def _sample_indices(n: int) -> list[int]:
    if n <= EXACT_LIMIT:
        return list(range(n))
    return sorted({round(i * (n - 1) / (SAMPLE - 1)) for i in range(SAMPLE)})


def study_overview(study: Any, *, configs: int = 3, workers: int = 2,
                   seconds_per_unit: float | None = None) -> dict[str, Any]:
    """Everything ``fptmpc show`` prints, as a JSON-able dict (raises StudyError)."""
    from fptmpc.engine.closed_loop import kernel_key
    from fptmpc.engine.config import ScenarioConfig, config_to_flat
    from fptmpc.store.writer import estimate_scenario_bytes
    from fptmpc.studies.runner import (
        COMPILE_S,
        RUN_START_S,
        SCENARIO_OVERHEAD_S,
        SECONDS_PER_UNIT,
        cost_units,
    )

    n = study.n_scenarios()
    n_configs = study.n_configs()
    spu = SECONDS_PER_UNIT if seconds_per_unit is None else seconds_per_unit
    picked = _sample_indices(n_configs)
    units = size = 0.0
    kernels = set()
    for c in picked:
        cfg = study.scenario(c * study.repeats).config
        units += cost_units(cfg)
        size += estimate_scenario_bytes(cfg, study.store)
        kernels.add(kernel_key(cfg))
    scale = n_configs / len(picked) * study.repeats
    defaults = config_to_flat(ScenarioConfig())
    shown = []
    for c in range(min(configs, n_configs)):
        s = study.scenario(c * study.repeats)
        shown.append({"name": s.name, "id": s.id,
                      "fields": _changed_fields(s.config, defaults)})
    axes = [{"path": k, "table": "grid", "values": v} for k, v in study.grid.items()]
    axes += [{"path": k, "table": "zip", "values": v} for k, v in study.zip.items()]
    compute_s = units * scale * spu
    workers = max(workers, 1)
    overhead_s = RUN_START_S + n * SCENARIO_OVERHEAD_S
    return {
        "name": study.name, "description": study.description, "source": study.source,
        "scenarios": n, "configurations": n_configs, "repeats": study.repeats,
        "named": [name for name, _ in study.named], "axes": axes,
        "named_overrides": sorted({k for _, over in study.named for k in over}),
        "plants": {name: {"kind": defn.get("kind"), "f": defn.get("f"),
                          "used_by": [r for r in ("exact", "approximate", "generator")
                                      if any(refs.get(r) == name
                                             for refs in getattr(study, "plant_refs", ()))]}
                   for name, defn in getattr(study, "plants", {}).items()},
        "sample": _sample_overview(study),
        "notes": list(getattr(study, "notes", [])),
        "store": {"level": study.store.level, "trajectory_step": study.store.trajectory_step,
                  "float32": study.store.float32},
        "configs": shown,
        "estimate": {"compute_s": compute_s, "workers": workers,
                     "wall_s": compute_s / workers + overhead_s, "overhead_s": overhead_s,
                     "compile_s": COMPILE_S * len(kernels), "kernel_sets": len(kernels),
                     "compile_s_per_kernel_set": COMPILE_S,
                     "seconds_per_unit": spu, "calibrated": seconds_per_unit is not None,
                     "file_bytes": int(round(size * scale)),
                     "sampled": len(picked) < n_configs, "evaluated": len(picked)},
    }


def _fmt_values(values: list[Any], limit: int = 8) -> str:
    text = [json.dumps(v) for v in values[:limit]]
    return ", ".join(text) + (f", ... ({len(values)} in all)" if len(values) > limit else "")


def _fmt_seconds(s: float) -> str:
    if s < 120:
        return f"{s:.1f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def _fmt_bytes(b: float) -> str:
    for unit, k in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if b >= k:
            return f"{b / k:.1f} {unit}"
    return f"{b:.0f} B"


def _render(o: dict[str, Any]) -> str:
    lines = [f"study {o['name']!r} ({o['source']})"]
    if o["description"]:
        lines.append(f"  {o['description']}")
    parts = []
    if o["named"]:
        parts.append(f"{len(o['named'])} named")
    for a in o["axes"]:
        if a["table"] == "grid":
            parts.append(f"{len(a['values'])} ({a['path']})")
    zipped = [a for a in o["axes"] if a["table"] == "zip"]
    if zipped:
        parts.append(f"{len(zipped[0]['values'])} (zip of {', '.join(a['path'] for a in zipped)})")
    smp = o.get("sample")
    if smp:
        parts.append(f"{smp['rows']:,} draws ([sample] {smp['method']})")
    if o["repeats"] > 1:
        parts.append(f"{o['repeats']} repeats")
    how = " x ".join(parts) if parts else "1 (no axes)"
    lines.append(f"scenarios: {o['scenarios']:,} = {how}")
    if o["axes"]:
        lines.append("axes:")
        width = max(len(a["path"]) for a in o["axes"])
        for a in o["axes"]:
            lines.append(f"  {a['path']:<{width}}  [{a['table']}] {_fmt_values(a['values'])}")
    if o["named"]:
        lines.append(f"named scenarios ({len(o['named'])}): {', '.join(o['named'])}")
        if o["named_overrides"]:
            lines.append(f"  they set: {', '.join(o['named_overrides'])}")
    for name, pl in o.get("plants", {}).items():
        f = f" f = {json.dumps(pl['f'])}" if pl["f"] else ""
        used = ", ".join(pl["used_by"]) or "no role"
        lines.append(f"plant {name}: kind {pl['kind']}{f}; used by {used}")
    if smp:
        rows = f"{smp['rows']:,} rows = n x (D + 2), " if smp["method"] == "saltelli" else ""
        lines.append(f"sample: n {smp['n']:,}, method {smp['method']}, seed {smp['seed']} "
                     f"({rows}the same draws for every grid point and named scenario):")
        width = max(len(f["path"]) for f in smp["fields"])
        for f in smp["fields"]:
            lines.append(f"  {f['path']:<{width}}  {f['text']}")
        lines.append(f"  first {len(smp['first_draws'])} draws:")
        for i, row in enumerate(smp["first_draws"]):
            vals = ", ".join(f"{k} = {v:.6g}" if isinstance(v, float) else
                             f"{k} = {json.dumps(v)}" for k, v in row.items())
            lines.append(f"    #{i}: {vals}")
    for note in o.get("notes", []):
        lines.append(f"note: {note}")
    st = o["store"]
    step = "dt_h" if st["trajectory_step"] is None else f"{st['trajectory_step']:g} s"
    lines.append(f"store: level {st['level']}, trajectory step {step}, "
                 f"float32 {'yes' if st['float32'] else 'no'}")
    if o["configs"]:
        lines.append(f"first {len(o['configs'])} of {o['configurations']:,} configurations "
                     f"(fields that differ from the engine defaults):")
        for c in o["configs"]:
            fields = ", ".join(f"{k} = {json.dumps(v)}" for k, v in c["fields"].items())
            lines.append(f"  {c['name']}: {fields or '(all defaults)'}")
    e = o["estimate"]
    basis = "measured here (--calibrate)" if e["calibrated"] else \
        "built-in speed; --calibrate measures this machine"
    sample = f"; from {e['evaluated']:,} evenly sampled configurations" if e["sampled"] else ""
    lines.append(f"estimate: run time ~{_fmt_seconds(e['wall_s'])} on {e['workers']} "
                 f"worker(s): {_fmt_seconds(e['compute_s'])} of compute at "
                 f"{e['seconds_per_unit']:.2e} s per cost unit, {basis}; spread over the "
                 f"workers, plus ~{_fmt_seconds(e['overhead_s'])} of start-up and "
                 f"per-scenario overhead{sample}")
    sets = f"{e['kernel_sets']} kernel set{'s' if e['kernel_sets'] != 1 else ''}"
    lines.append(f"          kernel compile ~{_fmt_seconds(e['compile_s'])} more on a machine "
                 f"whose kernel cache is empty ({sets} x {e['compile_s_per_kernel_set']:.0f} s, "
                 f"a cold compile measured by benchmarks/bench_show.py on the development "
                 f"machine, loaded by other jobs); a warm cache loads them in seconds")
    lines.append(f"          file ~{_fmt_bytes(e['file_bytes'])} before compression "
                 f"(store level {st['level']})")
    return "\n".join(lines)


def cmd_show(args: argparse.Namespace) -> int:
    """Handler of ``fptmpc show``; prints the overview, returns the exit code."""
    from fptmpc.studies.spec import StudyError, load_study

    for flag, value, lo in (("--configs", args.configs, 0), ("--workers", args.workers, 1)):
        if value < lo:
            raise BadInput(f"{flag}: must be >= {lo}, got {value}")
    try:
        study = load_study(args.study)
        spu = None
        if args.calibrate:
            from fptmpc.studies.runner import calibrate

            spu = calibrate(study.scenario(0).config)
            if not math.isfinite(spu) or spu <= 0:
                raise BadInput("--calibrate: the measurement failed; run without it")
        overview = study_overview(study, configs=args.configs, workers=args.workers,
                                  seconds_per_unit=spu)
    except StudyError as exc:
        raise BadInput(str(exc)) from None
    print(json.dumps(overview) if args.json else _render(overview))
    return 0
