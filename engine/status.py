"""Status codes of the horizon solvers and of the closed loop, in one place.

Three spellings of the same values:

* plain module-level ints (``STATUS_*``, ``LOOP_*``) for the numba kernels, which read a
  global int as a compile-time constant;
* :class:`SolverStatus` and :class:`LoopStatus`, ``enum.IntEnum`` with the same values, for
  Python code (a member compares equal to its int, so ``status == SolverStatus.CONVERGED``
  works on an int, a float array or a stored ``solver_status`` column alike);
* :data:`STATUS_NAMES`, the name of each solver status (``HorizonSolution.message``).

The values are what study files store in ``solver_status`` (float, −1 past a divergence):
they never change, so files written by any version read the same.  No numba, no numpy
import here: the reader and ``fptmpc status`` may use this module cheaply.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

__all__ = [
    "STATUS_NOT_SOLVED",
    "STATUS_CONVERGED",
    "STATUS_MAX_ITER",
    "STATUS_LINESEARCH",
    "STATUS_NOT_MINIMUM",
    "STATUS_NONFINITE",
    "STATUS_STATIONARY",
    "STATUS_FAILED",
    "STATUS_INACCURATE",
    "STATUS_NAMES",
    "LOOP_OK",
    "LOOP_PLAN_DIVERGED",
    "LOOP_STATE_DIVERGED",
    "LOOP_SOLVER_NONFINITE",
    "SolverStatus",
    "LoopStatus",
    "solved",
]

# ----------------------------------------------------------------------------- solver
#: a horizon that was never solved (``solver_status`` past a divergence)
STATUS_NOT_SOLVED = -1
#: ‖∇Φ‖ < tol (newton, ipopt: and at a minimum)
STATUS_CONVERGED = 0
#: budget used (the paper's fixed 100 iterations end here)
STATUS_MAX_ITER = 1
#: newton, fpt-newton: no acceptable step on the merit
STATUS_LINESEARCH = 2
#: newton, ipopt: a KKT point that is not a minimum
STATUS_NOT_MINIMUM = 3
#: an iterate (or ‖∇Φ‖) became non-finite
STATUS_NONFINITE = 4
#: the fpt family: no step lowers its residual
STATUS_STATIONARY = 5
#: the solver gave up: ipopt's other return statuses; newton and fpt-newton when no
#: inertia correction δ ≤ 1e40 gives a usable KKT factor; a method with no kernel
STATUS_FAILED = 6
#: ipopt: IPOPT reported success by its own (scaled) criteria, but ‖∇Φ‖ >= tol
STATUS_INACCURATE = 7

# ----------------------------------------------------------------------------- loop
#: the closed loop ran to the end
LOOP_OK = 0
#: a plan left |x| <= bound_x or became non-finite
LOOP_PLAN_DIVERGED = 1
#: the plant state left |q| <= bound_x or became non-finite
LOOP_STATE_DIVERGED = 2
#: a horizon's solver returned STATUS_NONFINITE
LOOP_SOLVER_NONFINITE = 3


class SolverStatus(enum.IntEnum):
    """Solver status of one horizon (``HorizonSolution.status``, ``solver_status``)."""

    NOT_SOLVED = STATUS_NOT_SOLVED
    CONVERGED = STATUS_CONVERGED
    MAX_ITER = STATUS_MAX_ITER
    LINESEARCH = STATUS_LINESEARCH
    NOT_MINIMUM = STATUS_NOT_MINIMUM
    NONFINITE = STATUS_NONFINITE
    STATIONARY = STATUS_STATIONARY
    FAILED = STATUS_FAILED
    INACCURATE = STATUS_INACCURATE


class LoopStatus(enum.IntEnum):
    """Outcome code of the closed-loop kernel (``run_loop``) and of the reference loop."""

    OK = LOOP_OK
    PLAN_DIVERGED = LOOP_PLAN_DIVERGED
    STATE_DIVERGED = LOOP_STATE_DIVERGED
    SOLVER_NONFINITE = LOOP_SOLVER_NONFINITE


#: solver status code -> its name (a horizon that was solved; NOT_SOLVED has none)
STATUS_NAMES: dict[int, str] = {
    STATUS_CONVERGED: "converged",
    STATUS_MAX_ITER: "max_iter",
    STATUS_LINESEARCH: "linesearch_failed",
    STATUS_NOT_MINIMUM: "not_minimum",
    STATUS_NONFINITE: "nonfinite",
    STATUS_STATIONARY: "stationary",
    STATUS_FAILED: "solver_failed",
    STATUS_INACCURATE: "tolerance_not_met",
}


def solved(solver_status: np.ndarray) -> np.ndarray:
    """Mask of the horizons that were solved: status > STATUS_NOT_SOLVED (the NaN of a
    failed scenario's arrays is not solved).  ``solver_status`` (H,) array [code]."""
    return solver_status > STATUS_NOT_SOLVED
