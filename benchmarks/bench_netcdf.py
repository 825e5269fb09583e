"""Benchmark: study file bytes per scenario at each store level, to compare two versions
of the store (issue 24: schema 3's char-array text, integer solver codes, left-out
certificate arrays against schema 2).

    python benchmarks/bench_netcdf.py --results /tmp/results.pkl

computes the results once (the 8 paper scenarios of 10 s, ``studies/paper.toml``, a
100-scenario grid of 10 s paper-size scenarios: 10 controller.A x 5 cost.A_x x 2
cost.alpha_x, and the 200 scenarios of 2 s of ``benchmarks/study200.toml``) and keeps
them in the pickle; a later run with the same ``--results`` only
writes the files, so the same results can be written by another checkout of fptmpc
(``PYTHONPATH=OLD_CHECKOUT python OLD_CHECKOUT/benchmarks/...`` or this script run from
there).  Writes the paper study at the levels metrics, summary and full and the
two grids at the summary level through ``StudyStore`` (as ``fptmpc run``
does), each in 8 / 20-row writes, and prints bytes per scenario (file size over its
scenarios, table and metadata included) and a JSON line.  benchmarks/RESULTS.md
("Outputs: schema 3") quotes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

GRID100 = """
[study]
name = "grid100"
[base]
T = 10.0
controller.phi_gain = 3.0
[grid]
"controller.A" = [-3.0, -2.5, -2.0, -1.6, -1.3, -1.0, -0.8, -0.6, -0.45, -0.3]
"cost.A_x" = [0.05, 0.07, 0.1, 0.14, 0.2]
"cost.alpha_x" = [2.0, 4.0]
"""


def _studies():
    from fptmpc.studies.spec import parse_study

    paper = parse_study((ROOT / "studies" / "paper.toml").read_text(), source="paper.toml")
    s200 = parse_study((ROOT / "benchmarks" / "study200.toml").read_text(),
                       source="study200.toml")
    return {"paper": paper, "grid100": parse_study(GRID100, source="grid100.toml"),
            "study200": s200}


def _results(path: Path) -> dict[str, list]:
    out = pickle.loads(path.read_bytes()) if path.exists() else {}
    missing = {name: st for name, st in _studies().items() if name not in out}
    if missing:
        from fptmpc.engine.closed_loop import run_scenario

        out.update({name: [run_scenario(s.config) for s in st.expand()]
                    for name, st in missing.items()})
        path.write_bytes(pickle.dumps(out))
    return out


def _write(path: Path, study, results: list, level: str, per_write: int) -> int:
    from fptmpc.store.writer import StudyStore

    sc = study.expand()
    opts = dataclasses.replace(study.store, level=level)
    with StudyStore.open(path, study, sc, options=opts) as store:
        for lo in range(0, len(sc), per_write):
            store.write([(i, results[i], 0.1) for i in range(lo, min(lo + per_write,
                                                                      len(sc)))])
    return os.path.getsize(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", required=True, type=Path,
                    help="pickle of the results (computed and saved if missing)")
    args = ap.parse_args()
    results = _results(args.results)
    studies = _studies()
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("paper", level, 8) for level in ("metrics", "summary", "full")]
        cases += [("grid100", "summary", 20), ("study200", "summary", 20)]
        for name, level, per_write in cases:
            n = len(results[name])
            size = _write(Path(tmp) / f"{name}-{level}.h5", studies[name], results[name],
                          level, per_write)
            out[f"{name}/{level}"] = size / n
            print(f"{name:8s} {level:8s} {n:4d} scenarios {size / 1e3:9.1f} kB "
                  f"{size / n / 1e3:8.1f} kB per scenario")
    import fptmpc.store.format as fmt

    print(json.dumps({"schema_version": fmt.SCHEMA_VERSION, "bytes_per_scenario": out}))


if __name__ == "__main__":
    main()
