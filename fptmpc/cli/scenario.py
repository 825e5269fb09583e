"""``fptmpc scenario NAME [--json]``: run one paper scenario and print its summary.

NAME is one of engine.presets.PAPER_SCENARIOS (e.g. ``fast-loose-sharp``).
``--json`` prints one JSON object: name, status, reason, diverged_step and every
metric of engine.result.METRIC_NAMES (NaN/inf as null).  Exit code 0 when the
scenario ran bounded (status "ok"), 1 when it diverged or failed, 2 for a bad NAME.
"""

from __future__ import annotations

import argparse
import json
import math

from fptmpc.engine.presets import PAPER_SCENARIOS

__all__ = ["add_scenario_parser", "scenario_summary", "cmd_scenario"]


def add_scenario_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``scenario`` subcommand on an argparse ``add_subparsers()`` object."""
    p = subparsers.add_parser(
        "scenario",
        help="run one of the paper's 8 scenarios and print its summary metrics",
        description="Run one paper scenario (preset defaults: dt = 1 ms, dt_h = 50 ms, "
                    "T = 10 s, N = 6, 100 fpt iterations per horizon) and print its status "
                    "and summary metrics. Exit code 0 if bounded, 1 if diverged or failed.")
    p.add_argument("name", metavar="NAME", choices=PAPER_SCENARIOS,
                   help="one of: " + ", ".join(PAPER_SCENARIOS))
    p.add_argument("--json", action="store_true",
                   help="print one JSON object with status and every metric")
    p.set_defaults(func=cmd_scenario)
    return p


def _jsonable(v: float) -> float | None:
    return v if math.isfinite(v) else None


def scenario_summary(name: str) -> dict:
    """Run paper scenario ``name``; return {name, status, reason, diverged_step, **metrics}."""
    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.engine.presets import paper_scenario

    res = run_scenario(paper_scenario(name))
    out = {"name": name, "status": res.status, "reason": res.reason,
           "diverged_step": int(res.diverged_step)}
    out.update({k: float(v) for k, v in res.metrics.items()})
    return out


def cmd_scenario(args: argparse.Namespace) -> int:
    """Handler of ``fptmpc scenario``; prints the summary, returns the exit code."""
    s = scenario_summary(args.name)
    if args.json:
        print(json.dumps({k: (_jsonable(v) if isinstance(v, float) else v)
                          for k, v in s.items()}))
    else:
        head = f"scenario {s['name']}: {s['status']}"
        if s["status"] != "ok":
            head += f" at step {s['diverged_step']} ({s['reason']})"
        print(head)
        width = max(len(k) for k in s)
        for k, v in s.items():
            if isinstance(v, float):
                print(f"  {k:<{width}}  {v:.6g}")
    return 0 if s["status"] == "ok" else 1
