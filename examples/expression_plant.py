"""Your own plant by its equation alone: a torque-driven damped pendulum.

    x'' = -(g/l) sin x - c v + u / (m l^2)      x [rad], v [rad/s], u [N m]

The script (about half a minute, most of it compiling the kernels once):

1. defines the plant as an expression and checks its generated partials
   against central finite differences;
2. solves one horizon problem with the paper's fixed-point iteration and with
   Newton-KKT, and checks both by the gradient norm of the result;
3. runs one closed-loop scenario (exact pendulum, a wrong approximate model for
   the controller, a third model for the trajectory generator);
4. runs a small grid over the exact pendulum's damping through the study API on
   a one-worker local Dask cluster into an HDF5 file, and reads it back.

Run:  python examples/expression_plant.py [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from fptmpc import engine
from fptmpc.engine.closed_loop import run_scenario

PENDULUM = "-(g/l)*sin(x) - c*v + u/(m*l**2)"
UNITS = {"x": "rad", "u": "N m", "g": "m/s^2", "l": "m", "c": "1/s", "m": "kg"}


def pendulum_role(role: str, **params: float) -> dict:
    """Dotted config changes that make ``role`` a pendulum with ``params``."""
    out = {f"{role}.kind": "expression", f"{role}.f": PENDULUM}
    out.update({f"{role}.params.{k}": v for k, v in params.items()})
    out.update({f"{role}.units.{k}": v for k, v in UNITS.items()})
    return out


STUDY = f"""
[study]
name = "pendulum-example"
description = "example grid: the exact pendulum's damping"

[base]
T = 1.0
solver.u_ini = 1.0
controller.phi_gain = 3.0

[base.exact]
kind = "expression"
f = "{PENDULUM}"
params = {{ g = 9.81, l = 0.5, c = 0.2, m = 1.0 }}
units = {{ x = "rad", u = "N m", g = "m/s^2", l = "m", c = "1/s", m = "kg" }}

[base.approximate]
kind = "expression"
f = "{PENDULUM}"
params = {{ g = 9.81, l = 0.6, c = 0.3, m = 1.25 }}
units = {{ x = "rad", u = "N m" }}

[base.generator]
kind = "expression"
f = "{PENDULUM}"
params = {{ g = 9.81, l = 0.55, c = 0.25, m = 1.1 }}
units = {{ x = "rad", u = "N m" }}

[grid]
"exact.params.c" = [0.1, 0.4]
"""


def main(out_dir: Path) -> None:
    # 1. the plant and its derivatives
    plant = engine.ExpressionPlant(PENDULUM, params={"g": 9.81, "l": 0.55, "c": 0.25,
                                                     "m": 1.1}, units=UNITS)
    err = engine.check_derivatives(plant)
    print(f"1. {plant!r}\n   theta = {plant.theta} (parameters sorted by name)\n"
          f"   partials vs central differences: largest relative error {err:.1e}")
    assert err < 1e-6

    # 2. one horizon: N = 6 grid points, dt_h = 50 ms, the nominal 0.4 sin 5t [rad]
    cost = engine.TamedPowerCost(A_x=0.1, alpha_x=6.0)
    xn = 0.4 * np.sin(5 * 0.05 * np.arange(3, 7))
    prob = engine.HorizonProblem(model=plant, cost=cost, dt=0.05, x_init=(0.0, 0.0),
                                 x_nominal=xn)
    fpt = engine.solve_horizon(prob, method="fpt", iterations=100, u_ini=1.0)
    kkt = engine.solve_horizon(prob, method="newton", u_ini=1.0)
    g_fpt = np.linalg.norm(prob.gradient(fpt.z))
    g_kkt = np.linalg.norm(prob.gradient(kkt.z))
    print(f"2. one horizon: fpt |grad Phi| {fpt.grad_norm[0]:.4g} -> {g_fpt:.4g} in 100 "
          f"iterations; Newton-KKT |grad Phi| = {g_kkt:.1e}, a minimum: {kkt.is_minimum}")
    assert g_fpt <= fpt.grad_norm[0] and g_kkt < 1e-8

    # 3. one closed-loop scenario, T = 2 s
    changes = {"T": 2.0, "solver.u_ini": 1.0, "controller.phi_gain": 3.0}
    changes.update(pendulum_role("exact", g=9.81, l=0.5, c=0.2, m=1.0))
    changes.update(pendulum_role("approximate", g=9.81, l=0.6, c=0.3, m=1.25))
    changes.update(pendulum_role("generator", g=9.81, l=0.55, c=0.25, m=1.1))
    cfg = engine.config_replace(engine.ScenarioConfig(), changes)
    res = run_scenario(cfg)
    m = res.metrics
    print(f"3. one scenario: {res.status}; RMS(x - x_nominal) = "
          f"{m['rms_realized_nominal']:.4f} rad, RMS(x - x_optimized) = "
          f"{m['rms_realized_optimized']:.4f} rad, max |u| = {m['max_abs_force']:.2f} N m")
    assert res.status == "ok"

    # 4. a small grid through the study API (what `fptmpc run` does)
    from fptmpc.analysis.reader import open_study
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.runner import open_client, run_study
    from fptmpc.studies.spec import parse_study

    study = parse_study(STUDY, source="example study")
    scenarios = study.expand()
    path = out_dir / "pendulum-example.h5"
    with StudyStore.open(path, study, scenarios, overwrite=True) as store, \
            open_client(workers=1) as client:
        report = run_study(scenarios, store, client)
    print(f"4. grid: {report.ran} scenarios -> {path}")
    with open_study(path) as st:
        for scn in st:
            c = scn.params["exact.params.c"]
            print(f"   {scn.name}: exact.params.c = {c} "
                  f"[{st.file['scenarios/params/exact.params.c'].attrs['units']}], "
                  f"{scn.status}, RMS(x - x_nominal) = "
                  f"{scn.metrics['rms_realized_nominal']:.4f} rad")
            assert scn.status == "ok"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None,
                        help="folder of the grid's HDF5 file (default: a temporary one)")
    args = parser.parse_args()
    if args.out is None:
        with tempfile.TemporaryDirectory() as tmp:
            main(Path(tmp))
    else:
        args.out.mkdir(parents=True, exist_ok=True)
        main(args.out)
