"""The adaptive controller for d > 1 (engine.adaptive_vec, docs/method.md §10) on the
hand-written two-mass chain of tests/multidof_plants.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from multidof_plants import Chain2, chain, chain_theta
from numba import njit

from fptmpc.engine.adaptive import controller_kernels, controller_params
from fptmpc.engine.adaptive_vec import (
    B_COND_MAX,
    deformation_A_range,
    deformation_factor,
    lu_factor,
    lu_solve,
    per_coordinate,
    phi_chord_max,
    track_reference_vec,
)
from fptmpc.engine.models import Duffing

#: each process compiles the d > 1 kernels (not cached on disk): slow
pytestmark = pytest.mark.slow

DT = 1e-3
EXACT = chain_theta()
#: the approximate model: every mass +20 % (and the other parameters too), so that
#: M = B B̂⁻¹ = Mass⁻¹·(1.2 Mass) = 1.2 I
APPROX = chain_theta(m=(1.2, 1.8), k=(120.0, 96.0), l=(0.6, 0.36), b=(1.44, 0.96), kc=24.0,
                     mc=0.24)


def sine_reference(S: int, amp=(0.3, 0.2), w=(3.0, 4.0)):
    t = np.arange(S)[:, None] * DT
    amp, w = np.asarray(amp), np.asarray(w)
    return (amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t))


def run(A: float, adaptive: bool = True, S: int = 4000, integrator: str = "euler",
        exact=EXACT, approx=APPROX, **kw):
    x, v, a = sine_reference(S)
    p = controller_params(DT, 5.0, A, "tanh", 2.0, 11, adaptive, integrator)
    r = track_reference_vec(chain(approx), chain(exact), x, v, a, p, **kw)
    err = np.linalg.norm(r.arrays["q"][1:] - x, axis=1)
    h = np.linalg.norm(r.arrays["acc_realized"] - r.arrays["acc_desired"], axis=1)
    return r, err, h


def test_the_dense_solve_pivots_and_solves():
    A = np.array([[1e-20, 1.0, 2.0], [1.0, 3.0, 0.5], [2.0, -1.0, 4.0]])
    b = np.array([1.0, -2.0, 0.5])
    LU, piv = A.copy(), np.zeros(3, dtype=np.int64)
    assert lu_factor(LU, piv)
    x = b.copy()
    lu_solve(LU, piv, x)
    np.testing.assert_allclose(A @ x, b, rtol=0, atol=1e-14)
    assert not lu_factor(np.array([[1.0, 2.0], [2.0, 4.0]]), np.zeros(2, dtype=np.int64))


def test_no_mismatch_keeps_the_deformation_at_rest_and_u_is_computed_torque():
    """Exact = approximate, holding an off-equilibrium point: q̈Des = 0, the realized
    acceleration is 0 to rounding, so h = 0 and the deformation never moves; u is the
    computed torque B̂⁻¹(0 − â)."""
    S = 500
    hold = np.array([0.2, -0.1])
    x = np.tile(hold, (S, 1))
    z = np.zeros((S, 2))
    p = controller_params(DT, 5.0, -3.0, "tanh", 3.0, 11, True, "euler")
    plant = chain(EXACT)
    r = track_reference_vec(plant, chain(EXACT), x, z, z, p, q0=hold, v0=0.0)
    assert r.status == "ok"
    a_hat, B = np.empty(2), np.empty((2, 2))
    Chain2.affine(hold, np.zeros(2), EXACT, a_hat, B)
    u_ct = np.linalg.solve(B, -a_hat)
    np.testing.assert_allclose(r.arrays["force"], np.tile(u_ct, (S, 1)), rtol=1e-12,
                               atol=1e-12)
    assert np.max(np.abs(r.arrays["acc_deformed"] - r.arrays["acc_desired"])) < 1e-12
    assert np.max(np.abs(r.arrays["q"] - hold)) < 1e-12


def test_the_vector_step_is_the_scalar_step_for_one_coordinate():
    """A one-mass chain without coupling is the Duffing oscillator: the vector kernel gives
    the scalar kernel's loop (same definitions of f_prev, r_prev and the same order)."""
    S = 1500
    t = np.arange(S) * DT
    x, v, a = 0.4 * np.sin(5 * t), 2.0 * np.cos(5 * t), -10.0 * np.sin(5 * t)
    ex, ap = (1.0, 100.0, 0.5, 1.2), (1.2, 120.0, 0.6, 1.5)
    for integrator in ("euler", "rk4"):
        p = controller_params(DT, 1.0, -3.0, "tanh", 3.0, 11, True, integrator)
        r = track_reference_vec(chain(chain_theta(*[(c,) for c in ap], 0.0, 0.0)),
                                chain(chain_theta(*[(c,) for c in ex], 0.0, 0.0)),
                                x[:, None], v[:, None], a[:, None], p)
        kern = controller_kernels(Duffing(*ap), Duffing(*ex))
        out = {k: np.full(S, np.nan) for k in ("des", "def", "req", "acc", "f")}
        q, qd = np.full(S + 1, np.nan), np.full(S + 1, np.nan)
        kern.track_reference(x, v, a, np.zeros(4), p, Duffing(*ap).theta, Duffing(*ex).theta,
                             100.0, q, qd, out["des"], out["def"], out["req"], out["acc"],
                             out["f"])
        np.testing.assert_allclose(r.arrays["q"][:, 0], q, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(r.arrays["force"][:, 0], out["f"], rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(r.arrays["acc_deformed"][:, 0], out["def"], rtol=1e-11,
                                   atol=1e-11)


def test_the_documented_ranges_for_the_mismatch():
    M = np.eye(2) * 1.2
    lo, hi = deformation_A_range(M, "tanh", 2.0)
    assert hi == 0.0 and lo == pytest.approx(-2.0 / (0.166372 * 1.2), rel=1e-5)
    glo, _ = deformation_A_range(M, "tanh", 2.0, everywhere=True)
    assert glo == pytest.approx(-2.0 / (phi_chord_max("tanh", 2.0) * 1.2))
    assert phi_chord_max("tanh", 2.0) == pytest.approx(1.1952, abs=1e-3)
    assert lo < glo < 0.0
    assert deformation_factor(-1.0, M) < 1.0 < deformation_factor(1.1 * lo, M)


@pytest.mark.parametrize("A", [-0.3, -0.6, -1.0, -1.3])
def test_mismatch_inside_the_global_range_converges(A):
    """+20 % model: inside (−2/(c_max μ), 0) the deformation residual h = q̈ − q̈Des settles
    and the position error decays from its 0.14 m start, far below computed torque's."""
    assert deformation_A_range(np.eye(2) * 1.2, everywhere=True)[0] < A
    r, err, h = run(A, q0=(0.1, -0.1))
    _, err_ct, _ = run(A, adaptive=False, q0=(0.1, -0.1))
    assert r.status == "ok"
    assert err[-500:].max() < 0.03 and err[-500:].max() < 0.1 * err_ct[-500:].max()
    assert h[-500:].max() < 0.7


def test_a_larger_A_converges_faster_and_outside_the_local_range_it_does_not():
    ends = {A: run(A, q0=(0.1, -0.1))[2][-500:].max() for A in (-0.05, -0.3, -1.3)}
    assert ends[-0.05] > ends[-0.3] > ends[-1.3]  # the factor 1 + φ'Aμ shrinks with |A|
    lo, _ = deformation_A_range(np.eye(2) * 1.2)
    r, err, h = run(1.4 * lo, q0=(0.1, -0.1))
    assert r.status == "ok"  # the saturation of φ keeps it bounded: a period-2 cycle
    assert h[-500:].mean() > 1.0 and h[-500:].max() > 10 * ends[-1.3]
    dh = np.sign(np.diff(h[-100:]))  # ‖h‖ alternates step by step: small, large, small, …
    assert np.all(dh[1:] == -dh[:-1])


def test_rk4_and_actuator_limits_per_input():
    r, err, _ = run(-1.0, integrator="rk4", q0=(0.1, -0.1))
    assert r.status == "ok" and err[-500:].max() < 0.03
    r, _, _ = run(-1.0, S=1000, q0=(0.1, -0.1), u_min=(-5.0, -math.inf), u_max=(5.0, 3.0))
    f, req = r.arrays["force"], r.arrays["force_requested"]
    assert f[:, 0].min() >= -5.0 and f[:, 0].max() <= 5.0 and f[:, 1].max() <= 3.0
    assert np.any(f != req)
    np.testing.assert_array_equal(f, np.clip(req, [-5.0, -np.inf], [5.0, 3.0]))


def test_an_ill_conditioned_B_fails_with_time_and_condition_number():
    m = (1.0, 1.0)
    bad = chain_theta(m=m, mc=1.0 - 1e-12)  # Mass nearly singular: κ₁(B̂) ≈ 1e12
    r, _, _ = run(-1.0, S=50, approx=bad)
    assert r.status == "failed" and r.step == 0
    assert "t = 0 s" in r.reason and "κ₁ = " in r.reason and "ill-conditioned" in r.reason
    assert float(r.reason.split("κ₁ = ")[1].split(")")[0]) > B_COND_MAX
    assert np.all(np.isnan(r.arrays["q"][1:]))


@njit(cache=False)
def _singular_affine(q, v, th, a, B):
    for i in range(q.shape[0]):
        a[i] = 0.0
        for j in range(q.shape[0]):
            B[i, j] = 1.0 if q[0] > 0.05 else (2.0 if i == j else 0.0)


class SingularLater(Chain2):
    affine = staticmethod(_singular_affine)


def test_a_singular_B_fails_at_the_step_it_becomes_singular():
    S = 400
    t = np.arange(S)[:, None] * DT
    x = np.hstack([0.5 * t, 0.0 * t])
    v = np.tile([0.5, 0.0], (S, 1))
    p = controller_params(DT, 5.0, -1.0, "tanh", 2.0, 11, True, "euler")
    ap = SingularLater()
    ap.theta = EXACT
    r = track_reference_vec(ap, chain(EXACT), x, v, np.zeros((S, 2)), p)
    assert r.status == "failed" and "singular" in r.reason and "κ₁ = inf" in r.reason
    assert r.arrays["q"][r.step, 0] > 0.05 >= r.arrays["q"][r.step - 1, 0]
    assert f"t = {r.step * DT:.4g} s" in r.reason


def test_arguments_are_checked():
    with pytest.raises(ValueError, match="q0: expected a number or a list of 2"):
        per_coordinate([1.0, 2.0, 3.0], 2, "q0")
    x, v, a = sine_reference(10)
    p = controller_params(DT, 5.0, -1.0)
    with pytest.raises(ValueError, match="x_ref: expected shape"):
        track_reference_vec(chain(APPROX), chain(EXACT), x[:, :1], v, a, p)
    with pytest.raises(ValueError, match="u_min: must be < u_max"):
        track_reference_vec(chain(APPROX), chain(EXACT), x, v, a, p, u_min=1.0, u_max=1.0)
