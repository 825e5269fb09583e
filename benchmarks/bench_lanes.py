"""Lanes benchmark (issue 23): the fpt horizon solve with L horizons in lockstep, and whole
scenarios in lane groups, against the scalar kernels in the same process.

1. Horizons: every horizon of the 8 paper presets (their starts taken from a scalar run,
   the paper's solver start) and random paper-like N = 6 horizons
   (fptmpc.engine.random_horizons), solved by the scalar ``solve`` kernel one by one and
   by ``lanes_kernels.lane_fpt`` L at a time; every lane checked bit for bit (z, ‖∇Φ‖
   history, status, iterations) against the scalar solve; ns per horizon-iteration
   (100 iterations each), best of ``--repeat`` rounds, alternating scalar and lanes;
   times are the thread's CPU time (``time.thread_time``), not wall time.
2. Scenarios: the 8 paper presets by ``run_scenario`` one by one and by
   ``run_scenarios`` (lane groups of L), alternating, best of ``--repeat``; scenarios/s.
3. The assembly of ``lane_fpt`` (``inspect_asm``, needs a fresh compile: ``--asm`` uses
   an empty temporary kernel cache): packed ymm instructions and FMA counts.

Run:  taskset -c 0 python benchmarks/bench_lanes.py [--repeat 7] [--lanes 2 4 8] [--asm]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import re  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from fptmpc import engine  # noqa: E402
from fptmpc.engine import lanes  # noqa: E402
from fptmpc.engine.closed_loop import loop_inputs  # noqa: E402
from fptmpc.engine.costs import cost_from_config  # noqa: E402
from fptmpc.engine.horizon import HorizonProblem  # noqa: E402
from fptmpc.engine.models import model_from_config  # noqa: E402
from fptmpc.engine.random_horizons import random_horizons  # noqa: E402
from fptmpc.engine.solvers import HorizonSolver  # noqa: E402

ITERS = 100


def preset_horizons() -> list[HorizonProblem]:
    """Every horizon of the 8 paper presets, its start from a scalar run."""
    out = []
    for name in engine.PAPER_SCENARIOS:
        cfg = engine.paper_scenario(name)
        res = engine.run_scenario(cfg)
        inp = loop_inputs(cfg)
        xp = res.arrays["x_plan"]
        for h in range(xp.shape[0]):
            out.append(HorizonProblem(model=model_from_config(cfg.generator),
                                      cost=cost_from_config(cfg.cost), dt=cfg.dt_h,
                                      x_init=(xp[h, 0], xp[h, 1]), x_nominal=inp.xn_h[h]))
    return out


class Scalar:
    """The scalar solve kernel over a list of horizons (HorizonSolver buffers)."""

    def __init__(self, probs: list[HorizonProblem]) -> None:
        self.runs = []
        for p in probs:
            s = HorizonSolver(p, "fpt", iterations=ITERS)
            args = (p.x1, p.x2, p.x_nominal, p._cp, p._th, p.dt)
            self.runs.append((s, args, p.initial_guess(10.0)))

    def __call__(self) -> list[tuple]:
        out = []
        for s, args, z0 in self.runs:
            np.copyto(s._z, z0)
            st, its = s.prob._k.solve(s._code, s._z, *args, s._opts, s._hist, s._ws, s._wb,
                                      s._wm, s._info)
            out.append((st, its, s._z.copy(), s._hist.copy()))
        return out


class Lanes:
    """lane_fpt over the same horizons, L at a time (inputs packed once)."""

    def __init__(self, probs: list[HorizonProblem], L: int) -> None:
        from fptmpc.engine.phi import phi_fixed_point

        d = type(probs[0].model).derivs
        self.mod = lanes.lanes_module(d, d, d, L)
        self.L = L
        self.groups = []
        xi, dphi = phi_fixed_point("tanh", 2.0)
        for g in range(0, len(probs) - len(probs) % L, L):
            ps = probs[g:g + L]
            n = ps[0].n
            z0 = np.ascontiguousarray(np.stack([p.initial_guess(10.0) for p in ps], axis=1))
            xs = np.zeros((n + 2, L))
            xs[0] = [p.x1 for p in ps]
            xs[1] = [p.x2 for p in ps]
            xn = np.ascontiguousarray(np.stack([p.x_nominal for p in ps], axis=1))
            cp = np.ascontiguousarray(np.stack([p._cp for p in ps], axis=1))
            th = np.ascontiguousarray(np.stack([p._th for p in ps], axis=1))
            dt = np.array([p.dt for p in ps])
            self.groups.append((z0, xs, xn, cp, th, dt))
        f = np.full
        self.opts = (f(L, 0.0), f(L, 0, dtype=np.int64), f(L, 2.0), f(L, xi), f(L, 1.0),
                     f(L, 1.0), f(L, dphi))
        self.ws, self.wb, self.wl, self.hist = self.mod.lane_workspace(3 * probs[0].n,
                                                                      ITERS + 1)
        self.z = np.empty_like(self.groups[0][0])

    def __call__(self) -> list[tuple]:
        L = self.L
        out = []
        st = np.zeros(L, dtype=np.int64)
        its = np.zeros(L, dtype=np.int64)
        A = np.zeros(L)
        err = np.zeros(1, dtype=np.int64)
        act = np.ones(L, dtype=np.bool_)
        for z0, xs, xn, cp, th, dt in self.groups:
            np.copyto(self.z, z0)
            self.mod.lane_fpt(self.z, xs, xn, cp, th, dt, ITERS, *self.opts, True, act,
                              self.hist, st, its, A, self.ws, self.wb, self.wl, err)
            for j in range(L):
                out.append((int(st[j]), int(its[j]), self.z[:, j].copy(),
                            self.hist[:, j].copy()))
        return out


def same(a: list[tuple], b: list[tuple]) -> bool:
    return all(x[0] == y[0] and x[1] == y[1] and np.array_equal(x[2], y[2])
               and np.array_equal(x[3], y[3], equal_nan=True) for x, y in zip(a, b, strict=False))


def same_result(a, b) -> bool:
    """Status, reason and every array equal (NaN where NaN); wall_time_s aside."""
    return (a.status == b.status and a.reason == b.reason
            and all(np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True) for k in a.arrays)
            and all(a.metrics[k] == b.metrics[k] or (a.metrics[k] != a.metrics[k]
                                                     and b.metrics[k] != b.metrics[k])
                    for k in a.metrics if k != "wall_time_s"))


def timed(fn) -> float:
    """CPU seconds of this thread in ``fn()`` (the machine is shared: wall time would count
    the run-queue waits of other processes)."""
    t0 = time.thread_time()
    fn()
    return time.thread_time() - t0


def horizon_part(probs: list[HorizonProblem], label: str, lane_list: list[int],
                 repeat: int) -> None:
    scalar = Scalar(probs)
    ref = scalar()
    runners = {}
    for L in lane_list:
        r = Lanes(probs, L)
        with lanes.slp_vectorize():
            got = r()
        ok = same(got, ref[:len(got)])
        runners[L] = r
        print(f"{label}: L = {L}: {len(got)} horizons, bit-identical to scalar: {ok}")
        assert ok
    best = {"scalar": np.inf, **{L: np.inf for L in lane_list}}
    for _ in range(repeat):
        best["scalar"] = min(best["scalar"], timed(scalar) / len(probs))
        for L, r in runners.items():
            best[L] = min(best[L], timed(r) / (len(r.groups) * L))
    ns = {k: v / ITERS * 1e9 for k, v in best.items()}
    print(f"\n{label} ({len(probs)} horizons, {ITERS} iterations each), ns per "
          f"horizon-iteration, best of {repeat}:")
    print("| | scalar | " + " | ".join(f"L = {L}" for L in lane_list) + " |")
    print("|---|---:|" + "---:|" * len(lane_list))
    print(f"| ns | {ns['scalar']:.0f} | " + " | ".join(f"{ns[L]:.0f}" for L in lane_list)
          + " |")
    print("| speed-up | 1.00 | " + " | ".join(f"{ns['scalar'] / ns[L]:.2f}"
                                             for L in lane_list) + " |")


def scenario_part(lane_list: list[int], repeat: int) -> None:
    cfgs = [engine.paper_scenario(n) for n in engine.PAPER_SCENARIOS]
    ref = [engine.run_scenario(c) for c in cfgs]
    for L in lane_list:
        os.environ["FPTMPC_LANES"] = str(L)
        got = engine.run_scenarios(cfgs)
        ok = all(same_result(a, b) for a, b in zip(ref, got, strict=True))
        print(f"paper presets, L = {L}: results bit-identical to run_scenario: {ok}")
        assert ok
    best = {"scalar": np.inf, **{L: np.inf for L in lane_list}}
    for _ in range(repeat):
        best["scalar"] = min(best["scalar"], timed(lambda: [engine.run_scenario(c)
                                                           for c in cfgs]))
        for L in lane_list:
            os.environ["FPTMPC_LANES"] = str(L)
            best[L] = min(best[L], timed(lambda: engine.run_scenarios(cfgs)))
    os.environ.pop("FPTMPC_LANES", None)
    print(f"\npaper presets (8 scenarios of T = 10 s, eigenvalues on), best of {repeat}:")
    print("| | run_scenario | " + " | ".join(f"run_scenarios L = {L}" for L in lane_list)
          + " |")
    print("|---|---:|" + "---:|" * len(lane_list))
    print("| ms per scenario | " + f"{best['scalar'] / 8 * 1e3:.2f} | "
          + " | ".join(f"{best[L] / 8 * 1e3:.2f}" for L in lane_list) + " |")
    print("| scenarios/s | " + f"{8 / best['scalar']:.1f} | "
          + " | ".join(f"{8 / best[L]:.1f}" for L in lane_list) + " |")
    print("| ratio | 1.00 | " + " | ".join(f"{best['scalar'] / best[L]:.2f}"
                                          for L in lane_list) + " |")


def asm_part(lane_list: list[int]) -> None:
    """Instruction counts in lane_fpt's machine code (a fresh compile in an empty cache)."""
    pats = {"vdivpd ymm": r"vdivpd\s[^\n]*ymm", "vmulpd ymm": r"vmulpd\s[^\n]*ymm",
            "vaddpd ymm": r"vaddpd\s[^\n]*ymm", "vsubpd ymm": r"vsubpd\s[^\n]*ymm",
            "vsqrtpd": r"vsqrtpd", "vdivsd": r"vdivsd", "vmulsd": r"vmulsd",
            "vaddsd": r"vaddsd", "FMA": r"vfn?m(add|sub)"}
    print("\nlane_fpt machine code (all functions of its module), instruction counts:")
    print("| L | " + " | ".join(pats) + " |")
    print("|---|" + "---:|" * len(pats))
    for L in lane_list:
        probs = [r.problem for r in random_horizons(L, seed=3, N=(6, 6))]
        d = type(probs[0].model).derivs
        mod = lanes.lanes_module(d, d, d, L)
        lanes.solve_lanes(probs, module=mod)
        asm = "\n".join(mod.lane_fpt.inspect_asm().values())
        print(f"| {L} | " + " | ".join(str(len(re.findall(p, asm))) for p in pats.values())
              + " |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--lanes", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--random", type=int, default=256)
    ap.add_argument("--asm", action="store_true")
    ap.add_argument("--part", choices=("all", "horizons", "scenarios", "asm"), default="all")
    a = ap.parse_args()
    if a.asm or a.part == "asm":
        os.environ["FPTMPC_CACHE_DIR"] = tempfile.mkdtemp(prefix="fptmpc-asm-")
        asm_part(a.lanes)
        return
    if a.part in ("all", "horizons"):
        horizon_part(preset_horizons(), "paper presets' horizons", a.lanes, a.repeat)
        rnd = [r.problem for r in random_horizons(a.random, seed=0, N=(6, 6))]
        horizon_part(rnd, "random N = 6 horizons", a.lanes, a.repeat)
    if a.part in ("all", "scenarios"):
        scenario_part(a.lanes, a.repeat)


if __name__ == "__main__":
    main()
