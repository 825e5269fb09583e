"""Horizon solvers (Python API): the paper's fixed-point iteration and its variants,
an inertia-corrected Newton-KKT, and IPOPT as a reference, all on one horizon NLP.

``HorizonSolver(prob, method=..., **options)`` validates the options once, packs them
into the kernel's option vector and allocates every buffer; ``solver.solve(x_init=...,
x_nominal=..., z0=...)`` then runs the plant's :func:`solve` kernel
(fptmpc.engine.solver_kernels, specialised to the plant and cached on disk) — the same
machine code the scenario kernel runs per horizon.  ``solve_horizon(prob, ...)`` is one
call of it.  Methods and their options (anything else is refused, naming the option
and the method):

=============  ==================================================================
method         options (besides ``u_ini``, the start's u)
=============  ==================================================================
fpt            iterations, tol, phi, phi_gain, A_opt, kappa, certificate, certificate_tol
anderson       the fpt options and memory
fpt-scaled     the fpt options
fpt-newton     the fpt options and step_norm
newton         max_iter, tol
ipopt          max_iter, tol  (needs the optional extra: pip install 'fptmpc[ipopt]')
=============  ==================================================================

A problem with box bounds (``HorizonProblem(..., u_min=, u_max=, x_min=, x_max=)``) is solved
within them by every method: the fixed-point methods project each step onto the box,
newton is a primal-dual interior point, ipopt takes them natively (docs/bounds.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from fptmpc.engine import solver_kernels as sk
from fptmpc.engine.bounds import active_bounds, clip_to_box
from fptmpc.engine.config import (
    FIXED_POINT_METHODS,
    SOLVER_METHODS,
    SolverConfig,
    solver_fields,
)
from fptmpc.engine.fields import Choice, ConfigError, Flag, Integer, Real, declared_fields
from fptmpc.engine.horizon import BANDWIDTH, HorizonProblem, bandwidth
from fptmpc.engine.linalg import band_ldlt
from fptmpc.engine.loop_common import finite_all
from fptmpc.engine.phi import PHI_KINDS, phi_fixed_point
from fptmpc.engine.status import (  # the codes' one home; re-exported here
    STATUS_CONVERGED,
    STATUS_FAILED,
    STATUS_INACCURATE,
    STATUS_LINESEARCH,
    STATUS_MAX_ITER,
    STATUS_NAMES,
    STATUS_NONFINITE,
    STATUS_NOT_MINIMUM,
    STATUS_STATIONARY,
)

__all__ = [
    "HorizonSolver",
    "HorizonSolution",
    "solve_horizon",
    "solver_options",
    "config_options",
    "method_options",
    "phi_fixed_point",
    "band_ldlt",
    "METHODS",
    "FIXED_POINT_METHODS",
    "STATUS_CONVERGED",
    "STATUS_MAX_ITER",
    "STATUS_LINESEARCH",
    "STATUS_NOT_MINIMUM",
    "STATUS_NONFINITE",
    "STATUS_STATIONARY",
    "STATUS_FAILED",
    "STATUS_INACCURATE",
    "STATUS_NAMES",
]

#: method name -> kernel code, the code named like the method ("fpt-scaled" ->
#: solver_kernels.FPT_SCALED; ipopt's code is refused by the kernel: it runs in CasADi)
METHODS = {name: getattr(sk, name.upper().replace("-", "_")) for name in SOLVER_METHODS}


def method_options(method: str) -> tuple[str, ...]:
    """The keyword options ``method`` takes (the SolverConfig fields whose declaration
    lists the method, by their ``api`` names; ValueError for an unknown method)."""
    return tuple(solver_fields(_check_method(method)))


def _check_method(method: Any) -> str:
    Choice(SOLVER_METHODS).check("method", method)
    return method


def _keyword_default(method: str, keyword: str) -> Any:
    name = solver_fields(method)[keyword]
    return getattr(_DEFAULT_SOLVER, name)


_DEFAULT_SOLVER = SolverConfig()


def solver_options(method: str, **options: Any) -> np.ndarray:
    """The kernel options vector (fptmpc.engine.solver_kernels O_* layout) of ``method``
    from its keyword options (missing ones take their declared defaults).

    ``tol`` is the method's own tolerance (fpt family: 0 runs the paper's fixed count;
    newton: newton_tol).  A_opt "safe" is encoded as +1 (the kernel then uses its safe
    rule).  Arguments are assumed validated (HorizonSolver and SolverConfig do that).
    """
    o = {kw: _keyword_default(method, kw) for kw in solver_fields(method)}
    o.update({k: v for k, v in options.items() if v is not None})
    fixed_point = method in FIXED_POINT_METHODS
    phi, phi_gain = o.get("phi", "tanh"), o.get("phi_gain", _DEFAULT_SOLVER.phi_gain)
    xi, dphi = phi_fixed_point(phi, phi_gain)
    A_opt = o.get("A_opt", "safe")
    opts = np.zeros(sk.N_OPTS)
    opts[sk.O_ITERATIONS] = o.get("iterations", _DEFAULT_SOLVER.iterations)
    opts[sk.O_TOL] = o["tol"] if fixed_point else 0.0
    opts[sk.O_PHI_KIND] = PHI_KINDS[phi]
    opts[sk.O_GAIN] = phi_gain
    opts[sk.O_XI] = xi
    opts[sk.O_A_OPT] = 1.0 if isinstance(A_opt, str) else float(A_opt)
    opts[sk.O_KAPPA] = o.get("kappa", _DEFAULT_SOLVER.kappa)
    opts[sk.O_DPHI] = dphi
    opts[sk.O_MEMORY] = o["memory"] if method == "anderson" else 1
    opts[sk.O_NEWTON_TOL] = _DEFAULT_SOLVER.newton_tol if fixed_point else o["tol"]
    opts[sk.O_MAX_ITER] = o.get("max_iter", _DEFAULT_SOLVER.newton_max_iter)
    opts[sk.O_U_INI] = o["u_ini"]
    opts[sk.O_CERTIFICATE] = 1.0 if o.get("certificate", False) else 0.0
    opts[sk.O_CERT_TOL] = o.get("certificate_tol", _DEFAULT_SOLVER.certificate_tol)
    opts[sk.O_STEP_NORM] = 0.0 if o.get("step_norm", "plan") == "plan" else 1.0
    return opts


def config_options(sc: Any) -> dict[str, Any]:
    """The HorizonSolver options of a :class:`fptmpc.engine.config.SolverConfig`: the
    fields its method uses (their declarations' ``methods``), by their keyword names (the
    scenario kernel and the Python reference loop pack the same vector from them)."""
    out = {}
    for keyword, name in solver_fields(sc.method).items():
        if keyword == "A_opt":
            out[keyword] = "safe" if sc.A_opt_mode == "safe" else sc.A_opt
        else:
            out[keyword] = getattr(sc, name)
    return out


def workspace(n3: int, memory: int = 1, bandwidth: int = BANDWIDTH,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ws, wb, wm, info) buffers of :func:`solve` for n3 unknowns (3n for d = 1, 3dn for
    d coordinates, whose J has half-bandwidth 9d − 1)."""
    return (np.empty((sk.N_WORK + 2 * memory, n3)), np.zeros((sk.N_BANDS, bandwidth + 1, n3)),
            np.empty((memory, memory + 1)), np.empty(sk.N_INFO))


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------
@dataclass
class HorizonSolution:
    """Result of one horizon solve (like ``scipy.optimize.OptimizeResult``).

    z : final iterate (3(N−2),); x, u, lam : its parts (N−2,) each (for a plant with
    d > 1 coordinates: z (3d(N−2),), x, u, lam (N−2, d) each).
    grad_norm : ‖∇Φ‖ at every iterate, starting with z0: exactly ``iterations + 1``
    entries.  status : STATUS_* code, ``message`` its name; converged : status is
    STATUS_CONVERGED (‖∇Φ‖ < tol; newton and ipopt: also at a minimum).
    objective : the NLP's cost at z (Φ without the λ·g terms); time_s : wall time of the
    solve [s] (the kernel's run or IPOPT's call: building the HorizonSolver compiles or
    loads the kernel, so that is not in it).
    A_opt : the optimizer A used (the fixed-point methods).
    inertia : (n_pos, n_neg, n_small) of J at z (newton always, ipopt whenever z is
    finite, the fpt family when converged); is_minimum : None unless the solve converged
    (newton, ipopt: also False at a KKT point that is not a minimum), else whether the
    inertia is (2(N−2), N−2, 0) (d coordinates: (2d(N−2), d(N−2), 0)), i.e. the reduced
    Hessian is positive definite.  regularization :
    the last δ of the KKT matrix (newton, fpt-newton).  contraction : the certificate's
    predicted contraction factor per iteration at z and iterations_to_tol : the
    iterations it predicts to the certificate tolerance (NaN unless ``certificate``);
    contraction_observed : the observed factor of ‖∇Φ‖ over the last ≤ 10 iterations.
    detail : IPOPT's return status (ipopt; with ‖∇Φ‖ when it is above tol), why a newton
    solve gave up (solver_failed), else "".
    bounds_active : how many entries of z are at a bound of the problem (within
    fptmpc.engine.bounds.ACTIVE_TOL; 0 for an unbounded problem); bound_multipliers :
    newton's v_L − v_U (3(N−2),) on a bounded problem (∇Φ = v_L − v_U at its KKT point),
    else None.  On a bounded problem every method's z lies in the box exactly, and
    newton's ``grad_norm`` holds its KKT error (docs/bounds.md).
    """

    z: np.ndarray
    x: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    grad_norm: np.ndarray
    status: int
    converged: bool
    iterations: int
    method: str
    objective: float = float("nan")
    time_s: float = float("nan")
    A_opt: float = float("nan")
    inertia: tuple[int, int, int] | None = None
    is_minimum: bool | None = None
    regularization: float = 0.0
    contraction: float = float("nan")
    iterations_to_tol: float = float("nan")
    contraction_observed: float = float("nan")
    detail: str = ""
    bounds_active: int = 0
    bound_multipliers: np.ndarray | None = None

    @property
    def message(self) -> str:
        return STATUS_NAMES[self.status]

    @property
    def fun(self) -> float:
        """The objective (scipy's name)."""
        return self.objective

    @property
    def success(self) -> bool:
        """``converged`` (scipy's name)."""
        return self.converged


