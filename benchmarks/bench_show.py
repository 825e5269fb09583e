"""Benchmark: `fptmpc show`'s estimates against a real `fptmpc run` of the same study.

    python benchmarks/bench_show.py [--study benchmarks/study200.toml] [--workers 2]

Steps, each a fresh ``python -m fptmpc.cli`` process (what a user types):

1. ``fptmpc run STUDY --workers N`` with an EMPTY kernel cache (a temporary
   ``FPTMPC_CACHE_DIR``): the whole command's wall time and the client's compile ("compiled
   in X s", printed by the run);
2. the same run again into a new file with that cache now warm: the command's wall time;
   the cold cache's cost is the difference of the two (the client's compile plus what the
   workers compile or load on their first scenario);
3. ``fptmpc show STUDY --json --workers N`` (the built-in speed) and, if asked
   (``--calibrate``), ``show --calibrate`` on the warm cache: its run-time and compile
   estimates.

Prints one line per step and a JSON line with every number; the ratios are
measured / estimated (run: the warm command's wall time; compile: the client's cold
compile as the run prints it).  The numbers in benchmarks/RESULTS.md ("Outputs and
`fptmpc show` estimates") come from this script; the machine is shared, so expect ±50 %
between runs.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _cli(args: list[str], cache: str) -> tuple[float, str]:
    env = dict(os.environ, FPTMPC_CACHE_DIR=cache)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "fptmpc.cli", *args], env=env, cwd=ROOT,
                         capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({out.returncode}):\n{out.stderr}")
    return wall, out.stdout


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default=str(ROOT / "benchmarks" / "study200.toml"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--calibrate", action="store_true", help="also time show --calibrate")
    args = ap.parse_args(argv)
    w = str(args.workers)
    shown = os.path.relpath(args.study, ROOT) if Path(args.study).is_absolute() else args.study
    print(f"study {shown}, {args.workers} workers, {os.cpu_count()} CPUs, load average "
          f"at start {os.getloadavg()[0]:.2f}", flush=True)
    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="fptmpc-bench-show-") as tmp:
        cache = str(Path(tmp) / "cache")
        wall, out = _cli(["run", args.study, "-o", f"{tmp}/cold.h5", "--workers", w], cache)
        m = re.search(r"compiled in ([0-9.]+) s", out)
        res["cold_compile_s"] = float(m.group(1)) if m else float("nan")
        res["cold_run_wall_s"] = wall
        print(f"1. cold cache: command {wall:.1f} s, of which compile "
              f"{res['cold_compile_s']:.1f} s in the client", flush=True)
        print("   " + "\n   ".join(ln for ln in out.splitlines() if ln.strip()), flush=True)
        wall, out = _cli(["run", args.study, "-o", f"{tmp}/warm.h5", "--workers", w], cache)
        res["warm_run_wall_s"] = wall
        m = re.search(r"ran (\d+) scenarios in ([0-9.]+) s", out)
        res["warm_run_rate_wall_s"] = float(m.group(2)) if m else float("nan")
        res["scenarios"] = float(m.group(1)) if m else float("nan")
        res["cold_extra_s"] = res["cold_run_wall_s"] - wall
        print(f"2. warm cache: command {wall:.1f} s (the run's own clock: "
              f"{res['warm_run_rate_wall_s']:.1f} s); a cold cache cost "
              f"{res['cold_extra_s']:.1f} s more", flush=True)
        print("   " + "\n   ".join(ln for ln in out.splitlines() if ln.strip()), flush=True)
        shows = [("built-in", [])] + ([("calibrated", ["--calibrate"])] if args.calibrate
                                      else [])
        for label, extra in shows:
            _, out = _cli(["show", args.study, "--json", "--workers", w, *extra], cache)
            e = json.loads(out)["estimate"]
            res[f"{label}_wall_estimate_s"] = e["wall_s"]
            res[f"{label}_compile_estimate_s"] = e["compile_s"]
            ratio = res["warm_run_wall_s"] / e["wall_s"]
            cratio = res["cold_compile_s"] / e["compile_s"]
            res[f"{label}_ratio_run"] = ratio
            res[f"{label}_ratio_compile"] = cratio
            print(f"3. show ({label}): run ~{e['wall_s']:.1f} s (measured / estimated = "
                  f"{ratio:.2f}), compile ~{e['compile_s']:.0f} s (measured / estimated = "
                  f"{cratio:.2f})", flush=True)
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
