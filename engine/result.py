"""The result of one closed-loop scenario: plain numpy arrays plus status.

Shapes (S = n_steps = round(T/dt) controller steps, H = number of horizons
solved, K = history length of ‖∇Φ‖ = the method's budget + 1: iterations + 1 for the
fixed-point methods, newton_max_iter + 1 for newton, ipopt_max_iter + 1 for ipopt;
n = 3(N−2) unknowns per horizon):

=====================  ===========  ======  =========================================
name                   shape        unit    meaning
=====================  ===========  ======  =========================================
t                      (S+1,)       s       controller time grid
x_nominal              (S+1,)       m       nominal trajectory x^N(t)
x_optimized            (S+1,)       m       tracked optimized trajectory x^O(t)
x_realized             (S+1,)       m       realized plant position q(t)
v_realized             (S+1,)       m/s     realized plant velocity
force                  (S,)         N       force the plant receives (after actuator limits)
force_requested        (S,)         N       force the controller asks for
acc_desired            (S,)         m/s²    kinematic-block q̈^Des (eq. 45)
acc_deformed           (S,)         m/s²    deformed q̈^Def (eq. 44) fed to the model
acc_realized           (S,)         m/s²    realized plant acceleration
t_horizon              (H,)         s       start time of each horizon
x_plan                 (H, N)       m       optimized grid x_1..x_N of each horizon
u_plan                 (H, N−2)     N       optimizer's u_1..u_{N−2}
grad_norm              (H, K)       —       ‖∇Φ‖ at every iterate (NaN-padded)
jtj_eigenvalues        (H, n)       —       eig(JᵀJ) at the final iterate, ascending
constraint_residual    (H,)         m       ‖g‖₂ at the final iterate
solver_status          (H,)         —       engine.solvers status code
solver_iterations      (H,)         —       iterations used
contraction_predicted  (H,)         —       certificate: linearised contraction factor
                                            per iteration at the final iterate (NaN
                                            unless solver.certificate)
iterations_to_tol      (H,)         —       certificate: iterations that factor needs
                                            to solver.certificate_tol (inf if ≥ 1)
contraction_observed   (H,)         —       observed factor of ‖∇Φ‖ per iteration over
                                            the last ≤ 10 iterations
=====================  ===========  ======  =========================================

After a divergence every array keeps its full shape; entries past the
divergence are NaN (status −1 in ``solver_status``), so results of one
study stack along a scenario axis.

Plants with d > 1 coordinates (docs/method.md §10.5): every array over coordinates or
inputs gets a trailing axis of length d (:data:`COORD_ARRAYS`: x_nominal, x_optimized,
x_realized, v_realized, acc_desired, acc_deformed, acc_realized (S+1 or S, d); x_plan
(H, N, d); :data:`INPUT_ARRAYS`: force, force_requested (S, d), u_plan (H, N−2, d)),
jtj_eigenvalues has 3d(N−2) columns, everything else keeps its shape; d = 1 shapes are
the table's.  The metrics keep their names, an error metric now of the Euclidean norm
of the error vector over time (``rms_*``: RMS over time of ‖e(t)‖₂, ``max_abs_*``: its
maximum; the d = 1 values bit for bit), and for d > 1 gain one metric per coordinate or
input, named ``<metric>[<name>]`` (e.g. ``rms_realized_nominal[q1]``,
``max_abs_force[u2]``; :func:`metric_names`).
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, field

import numpy as np

from fptmpc.engine.status import STATUS_NOT_SOLVED

__all__ = ["ScenarioResult", "STEP_ARRAYS", "HORIZON_ARRAYS", "METRIC_NAMES", "ResultArrays",
           "result_arrays", "result_shapes", "COORD_ARRAYS", "INPUT_ARRAYS",
           "COORD_METRICS", "INPUT_METRICS", "metric_names", "error_metrics"]

#: arrays on the controller time grid
STEP_ARRAYS = (
    "t",
    "x_nominal",
    "x_optimized",
    "x_realized",
    "v_realized",
    "force",
    "force_requested",
    "acc_desired",
    "acc_deformed",
    "acc_realized",
)
#: arrays with one row per horizon
HORIZON_ARRAYS = (
    "t_horizon",
    "x_plan",
    "u_plan",
    "grad_norm",
    "jtj_eigenvalues",
    "constraint_residual",
    "solver_status",
    "solver_iterations",
    "contraction_predicted",
    "iterations_to_tol",
    "contraction_observed",
)
#: every result array of one scenario by name, in the order above: what the scenario kernel
#: (fptmpc.engine.loop_kernels.run_loop) receives as one argument and writes in place
#: (numba passes a namedtuple of arrays as one struct and reads its fields by name)
ResultArrays = namedtuple("ResultArrays", STEP_ARRAYS + HORIZON_ARRAYS)

#: summary metrics, all floats (NaN where undefined)
METRIC_NAMES = (
    "rms_realized_nominal",
    "rms_optimized_nominal",
    "rms_realized_optimized",
    "max_abs_realized_nominal",
    "max_abs_optimized_nominal",
    "max_abs_realized_optimized",
    "max_abs_force",
    "rms_force",
    "final_grad_norm_median",
    "final_grad_norm_max",
    "constraint_residual_max",
    "saturation_fraction",
    "wall_time_s",
)


#: arrays with a trailing coordinate axis for d > 1
COORD_ARRAYS = ("x_nominal", "x_optimized", "x_realized", "v_realized", "acc_desired",
                "acc_deformed", "acc_realized", "x_plan")
#: arrays with a trailing input axis for d > 1
INPUT_ARRAYS = ("force", "force_requested", "u_plan")
#: metrics that get a per-coordinate copy ``name[coord]`` for d > 1
COORD_METRICS = ("rms_realized_nominal", "rms_optimized_nominal", "rms_realized_optimized",
                 "max_abs_realized_nominal", "max_abs_optimized_nominal",
                 "max_abs_realized_optimized")
#: metrics that get a per-input copy ``name[input]`` for d > 1
INPUT_METRICS = ("max_abs_force", "rms_force")


def metric_names(coords: tuple[str, ...] = ("x",), inputs: tuple[str, ...] = ("u",)
                 ) -> tuple[str, ...]:
    """The metric names of a scenario with these coordinates and inputs: METRIC_NAMES for
    d = 1; for d > 1 followed by ``<metric>[<coord>]`` (COORD_METRICS, coordinate by
    coordinate) and ``<metric>[<input>]`` (INPUT_METRICS)."""
    if len(coords) <= 1:
        return METRIC_NAMES
    per = tuple(f"{m}[{c}]" for c in coords for m in COORD_METRICS)
    per += tuple(f"{m}[{u}]" for u in inputs for m in INPUT_METRICS)
    return METRIC_NAMES + per


def _sumsq(d: np.ndarray) -> np.ndarray:
    """Σ_c e_c² per time (d = 1: e², the scalar code's product)."""
    return d * d if d.ndim == 1 else np.sum(d * d, axis=1)


def _rms_norm(d: np.ndarray) -> float:
    """RMS over time of ‖e(t)‖₂ over the finite rows: sqrt(mean(Σ_c e_c²))."""
    ss = _sumsq(d)
    ss = ss[np.isfinite(ss)]
    return float(np.sqrt(np.mean(ss))) if ss.size else math.nan


def _max_norm(d: np.ndarray) -> float:
    """max over time of ‖e(t)‖₂ over the rows without NaN (d = 1: max |e|)."""
    n = np.abs(d) if d.ndim == 1 else np.sqrt(np.sum(d * d, axis=1))
    n = n[~np.isnan(n)]
    return float(np.max(n)) if n.size else math.nan


def error_metrics(arrays: dict[str, np.ndarray], coords: tuple[str, ...] = ("x",),
                  inputs: tuple[str, ...] = ("u",)) -> dict[str, float]:
    """The position-error and force metrics (COORD_METRICS, INPUT_METRICS and
    saturation_fraction) of result ``arrays`` of any d, in NumPy: the norm metrics, and for
    d > 1 the per-coordinate/input ones of :func:`metric_names`.  For d = 1 equal bit for
    bit to fptmpc.engine.closed_loop.scenario_metrics."""
    xr, xo, xn = arrays["x_realized"], arrays["x_optimized"], arrays["x_nominal"]
    bad = np.isnan(xr) | np.isnan(xo)
    ok = ~(bad if bad.ndim == 1 else np.any(bad, axis=1))
    diffs = {"realized_nominal": (xr - xn)[ok], "optimized_nominal": (xo - xn)[ok],
             "realized_optimized": (xr - xo)[ok]}
    force, req = arrays["force"], arrays["force_requested"]
    fnan = np.isnan(force)
    done = ~(fnan if fnan.ndim == 1 else np.any(fnan, axis=1))
    out: dict[str, float] = {}
    for what, d in diffs.items():
        out[f"rms_{what}"] = _rms_norm(d)
    for what, d in diffs.items():
        out[f"max_abs_{what}"] = _max_norm(d)
    out["max_abs_force"] = _max_norm(force)
    out["rms_force"] = _rms_norm(force)
    differs = force[done] != req[done]
    if differs.ndim > 1:
        differs = np.any(differs, axis=1)
    out["saturation_fraction"] = float(np.mean(differs)) if done.any() else math.nan
    if xr.ndim > 1 and xr.shape[1] > 1:
        for c, name in enumerate(coords):
            for m in COORD_METRICS:
                what = m.split("_", 1)[1].removeprefix("abs_")
                d = diffs[what][:, c]
                out[f"{m}[{name}]"] = _rms_norm(d) if m.startswith("rms") else _max_norm(d)
        for c, name in enumerate(inputs):
            out[f"max_abs_force[{name}]"] = _max_norm(force[:, c])
            out[f"rms_force[{name}]"] = _rms_norm(force[:, c])
    return out


@dataclass
class ScenarioResult:
    """Everything one scenario produced; see the module docstring for shapes."""

    status: str  # "ok" | "diverged" | "failed"
    reason: str  # "" when ok
    diverged_step: int  # −1 when not diverged
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    #: None: ``arrays`` are the full result arrays; else (store level, sampling step) of
    #: arrays already reduced to what a study file keeps (fptmpc.store.format)
    stored_as: tuple[str, int] | None = None

    def __getattr__(self, name: str) -> np.ndarray:
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    def keys(self) -> list[str]:
        """Names ``res[name]`` answers: the arrays (module docstring), then the metrics."""
        return list(self.arrays) + [m for m in self.metrics if m not in self.arrays]

    def __getitem__(self, name: str) -> np.ndarray | float:
        """An array by name (``res["x_realized"]``, shape as in the module docstring), or
        a metric (``res["rms_force"]``, a float); KeyError names the known keys."""
        if not isinstance(name, str):
            raise TypeError(f"ScenarioResult keys are names (str), got {name!r}")
        if name in self.arrays:
            return self.arrays[name]
        if name in self.metrics:
            return self.metrics[name]
        raise KeyError(f"{name!r}: not an array or metric of this result; known keys: "
                       f"{', '.join(self.keys()) or '(none: the run failed before any)'}")

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self.arrays or name in self.metrics)


