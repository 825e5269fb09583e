"""Helpers that more than one test file uses: study files written from synthetic arrays
(values chosen here, so a test can check what the reader and the figures return) and from
real short runs through the public studies API.

Not a test module (pytest collects only ``test_*.py``); the test files import it as
``helpers`` (``tests/`` is on ``pythonpath`` in pyproject.toml).
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterable
from pathlib import Path

import h5py
import numpy as np

from fptmpc.engine.config import ScenarioConfig, config_replace, config_to_flat
from fptmpc.engine.result import METRIC_NAMES, result_shapes
from fptmpc.engine.status import SolverStatus

# ------------------------------------------------------------------ synthetic study files
PAPER = (
    "fast-loose-sharp", "fast-loose-soft", "fast-strict-sharp", "fast-strict-soft",
    "slow-loose-sharp", "slow-loose-soft", "slow-strict-sharp", "slow-strict-soft",
)
PAPER_AXES = ["controller.A", "cost.A_x", "cost.alpha_x"]
UNITS = {"t": "s", "x_nominal": "m", "x_optimized": "m", "x_realized": "m", "v_realized": "m/s",
         "force": "N", "force_requested": "N", "acc_desired": "m/s^2", "acc_deformed": "m/s^2",
         "acc_realized": "m/s^2",
         "t_horizon": "s", "x_plan": "m", "u_plan": "N", "constraint_residual": "m"}


def paper_changes(name: str) -> dict:
    speed, tol, shape = name.split("-")
    return {"controller.A": -3.0 if speed == "fast" else -0.3,
            "cost.A_x": 0.1 if tol == "loose" else 0.05,
            "cost.alpha_x": 6.0 if shape == "sharp" else 2.0}


def synthetic_arrays(cfg: ScenarioConfig, k: int) -> dict[str, np.ndarray]:
    """Deterministic arrays of the shapes of result_shapes(cfg); ``k`` varies them."""
    shapes = result_shapes(cfg)
    S = cfg.n_steps
    t = np.arange(S + 1) * cfg.dt
    xn = 0.4 * np.sin(5.0 * t)
    xo = xn - (0.05 + 0.01 * k) * np.exp(-2.0 * t)
    xr = xo + 0.002 * np.cos(7.0 * t) * np.exp(-t)
    H, K = shapes["grad_norm"]
    n = shapes["jtj_eigenvalues"][1]
    th = np.arange(H) * cfg.dt_h
    it = np.arange(K)
    grad = (1.0 + 0.1 * k + th[:, None]) * 0.9 ** it[None, :] + 1e-3
    if H > 1:
        grad[1, K // 2:] = np.nan  # a horizon that stopped early (NaN padding)
    ev = 10.0 ** (np.linspace(-4, 2, n)[None, :] + 0.1 * np.sin(th)[:, None] + 0.01 * k)
    a = {
        "t": t, "x_nominal": xn, "x_optimized": xo, "x_realized": xr,
        "v_realized": np.gradient(xr, cfg.dt), "force": 50 * np.sin(5 * t[:-1]),
        "force_requested": 55 * np.sin(5 * t[:-1]),
        "acc_desired": np.cos(t[:-1]), "acc_deformed": np.cos(t[:-1]) + 0.1,
        "acc_realized": np.cos(t[:-1]) - 0.1, "t_horizon": th,
        "x_plan": np.tile(xn[:shapes["x_plan"][1]], (H, 1)),
        "u_plan": np.full(shapes["u_plan"], 10.0 + k), "grad_norm": grad,
        "jtj_eigenvalues": ev, "constraint_residual": np.full(H, 1e-4 * (k + 1)),
        "solver_status": np.full(H, float(SolverStatus.CONVERGED)),
        "solver_iterations": np.full(H, K - 1.0),
        "contraction_predicted": np.full(H, 0.9), "iterations_to_tol": np.full(H, 50.0),
        "contraction_observed": np.full(H, 0.95),
    }
    assert {n: v.shape for n, v in a.items()} == shapes
    return a


def _fixed(strings, dtype) -> np.ndarray:
    """Fixed-length UTF-8 strings as the store writes them (SWMR-compatible)."""
    return np.array([str(s).encode() for s in strings], dtype=dtype)


def write_synthetic_study(path, configs: list[ScenarioConfig], names: list[str], *,
                          axes: list[str], study_name: str = "synthetic",
                          statuses: list[str] | None = None, compression: str = "lzf",
                          results: list | None = None) -> Path:
    """Write a study file following docs/hdf5-schema.md (one group: equal shapes).

    Row ``k`` gets ``synthetic_arrays(cfg_k, k)`` and metric ``m`` = 1000·k + j
    (j = index of m in METRIC_NAMES).  Arrays are chunked one row per chunk.
    ``results`` (engine ScenarioResult per row) replaces the synthetic arrays,
    metrics and statuses by real ones.
    """
    if results is not None:
        statuses = [r.status for r in results]
    S = len(configs)
    statuses = statuses or ["ok"] * S
    sdt = h5py.string_dtype("utf-8", 64)
    with h5py.File(path, "w", libver="latest") as f:
        f.attrs.update(schema="fptmpc-study", schema_version=1, fptmpc_version="0.1.0",
                       numpy_version=np.__version__, numba_version="n/a",
                       h5py_version=h5py.__version__, created="2026-12-13T06:00:00+00:00",
                       study_name=study_name, study_text="[study]\nname = 'synthetic'\n",
                       study_fingerprint="0" * 64, axes=json.dumps(axes))
        sc = f.create_group("scenarios")
        flats = [config_to_flat(c) for c in configs]
        cj = [json.dumps(fl, sort_keys=True) for fl in flats]
        ids = [hashlib.sha1(c.encode()).hexdigest()[:16] for c in cj]
        sc.create_dataset("id", data=_fixed(ids, sdt), dtype=sdt)
        sc.create_dataset("name", data=_fixed(names, sdt), dtype=sdt)
        sc.create_dataset("config_json", data=_fixed(cj, h5py.string_dtype("utf-8", 4096)),
                          dtype=h5py.string_dtype("utf-8", 4096))
        sc.create_dataset("status", data=_fixed(statuses, sdt), dtype=sdt)
        sc.create_dataset("reason", data=_fixed(
            ["" if s == "ok" else f"{s} for a test" for s in statuses], sdt), dtype=sdt)
        sc.create_dataset("repeat", data=np.zeros(S, dtype=np.int64))
        sc.create_dataset("diverged_step", data=np.array(
            [5 if s == "diverged" else -1 for s in statuses], dtype=np.int64))
        sc.create_dataset("wall_time_s", data=np.arange(S) * 0.5)
        sc.create_dataset("group", data=np.zeros(S, dtype=np.int64))
        sc.create_dataset("row", data=np.arange(S, dtype=np.int64))
        params = sc.create_group("params")
        for key in flats[0]:
            vals = [fl[key] for fl in flats]
            if isinstance(vals[0], list):
                params.create_dataset(key, data=_fixed([json.dumps(v) for v in vals], sdt),
                                          dtype=sdt)
            elif isinstance(vals[0], str):
                params.create_dataset(key, data=_fixed(vals, sdt), dtype=sdt)
            else:
                params.create_dataset(key, data=np.array(vals))
        met = sc.create_group("metrics")
        for j, m in enumerate(METRIC_NAMES):
            vals = (1000.0 * np.arange(S) + j if results is None else
                    np.array([r.metrics.get(m, np.nan) for r in results]))
            met.create_dataset(m, data=vals)
        g = f.create_group("arrays/g0")
        g.attrs["n_rows"] = S
        g.create_dataset("scenario_index", data=np.arange(S, dtype=np.int64))
        per_row = ([synthetic_arrays(c, k) for k, c in enumerate(configs)] if results is None
                   else [r.arrays for r in results])
        for name in per_row[0]:
            stacked = np.stack([r[name] for r in per_row])
            ds = g.create_dataset(name, data=stacked, chunks=(1, *stacked.shape[1:]),
                                  compression=compression, shuffle=True, fillvalue=np.nan)
            ds.attrs["units"] = UNITS.get(name, "1")
            ds.attrs["long_name"] = name.replace("_", " ")
    return Path(path)


def paper_configs(T: float = 0.5) -> list[ScenarioConfig]:
    base = ScenarioConfig(T=T)
    return [config_replace(base, {"name": n, **paper_changes(n)}) for n in PAPER]


def write_synthetic_paper_study(path, T: float = 0.5, **kw) -> Path:
    return write_synthetic_study(path, paper_configs(T), list(PAPER), axes=PAPER_AXES,
                                 study_name="paper", **kw)


# ----------------------------------------------------------------- real study files
# A small grid study (4 scenarios: N x controller.A, zipped bounds), T = 0.3 s.
PORT_TEXT = """
[study]
name = "port"
[base]
T = 0.3
[grid]
N = [6, 8]
"controller.A" = [-3.0, -0.3]
[zip]
bound_x = [100.0, 0.001]
"""


def write_real_study(path: Path, level: str, text: str = PORT_TEXT,
                     rows: Iterable[int] | None = None) -> Path:
    """Run the scenarios of study ``text`` (or only its ``rows``) with run_scenario and
    write them through StudyStore at store ``level``; return ``path``."""
    import dataclasses

    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.spec import parse_study

    st = parse_study(text, source="port.toml")
    sc = st.expand()
    options = dataclasses.replace(st.store, level=level)
    with StudyStore.open(path, st, sc, options=options) as store:
        for s in sc if rows is None else [sc[i] for i in rows]:
            store.write([(s.index, run_scenario(s.config), 0.1)])
    return path


def write_real_paper_study(path: Path, T: float = 0.5, level: str = "full") -> Path:
    """Run the 8 paper scenarios (engine.presets.paper_scenario, T shortened) with
    run_scenario and write them through the public studies API (spec + store) at store
    ``level`` (the paper study's is "full")."""
    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.engine.presets import paper_scenario
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.spec import parse_study

    configs = [config_replace(paper_scenario(n), {"T": T}) for n in PAPER]
    default = config_to_flat(ScenarioConfig())
    lines = ['[study]', 'name = "paper"', '', '[store]', f'level = "{level}"', '',
             '[base]', f'T = {T!r}', '']
    for cfg in configs:  # a study file naming exactly the preset configs
        lines.append("[[scenario]]")
        for key, value in config_to_flat(cfg).items():
            if key == "T" or (key != "name" and value == default[key]):
                continue
            lines.append(f"{key} = {json.dumps(value)}")
        lines.append("")
    study = parse_study("\n".join(lines), source="paper-short.toml")
    scenarios = study.expand()
    assert [s.name for s in scenarios] == list(PAPER)
    assert [s.config for s in scenarios] == configs
    with StudyStore.open(path, study, scenarios) as store:
        for s in scenarios:
            res = run_scenario(s.config)
            store.write([(s.index, res, res.metrics.get("wall_time_s", 0.0))])
    return path


# ----------------------------------------------------------------- signals sent to a run

#: the last words of an interrupted run
MESSAGE = "finished scenarios are kept, run the same command again to resume"
_ROOT = Path(__file__).resolve().parents[1]
_CLI = [sys.executable, "-m", "fptmpc.cli"]

def long_study(tmp_path: Path) -> Path:
    """The paper's 8 scenarios at T = 1 s, 100 repeats each: far more than the test waits."""
    text = (_ROOT / "studies" / "paper.toml").read_text()
    text = text.replace('name = "paper"', 'name = "long"\nrepeats = 100')
    text = text.replace("T = 10.0 ", "T = 1.0  ")
    path = tmp_path / "long.toml"
    path.write_text(text)
    return path


def finished(out: Path) -> int:
    from fptmpc.store.read import read_status

    c = read_status(out).counts
    return c["total"] - c["pending"]


def signal_run(study_file: Path, out: Path, workers: int, ready, signum: int,
               to_group: bool, poll_s: float = 0.01) -> tuple[subprocess.Popen, str, str]:
    """Start `fptmpc run` in a session of its own, wait until ``ready(proc)`` (polled
    every ``poll_s``, at most 180 s), send ``signum`` (to the process group, as a
    terminal's Ctrl-C, or to the process, as `kill PID`); returns the finished process
    and its output."""
    proc = subprocess.Popen(_CLI + ["run", str(study_file), "-o", str(out), "--workers",
                                   str(workers)],
                            cwd=out.parent, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 180
        is_ready = False
        while time.time() < deadline and proc.poll() is None:
            is_ready = ready(proc)  # evaluated once: what it saw may be gone a moment later
            if is_ready:
                break
            time.sleep(poll_s)
        assert is_ready and proc.poll() is None, proc.communicate()
        if to_group:
            os.killpg(proc.pid, signum)
        else:
            proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    return proc, stdout, stderr
