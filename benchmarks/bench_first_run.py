"""The first run on a new machine (issue 23 item 3): ``fptmpc run`` from empty kernel caches,
then again with them warm, each output line stamped with the seconds since the command
started; and the CPU seconds of each compile part in fresh processes.

    python benchmarks/bench_first_run.py [--study studies/paper.toml] [--parts] [--new-plant]

Empty caches: ``FPTMPC_CACHE_DIR`` and ``NUMBA_CACHE_DIR`` (numba's cache of the package's
own ``cache=True`` kernels, by default ``engine/__pycache__``) point to new folders in a
temporary directory.  ``--parts``: before the runs, compile the paper kernel set's parts
("solver" and "loop" in two processes at once, then "scenario") and print each one's CPU
time (``time.process_time``), which a loaded machine does not inflate as it does wall time.
``--new-plant``: after the two runs (the engine's own kernels now cached), run
studies/pendulum.toml with a term ``- c3*x**3`` of a fresh random c3 added to its f, so that
its plant kernels are new: a new expression plant's first run.
"""

from __future__ import annotations

import argparse
import os
import random
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_PART = """
import sys, time
from fptmpc import engine
from fptmpc.engine.prepare import compile_part
t0 = time.process_time()
rep = compile_part(engine.paper_scenario("fast-loose-sharp"), sys.argv[1])
print(f"{sys.argv[1]}: {time.process_time() - t0:.2f} s CPU, {rep.seconds:.1f} s wall, "
      f"{rep.compiled} compiled, {rep.loaded} loaded")
"""


def _stamped(cmd: list[str], env: dict[str, str]) -> None:
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env=env, bufsize=1)
    assert p.stdout is not None
    for line in p.stdout:
        print(f"{time.perf_counter() - t0:7.1f}s  {line.rstrip()}", flush=True)
    p.wait()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    print(f"wall {time.perf_counter() - t0:.1f} s, CPU of all its processes {cpu:.1f} s, "
          f"load {os.getloadavg()[0]:.1f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="studies/paper.toml")
    ap.add_argument("--parts", action="store_true")
    ap.add_argument("--new-plant", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="fptmpc-first-run-") as tmp:
        cache = Path(tmp) / "cache"
        cache.mkdir(mode=0o700)
        env = dict(os.environ, FPTMPC_CACHE_DIR=str(cache),
                   NUMBA_CACHE_DIR=str(Path(tmp) / "numba"))
        if args.parts:
            print("compile parts from empty caches (solver and loop at once, then scenario):")
            procs = [subprocess.Popen([sys.executable, "-c", _PART, part], env=env)
                     for part in ("solver", "loop")]
            for p in procs:
                p.wait()
            subprocess.run([sys.executable, "-c", _PART, "scenario"], env=env, check=True)
            env["FPTMPC_CACHE_DIR"] = str(Path(tmp) / "cache2")
            Path(env["FPTMPC_CACHE_DIR"]).mkdir(mode=0o700)
            env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba2")
        for what in ("cold", "warm"):
            print(f"--- {what}: fptmpc run {args.study}")
            _stamped([sys.executable, "-m", "fptmpc.cli", "run", args.study, "-o",
                      str(Path(tmp) / f"{what}.h5")], env)
        if args.new_plant:
            c3 = f"{random.uniform(0.1, 0.9):.6f}"
            src = Path("studies/pendulum.toml").read_text()
            f = 'f = "-(g/l)*sin(x) - c*v + u/(m*l**2)"'
            assert f in src, "studies/pendulum.toml: its f changed; update this benchmark"
            study = Path(tmp) / "new_plant.toml"
            study.write_text(src.replace(f, f[:-1] + f' - {c3}*x**3"'))
            print(f"--- new expression plant: studies/pendulum.toml with - {c3}*x**3 in f")
            _stamped([sys.executable, "-m", "fptmpc.cli", "run", str(study), "-o",
                      str(Path(tmp) / "new_plant.h5")], env)


if __name__ == "__main__":
    main()