# ---------------------------------------------------------------------------
# option checks
# ---------------------------------------------------------------------------
def _checked_options(method: str, options: dict[str, Any]) -> dict[str, Any]:
    """The keyword options of ``method`` with defaults filled in, each value checked by
    its SolverConfig declaration (a ConfigError names the keyword); an option of another
    method (or none) is refused naming the option and the method."""
    allowed = solver_fields(method)
    for name in options:
        if name not in allowed:
            owners = [m for m in SOLVER_METHODS if name in solver_fields(m)]
            hint = (f"it belongs to {', '.join(owners)}" if owners else "no method takes it")
            raise ConfigError(name, f"not an option of method {method!r} ({hint}); "
                              f"{method} takes {', '.join(allowed)}")
    o: dict[str, Any] = {}
    for keyword, field_name in allowed.items():
        value = options.get(keyword)
        if value is None:  # A_opt's default is A_opt_mode's: "safe"
            value = _keyword_default(method, keyword)
        if keyword == "A_opt":
            if isinstance(value, str):
                if value != "safe":
                    raise ConfigError("A_opt", f"must be 'safe' or a negative number, got "
                                      f"{value!r}")
            else:
                _DECL["A_opt"].check.check("A_opt", value)
                value = float(value)
        else:
            _DECL[field_name].check.check(keyword, value)
            value = _as_declared(field_name, value)
        o[keyword] = value
    return o