def horizon_count(n_steps: int, steps_per_interval: int, N: int, chaining: str) -> int:
    """Number of horizons a run solves: one per grid interval ("first-interval")
    or one per N−2 intervals ("block")."""
    span = steps_per_interval if chaining == "first-interval" else steps_per_interval * (N - 2)
    return -(-n_steps // span)


def result_shapes(cfg) -> dict[str, tuple[int, ...]]:
    """Shape of every array of ``run_scenario(cfg)``, known before running it.

    ``cfg`` is an :class:`fptmpc.engine.config.ScenarioConfig`.  The store uses this to
    pre-create stacked datasets.
    """
    S = cfg.n_steps
    N = cfg.N
    H = horizon_count(S, cfg.steps_per_interval, N, cfg.chaining)
    K = cfg.solver.budget + 1
    d = getattr(cfg, "d", 1)
    n = 3 * d * (N - 2)
    shapes: dict[str, tuple[int, ...]] = {}
    for name in STEP_ARRAYS:
        shapes[name] = (S + 1,) if name in ("t", "x_nominal", "x_optimized", "x_realized",
                                             "v_realized") else (S,)
    shapes.update(
        t_horizon=(H,),
        x_plan=(H, N),
        u_plan=(H, N - 2),
        grad_norm=(H, K),
        jtj_eigenvalues=(H, n),
        constraint_residual=(H,),
        solver_status=(H,),
        solver_iterations=(H,),
        contraction_predicted=(H,),
        iterations_to_tol=(H,),
        contraction_observed=(H,),
    )
    if d > 1:
        for name in COORD_ARRAYS + INPUT_ARRAYS:
            shapes[name] = shapes[name] + (d,)
    return shapes


def result_arrays(cfg) -> ResultArrays:
    """The result arrays of ``cfg`` before a run: float64 of :func:`result_shapes`, NaN, and
    ``solver_status`` STATUS_NOT_SOLVED (−1) until a horizon is solved.  ``t``,
    ``x_nominal`` and ``t_horizon`` are filled by the caller (fptmpc.engine.closed_loop)."""
    shapes = result_shapes(cfg)
    arrays = ResultArrays(**{name: np.full(shape, np.nan) for name, shape in shapes.items()})
    arrays.solver_status[:] = STATUS_NOT_SOLVED
    return arrays
