"""A plant with two coordinates: the two-link planar arm (engine.TwoLinkArm, kind "arm2").

    M(q) q'' + C(q, q') q' + G(q) + D q' = tau      q = (q1, q2) [rad], tau [N m]

The script (a minute or two on the first run, most of it compiling the arm's kernels):

1. builds the arm and checks its generated partials against central differences;
2. runs one closed-loop scenario with the paper's Table 1 pattern of model errors (the
   controller's approximate arm has its masses and inertias 20 % too large, the
   trajectory generator's 10 % too small), tracking one sine per joint, and the same
   scenario without adaptation (the approximate model's computed torque alone);
3. prints the metrics: the norm over both joints and each joint's own.

Run:  python examples/two_link_arm.py [--T SECONDS]
"""

from __future__ import annotations

import argparse

from fptmpc import engine

EXACT = {"m1": 1.0, "m2": 1.0, "I1": 1.0 / 12.0, "I2": 1.0 / 12.0}


def scenario(T: float, adaptive: bool = True) -> engine.ScenarioConfig:
    """The arm in all three roles (approximate ×1.2, generator ×0.9 on masses and
    inertias), q1 = 0.3 sin 2t, q2 = 0.2 sin 3t [rad], Newton-KKT horizons."""
    changes = {f"{role}.kind": "arm2" for role in ("exact", "approximate", "generator")}
    changes.update({
        "T": T, "solver.method": "newton", "controller.Lambda": 5.0, "controller.A": -1.0,
        "controller.phi_gain": 2.0, "controller.adaptive": adaptive,
        "nominal.amplitude": [0.3, 0.2], "nominal.omega": [2.0, 3.0],
        "cost.A_x": 0.05, "cost.A_u": [50.0, 20.0],   # rad; N m per joint torque
    })
    for name, value in EXACT.items():
        changes[f"approximate.params.{name}"] = 1.2 * value
        changes[f"generator.params.{name}"] = 0.9 * value
    return engine.config_replace(engine.ScenarioConfig(), changes)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--T", type=float, default=2.0, help="simulated time [s] (default 2)")
    args = ap.parse_args()

    arm = engine.TwoLinkArm()
    print(f"arm: d = {arm.d}, coordinates {arm.coords}, inputs {arm.inputs}; worst "
          f"relative error of its partials: {engine.check_derivatives(arm):.2e}")

    for adaptive in (True, False):
        res = engine.run_scenario(scenario(args.T, adaptive))
        m = res.metrics
        label = "adaptive" if adaptive else "computed torque only"
        print(f"\n{label}: status {res.status} {res.reason}".rstrip())
        print(f"  RMS |q - q_nominal|   = {m['rms_realized_nominal']:.4g} rad "
              f"(q1 {m['rms_realized_nominal[q1]']:.4g}, q2 {m['rms_realized_nominal[q2]']:.4g})")
        print(f"  RMS |q - q_plan|      = {m['rms_realized_optimized']:.4g} rad "
              f"(q1 {m['rms_realized_optimized[q1]']:.4g}, "
              f"q2 {m['rms_realized_optimized[q2]']:.4g})")
        print(f"  max |tau|             = {m['max_abs_force']:.4g} N m "
              f"(tau1 {m['max_abs_force[tau1]']:.4g}, tau2 {m['max_abs_force[tau2]']:.4g})")
        print(f"  wall time             = {m['wall_time_s']:.3g} s")


if __name__ == "__main__":
    main()