_DECL = dict(declared_fields(SolverConfig))


def _as_declared(name: str, value: Any) -> Any:
    """``value`` as the Python type of its declaration (NumPy scalars become float/int)."""
    check = _DECL[name].check
    if isinstance(check, Real):
        return float(value)
    if isinstance(check, Integer):
        return int(value)
    if isinstance(check, Flag):
        return bool(value)
    return value


# ---------------------------------------------------------------------------
# the reusable solver
# ---------------------------------------------------------------------------
def _solve_kernels(prob: HorizonProblem, method: str, certificate: bool) -> Any:
    """The plant's solver module whose ``solve`` compiles ``method`` (and the certificate if
    asked) only: the problem's own evaluate/objective kernels, a smaller first compile."""
    from fptmpc.engine.kernels import plan_kernels, vplan_kernels

    if prob.d > 1:
        cls = type(prob.model)
        return vplan_kernels(cls.vf, cls.vderivs, prob.d, (method,), certificate)
    return plan_kernels(prob.model.derivs, (method,), certificate)


class HorizonSolver:
    """A horizon solver built once for one problem and solved many times.

    ``HorizonSolver(prob, method="fpt", **options)`` checks ``method`` and its options
    (see the module docstring; unknown or foreign options raise ValueError naming them),
    packs the kernel options and allocates every buffer.  :meth:`solve` re-targets the
    problem (new start and nominal, if given) and solves; it validates only the inputs
    that change, and allocates only the arrays of the returned :class:`HorizonSolution`.
    ``method="ipopt"`` builds CasADi's IPOPT once per process for this (plant, N, cost
    kind) and raises :class:`fptmpc.engine.ipopt.IpoptUnavailable` without CasADi.
    """

    def __init__(self, prob: HorizonProblem, method: str = "fpt", **options: Any) -> None:
        if not isinstance(prob, HorizonProblem):
            raise ValueError(f"prob: expected a HorizonProblem, got {prob!r}")
        self.method = _check_method(method)
        self.options = _checked_options(method, options)
        self.prob = prob
        o = self.options
        self._code = METHODS[method]
        n3 = prob.size
        budget = o["iterations"] if method in FIXED_POINT_METHODS else o["max_iter"]
        self._opts = solver_options(method, **o)
        self._hist = np.empty(budget + 1)
        self._ws, self._wb, self._wm, self._info = workspace(
            n3, o.get("memory", 1) if method == "anderson" else 1, bandwidth(prob.d))
        self._z = np.empty(n3)
        self._u_ini = o["u_ini"]
        self._tol = float(o.get("tol") or 0.0)
        self._ipopt = None
        self._answer = np.zeros(6)  # ipopt: what solver_kernels.ipopt_answer computes
        if method == "ipopt" and prob.d > 1:
            from fptmpc.engine.ipopt import vipopt_for

            self._ipopt = vipopt_for(prob.model, prob.N, float(prob._cp[0]), o["tol"],
                                     o["max_iter"], history=o["history"])
        elif method == "ipopt":
            from fptmpc.engine.ipopt import ipopt_for

            self._ipopt = ipopt_for(type(prob.model).derivs, prob._th.shape[0], prob.N,
                                    float(prob._cp[0]), o["tol"], o["max_iter"],
                                    history=o["history"])
        else:
            self._sk = _solve_kernels(prob, method, bool(o.get("certificate", False)))
            if prob.has_bounds:
                self._mult = np.zeros(n3)
                if not self._sk.solve_box.signatures:
                    self._load_kernel()
            elif not self._sk.solve.signatures:
                self._load_kernel()

    def _load_kernel(self) -> None:
        """Compile (or load from the cache) the solver kernel now, so that ``time_s`` of
        the first solve is the solve's: a zero-iteration call with the same types."""
        prob, opts = self.prob, self._opts.copy()
        opts[sk.O_ITERATIONS] = 0.0
        opts[sk.O_MAX_ITER] = 0.0
        opts[sk.O_CERTIFICATE] = 0.0
        z = prob.initial_guess(self._u_ini)
        if prob.has_bounds:
            self._sk.solve_box(self._code, z, prob.x1, prob.x2, prob.x_nominal, prob._cp,
                               prob._th, prob.dt, opts, self._hist.copy(), self._ws, self._wb,
                               self._wm, self._info.copy(), prob.lo, prob.hi, True,
                               self._mult)
            return
        self._sk.solve(self._code, z, prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th,
                       prob.dt, opts, self._hist.copy(), self._ws, self._wb, self._wm,
                       self._info.copy())

    def solve(self, x_init: Any = None, x_nominal: Any = None,
              z0: Any = None) -> HorizonSolution:
        """Solve from ``z0`` (default: the paper's start x = nominal, u = u_ini, λ = 0) with
        the start (x_1, x_2) = ``x_init`` and the nominal x^N_3..x^N_N = ``x_nominal``
        (defaults: the problem's current ones; given values re-target the problem)."""
        prob = self.prob
        start = None if z0 is None else prob._check_z(z0)  # every input checked first:
        if x_init is not None or x_nominal is not None:  # a refused call changes nothing
            prob.set_boundary((prob.x1, prob.x2) if x_init is None else x_init,
                              prob.x_nominal if x_nominal is None else x_nominal)
        z = self._z
        if start is None and prob.d > 1:
            blocks = z.reshape(prob.n, 3, prob.d)
            blocks[:, 0] = prob.x_nominal
            blocks[:, 1] = self._u_ini
            blocks[:, 2] = 0.0
        elif start is None:
            z[0::3] = prob.x_nominal
            z[1::3] = self._u_ini
            z[2::3] = 0.0
        else:
            z[:] = start
        if self._ipopt is not None:  # a given start's λ are IPOPT's first multipliers if asked
            return self._solve_ipopt(z, start is not None and self.options["warm_multipliers"])
        hist, info = self._hist, self._info
        extra: dict[str, Any] = {}
        t0 = time.perf_counter()
        if prob.has_bounds:
            status, its = self._sk.solve_box(self._code, z, prob.x1, prob.x2, prob.x_nominal,
                                             prob._cp, prob._th, prob.dt, self._opts, hist,
                                             self._ws, self._wb, self._wm, info, prob.lo,
                                             prob.hi, True, self._mult)
            if self._code == sk.NEWTON:
                extra["bound_multipliers"] = self._mult.copy()
        else:
            status, its = self._sk.solve(self._code, z, prob.x1, prob.x2, prob.x_nominal,
                                         prob._cp, prob._th, prob.dt, self._opts, hist,
                                         self._ws, self._wb, self._wm, info)
        elapsed = time.perf_counter() - t0
        status, its = int(status), int(its)
        if status == STATUS_FAILED:
            extra["detail"] = ("no usable KKT factor: the inertia correction δ exceeded 1e40 "
                               "at this iterate")
        inertia = None
        if not math.isnan(info[sk.I_NPOS]):
            inertia = (int(info[sk.I_NPOS]), int(info[sk.I_NNEG]), int(info[sk.I_NSMALL]))
        return self._result(z, hist[:its + 1].copy(), status, its, elapsed, inertia,
                            A_opt=float(info[sk.I_A_OPT]),
                            regularization=0.0 if math.isnan(info[sk.I_DELTA])
                            else float(info[sk.I_DELTA]),
                            contraction=float(info[sk.I_RHO]),
                            iterations_to_tol=float(info[sk.I_ITERS_TO_TOL]),
                            contraction_observed=float(info[sk.I_OBSERVED]), **extra)

    def _result(self, z: np.ndarray, hist: np.ndarray, status: int, its: int,
                elapsed: float, inertia: tuple[int, int, int] | None,
                **extra: Any) -> HorizonSolution:
        prob = self.prob
        n = prob.n * prob.d
        converged = status == STATUS_CONVERGED
        is_min = None
        if converged and inertia is not None:
            is_min = inertia == (2 * n, n, 0)
        elif status == STATUS_NOT_MINIMUM:
            is_min = False
        zc = z.copy()
        objective = extra.pop("objective", None)  # given: computed with the answer
        if objective is None:
            objective = math.nan
            if finite_all(zc):
                objective = float(prob._k.objective(zc, prob.x1, prob.x2, prob.x_nominal,
                                                    prob._cp, prob._th, prob.dt)[0])
        if prob.d > 1:
            blocks = zc.reshape(prob.n, 3, prob.d)
            x, u, lam = blocks[:, 0].copy(), blocks[:, 1].copy(), blocks[:, 2].copy()
        else:
            x, u, lam = zc[0::3].copy(), zc[1::3].copy(), zc[2::3].copy()
        if prob.has_bounds:
            extra["bounds_active"] = int(np.count_nonzero(active_bounds(zc, prob.lo,
                                                                        prob.hi)))
        return HorizonSolution(z=zc, x=x, u=u, lam=lam,
                               grad_norm=hist, status=status, converged=converged,
                               iterations=its, method=self.method, objective=objective,
                               time_s=elapsed, inertia=inertia, is_minimum=is_min, **extra)

    def _solve_ipopt(self, z: np.ndarray, warm: bool = False) -> HorizonSolution:
        """IPOPT from z (``warm``: also from its λ).  ‖∇Φ‖ at every recorded iterate (one
        kernel call after the solve); without the history (option ``history`` off) at the
        start and the answer only, NaN between (the iteration count is IPOPT's)."""
        prob = self.prob
        k = prob._k
        x1, x2, xn, cp, th, dt = prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th, prob.dt
        t0 = time.perf_counter()
        if prob.has_bounds:
            res = self._ipopt.solve(z, x1, x2, xn, cp, th, dt, prob.lo, prob.hi, warm=warm)
            # IPOPT may end a hair outside its bounds: the returned plan is clipped in
            res.z = clip_to_box(res.z, prob.lo, prob.hi)
        else:
            res = self._ipopt.solve(z, x1, x2, xn, cp, th, dt, warm=warm)
        elapsed = time.perf_counter() - t0
        if res.iterates is None:  # no callback ran: the start and the answer only
            rows, hist = z[None, :], np.full(res.iterations + 1, np.nan)
        else:  # the last recorded iterate is IPOPT's answer (its λ: the returned ones)
            rows = res.iterates if res.iterates.shape[0] else res.z[None, :]
            hist = np.empty(rows.shape[0])
        out = self._answer
        k.ipopt_answer(rows, res.z, x1, x2, xn, cp, th, dt, prob.grad_buf, prob.band_buf,
                       self._wb[sk.B_FACTOR], hist, out)
        finite = out[0] == 1.0
        inertia = None
        its = hist.shape[0] - 1
        detail = res.return_status
        if not finite or not math.isfinite(hist[-1]):
            status = STATUS_NONFINITE
        else:
            inertia = (int(out[1]), int(out[2]), int(out[3]))
            n_lam = prob.n * prob.d
            if res.return_status == "Maximum_Iterations_Exceeded":
                status = STATUS_MAX_ITER
            elif not res.success:
                status = STATUS_FAILED
            elif prob.has_bounds:  # ∇Φ = bound multipliers ≠ 0 and J's inertia are not
                status = STATUS_CONVERGED  # the tests of a bounded KKT point: IPOPT's word
                inertia = None
            elif inertia != (2 * n_lam, n_lam, 0):
                status = STATUS_NOT_MINIMUM
            elif not hist[-1] < self._tol:  # IPOPT's criteria are scaled, tol is on ‖∇Φ‖
                status = STATUS_INACCURATE
                detail = (f"{res.return_status}, but ‖∇Φ‖ = {hist[-1]:.3g} >= tol = "
                          f"{self._tol:g}")
            else:
                status = STATUS_CONVERGED
        return self._result(res.z, hist, status, its, elapsed, inertia, detail=detail,
                            objective=float(out[4]), contraction_observed=float(out[5]))


def solve_horizon(prob: HorizonProblem, method: str = "fpt", *, z0: np.ndarray | None = None,
                  **options: Any) -> HorizonSolution:
    """Solve ∇Φ = 0 of one horizon: ``HorizonSolver(prob, method, **options).solve(z0=z0)``.

    method : "fpt" (paper eq. 44 with Jᵀ), "anderson", "fpt-scaled", "fpt-newton",
    "newton" or "ipopt"; options as listed in the module docstring:
    iterations, tol : the fixed-point methods' budget and stopping tolerance on ‖∇Φ‖
    (tol = 0: the paper's fixed count); phi, phi_gain : φ = gain·tanh or
    gain·ξ/(1+|ξ|); A_opt : "safe" or a negative float; kappa : safety factor of the
    safe A_opt, in (0, 2); memory : Anderson depth; step_norm : fpt-newton's norm of h,
    "plan" (x, u) or "all"; certificate, certificate_tol : compute the contraction
    certificate; max_iter, tol : newton's and ipopt's budget and tolerance (default
    1e-10); u_ini : the start's u.  z0 : start (default: x = nominal, u = u_ini, λ = 0).
    """
    return HorizonSolver(prob, method, **options).solve(z0=z0)
