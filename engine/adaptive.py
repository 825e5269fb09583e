"""FPT-based adaptive tracking controller and exact plant (paper §IV, eqs. 44/45): Python API.

The kernels live in the template fptmpc.engine.loop_kernels (one compiled copy per
triple of plants, see fptmpc.engine.kernels); this module packs their parameters and
hands out the copy for given plants.

One controller step n (Δt [s], reference xO, vO, aO):

* kinematic block (eq. 45): q̈Des = aO + 2Λ(vO − q̇) + Λ²(xO − q)
* deformation (eq. 44, SISO), from step ``deform_from_step`` (1-based) on::

      h = f_prev − q̈Des,   q̈Def = r_prev + [φ(A|h| + ξ*) − ξ*]·sgn(h)

* approximate-model inverse u = (q̈Def − f̂(q, q̇, 0)) / f̂_u(q, q̇, 0);
* the exact plant receives u clipped to [u_min, u_max] and is stepped by explicit
  Euler (the horizon constraints' scheme) or classical RK4.
"""

from __future__ import annotations

import math
import numbers
from types import ModuleType

import numpy as np

from fptmpc.engine import loop_kernels as lk
from fptmpc.engine.kernels import loop_kernels
from fptmpc.engine.loop_noise import (
    KIND_CODES,
    KIND_COMPUTED_TORQUE,
    P_ACC_ALPHA,
    P_DISTURBED,
    P_KIND,
    P_MEASURED,
)
from fptmpc.engine.models import Plant
from fptmpc.engine.phi import (
    PHI_TANH,
    phi_code,
    phi_derivative,
    phi_fixed_point,
    phi_value,
)

__all__ = [
    "PHI_TANH",
    "ACCEL_SECOND_DIFFERENCE",
    "ACCEL_MODEL",
    "INTEGRATORS",
    "phi_code",
    "phi_value",
    "phi_derivative",
    "phi_fixed_point",
    "controller_params",
    "controller_kernels",
]

ACCEL_SECOND_DIFFERENCE = lk.ACCEL_SECOND_DIFFERENCE
ACCEL_MODEL = lk.ACCEL_MODEL
#: integrator name -> kernel code
INTEGRATORS = {"euler": lk.EULER, "rk4": lk.RK4}


def _real(name: str, value: object) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real) \
            or math.isnan(float(value)):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    return float(value)


def controller_params(
    dt: float,
    Lambda: float,
    A: float,
    phi: str = "tanh",
    phi_gain: float = 2.0,
    deform_from_step: int = 11,
    adaptive: bool = True,
    integrator: str = "euler",
    u_min: float = -math.inf,
    u_max: float = math.inf,
    kind: str = "fpt",
    measured: bool = False,
    accel_filter_tau: float = 0.0,
    disturbed: bool = False,
) -> np.ndarray:
    """Pack the controller and plant settings into the float64 array the kernels take.

    dt [s] controller/plant step, Lambda [1/s] > 0, A < 0 deformation parameter,
    deform_from_step ≥ 1 (1-based first step with deformation), integrator "euler" or
    "rk4", u_min < u_max the actuator limits [u]; kind "fpt", "computed-torque" (the
    same array as fpt with adaptive = False, plus its kind code) or "mpc-hold";
    measured: the controller sees measured signals, with the observed acceleration
    filtered by time constant accel_filter_tau [s] >= 0 (0: none); disturbed: the plant
    receives a disturbance force (fptmpc.engine.loop_noise).  Unused slots hold 0.
    """
    dt, Lambda, A = _real("dt", dt), _real("Lambda", Lambda), _real("A", A)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be > 0, got {dt!r}")
    if not (math.isfinite(Lambda) and Lambda > 0):
        raise ValueError(f"Lambda: must be > 0, got {Lambda!r}")
    if not (math.isfinite(A) and A < 0):
        raise ValueError(f"A: must be < 0, got {A!r}")
    if int(deform_from_step) != deform_from_step or deform_from_step < 1:
        raise ValueError(f"deform_from_step: must be an integer >= 1, got {deform_from_step!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator: must be one of {', '.join(INTEGRATORS)}; "
                         f"got {integrator!r}")
    u_min, u_max = _real("u_min", u_min), _real("u_max", u_max)
    if not u_min < u_max:
        raise ValueError(f"u_min: must be < u_max, got {u_min!r} >= {u_max!r}")
    if kind not in KIND_CODES:
        raise ValueError(f"kind: must be one of {', '.join(KIND_CODES)}; got {kind!r}")
    tau = _real("accel_filter_tau", accel_filter_tau)
    if not (math.isfinite(tau) and tau >= 0):
        raise ValueError(f"accel_filter_tau: must be >= 0, got {accel_filter_tau!r}")
    xi, _ = phi_fixed_point(phi, phi_gain)
    p = np.zeros(lk.N_PARAMS)
    p[lk.P_LAMBDA] = Lambda
    p[lk.P_A] = A
    p[lk.P_PHI_KIND] = phi_code(phi)
    p[lk.P_GAIN] = phi_gain
    p[lk.P_XI] = xi
    p[lk.P_FROM] = deform_from_step
    p[lk.P_ADAPT] = 1.0 if (adaptive and KIND_CODES[kind] != KIND_COMPUTED_TORQUE) else 0.0
    p[lk.P_DT] = dt
    p[lk.P_INTEGRATOR] = INTEGRATORS[integrator]
    p[lk.P_U_MIN] = u_min
    p[lk.P_U_MAX] = u_max
    p[P_KIND] = KIND_CODES[kind]
    p[P_MEASURED] = 1.0 if measured else 0.0
    p[P_DISTURBED] = 1.0 if disturbed else 0.0
    p[P_ACC_ALPHA] = -math.expm1(-dt / tau) if tau > 0 else 1.0
    # the planner's box and the anti-windup rule: none / on (engine.bounds.loop_params sets
    # them from a config)
    p[lk.P_PLAN_U_MIN], p[lk.P_PLAN_X_MIN] = -math.inf, -math.inf
    p[lk.P_PLAN_U_MAX], p[lk.P_PLAN_X_MAX] = math.inf, math.inf
    p[lk.P_ANTIWINDUP] = 1.0
    return p


def controller_kernels(approx: Plant, exact: Plant, generator: Plant | None = None
                       ) -> ModuleType:
    """The compiled loop kernels (controller_step, track_reference, track_plan, run_loop,
    plant_step) for these plants; ``generator`` (default ``approx``) is the plant of the
    horizon constraints and of ``accel_source = "model"``."""
    gen = generator if generator is not None else approx
    for name, p in (("approx", approx), ("exact", exact), ("generator", gen)):
        if not isinstance(p, Plant):
            raise ValueError(f"{name}: expected an engine Plant, got {p!r}")
    return loop_kernels(gen.derivs, approx.derivs, exact.derivs)
