"""The FPT adaptive controller and exact plant kernels (fptmpc.engine.loop_kernels through
fptmpc.engine.adaptive; docs/method.md §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fptmpc.engine import adaptive as ad
from fptmpc.engine.models import Duffing, VanDerPol

EXACT = Duffing(m=1.0, k=100.0, l=0.5, b=1.2)
APPROX = Duffing(m=1.2, k=120.0, l=0.6, b=1.5)


def _run(x_ref, v_ref, a_ref, params, approx, exact, state0=(0.0, 0.0), bound=100.0):
    """track_reference; outs = (q̈Des, q̈Def, requested u, q̈, applied u)."""
    S = x_ref.shape[0]
    q, v = np.empty(S + 1), np.empty(S + 1)
    outs = [np.full(S, np.nan) for _ in range(5)]
    state = np.array([state0[0], state0[1], 0.0, 0.0])
    kern = ad.controller_kernels(approx, exact)
    ret = kern.track_reference(x_ref, v_ref, a_ref, state, params, approx.theta, exact.theta,
                               bound, q, v, *outs)
    return ret, q, v, outs


def _euler_reference(a: np.ndarray, x0: float, v0: float, dt: float):
    """A reference that the explicit-Euler plant can follow exactly."""
    S = a.shape[0]
    x, v = np.empty(S + 1), np.empty(S + 1)
    x[0], v[0] = x0, v0
    for n in range(S):
        x[n + 1] = x[n] + dt * v[n]
        v[n + 1] = v[n] + dt * a[n]
    return x, v


@pytest.mark.parametrize("phi,gain,xi_expected", [
    ("tanh", 2.0, 1.915008048), ("tanh", 1.5, 1.287839), ("algebraic", 2.0, 1.0)])
def test_phi_fixed_point_is_attractive(phi, gain, xi_expected):
    xi, dphi = ad.phi_fixed_point(phi, gain)
    kind = ad.phi_code(phi)
    assert dphi == pytest.approx(ad.phi_derivative(kind, gain, xi), rel=1e-14)
    assert xi == pytest.approx(xi_expected, abs=1e-6)
    assert ad.phi_value(kind, gain, xi) == pytest.approx(xi, abs=1e-13)
    assert 0.0 < ad.phi_derivative(kind, gain, xi) < 1.0


def test_phi_fixed_point_value_of_two_tanh():
    xi, _ = ad.phi_fixed_point("tanh", 2.0)
    assert ad.phi_derivative(ad.PHI_TANH, 2.0, xi) == pytest.approx(0.166372, abs=1e-6)


@pytest.mark.parametrize("kwargs,field", [
    (dict(dt=0.0), "dt"), (dict(Lambda=-1.0), "Lambda"), (dict(A=0.3), "A"),
    (dict(deform_from_step=0), "deform_from_step"), (dict(phi="cubic"), "phi"),
    (dict(phi_gain=1.0), "phi_gain"), (dict(integrator="rk2"), "integrator"),
    (dict(u_min=1.0, u_max=1.0), "u_min"), (dict(A=np.float32("nan")), "A"),
])
def test_controller_params_reject_bad_values(kwargs, field):
    args = dict(dt=1e-3, Lambda=1.0, A=-3.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        ad.controller_params(**args)


@pytest.mark.parametrize("plant", [EXACT, VanDerPol(m=0.8, k=4.0, mu=1.5)])
@pytest.mark.slow
def test_exact_model_without_adaptation_realizes_desired(plant):
    """Approximate = Exact, deformation off: q̈ = q̈Des and q follows the reference exactly."""
    dt, S = 1e-3, 3000
    t = np.arange(S) * dt
    a_ref = -10.0 * np.sin(5.0 * t) + 3.0 * np.cos(13.0 * t)
    x_ref, v_ref = _euler_reference(a_ref, 0.1, -0.4, dt)
    p = ad.controller_params(dt, 1.0, -3.0, adaptive=False)
    ret, q, v, (acc_des, acc_def, force, acc, applied) = _run(
        x_ref[:-1], v_ref[:-1], a_ref, p, plant, plant, state0=(0.1, -0.4))
    np.testing.assert_array_equal(applied, force)  # no actuator limits
    assert ret == -1
    np.testing.assert_allclose(acc, acc_des, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(acc_def, acc_des)
    np.testing.assert_allclose(q, x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-10)
    # the force is the exact inverse model: m q̈ + (restoring/damping terms)
    f0 = np.array([plant.f(qq, vv, 0.0) for qq, vv in zip(q[:-1], v[:-1], strict=True)])
    f_u = plant.partials(0.0, 0.0, 0.0)[3]
    np.testing.assert_allclose(force, (acc_des - f0) / f_u, rtol=1e-12, atol=1e-9)


def test_one_step_matches_equations_44_45():
    """One deformed step by hand: eq. 45 kinematic block, eq. 44 deformation, Euler."""
    p = ad.controller_params(1e-3, 1.0, -0.3, "tanh", 2.0, deform_from_step=1)
    xi, _ = ad.phi_fixed_point("tanh", 2.0)
    q, qd, r_prev, f_prev = 0.05, -0.3, 1.7, 2.9
    xo, vo, ao = 0.1, 0.2, -4.0
    state = np.array([q, qd, r_prev, f_prev])
    out = np.empty(5)
    ad.controller_kernels(APPROX, EXACT).controller_step(5, xo, vo, ao, state, p, APPROX.theta,
                                                         EXACT.theta, out)
    des = ao + 2 * 1.0 * (vo - qd) + 1.0 * (xo - q)
    h = f_prev - des
    dfm = r_prev + (2.0 * math.tanh(-0.3 * abs(h) + xi) - xi) * math.copysign(1.0, h)
    u = 1.2 * dfm + 120.0 * q + 0.6 * q**3 + 1.5 * qd
    acc = (u - 100.0 * q - 0.5 * q**3 - 1.2 * qd) / 1.0
    assert out[0] == pytest.approx(des, rel=1e-14)
    assert out[1] == pytest.approx(dfm, rel=1e-14)
    assert out[2] == pytest.approx(u, rel=1e-13)
    assert out[3] == pytest.approx(acc, rel=1e-12)
    np.testing.assert_allclose(state, [q + 1e-3 * qd, qd + 1e-3 * acc, dfm, acc], rtol=1e-13)


def test_deformation_starts_at_configured_step():
    dt, S = 1e-3, 40
    t = np.arange(S) * dt
    x_ref, v_ref, a_ref = 0.4 * np.sin(5 * t), 2.0 * np.cos(5 * t), -10.0 * np.sin(5 * t)
    p = ad.controller_params(dt, 1.0, -3.0, deform_from_step=11)
    _, _, _, (acc_des, acc_def, _, _, _) = _run(x_ref, v_ref, a_ref, p, APPROX, EXACT)
    np.testing.assert_array_equal(acc_def[:10], acc_des[:10])
    assert np.all(acc_def[10:] != acc_des[10:])


def test_adaptation_tracks_with_model_mismatch_where_plain_inverse_diverges():
    """Paper Table 1 mismatch, x^N = 0.4 sin 5t, Λ = 1: deformation on stays bounded with a
    small late error (both A), off diverges (docs/method.md §9.2)."""
    dt, S = 1e-3, 10_000
    t = np.arange(S) * dt
    x_ref, v_ref, a_ref = 0.4 * np.sin(5 * t), 2.0 * np.cos(5 * t), -10.0 * np.sin(5 * t)
    late = {}
    for A in (-3.0, -0.3):
        p = ad.controller_params(dt, 1.0, A)
        ret, q, _, _ = _run(x_ref, v_ref, a_ref, p, APPROX, EXACT)
        assert ret == -1
        late[A] = float(np.sqrt(np.mean((q[5000:-1] - x_ref[5000:]) ** 2)))
        assert late[A] < 0.06
    p_off = ad.controller_params(dt, 1.0, -3.0, adaptive=False)
    ret, q, _, _ = _run(x_ref, v_ref, a_ref, p_off, APPROX, EXACT)
    assert 0 <= ret < S  # diverged (|q| > 100 m) before the end
    assert abs(q[ret + 1]) > 100.0 or not np.isfinite(q[ret + 1])


def test_track_reference_reports_divergence_step():
    dt, S = 1e-3, 500
    a = np.full(S, 1000.0)
    x_ref, v_ref = _euler_reference(a, 0.0, 0.0, dt)
    p = ad.controller_params(dt, 1.0, -3.0, adaptive=False)
    ret, q, _, _ = _run(x_ref[:-1], v_ref[:-1], a, p, EXACT, EXACT, bound=1.0)
    # |q| first exceeds 1 m where x_ref does
    first = int(np.argmax(np.abs(x_ref) > 1.0)) - 1
    assert ret == first
    assert abs(q[ret + 1]) > 1.0 and abs(q[ret]) <= 1.0


def test_track_plan_one_interval_matches_reference_formula():
    """Constant-acceleration first interval: aO = second difference / Δt_h², xO = x1 + v τ +
    aO τ²/2 (docs/method.md §5.3), and accel_mode 1 uses the generator model's f."""
    gen = Duffing(0.9, 90.0, 0.4, 0.7)
    plan_x = np.array([0.0, 0.01, 0.05, 0.1, 0.12, 0.1])
    plan_u = np.array([10.0, 9.0, 8.0, 7.0])
    dt, dt_h, spi = 1e-3, 5e-2, 50
    for mode, a_exp in ((0, (0.05 - 0.02 + 0.0) / dt_h**2), (1, gen.f(0.0, 0.2, 10.0))):
        S = spi
        arrs = [np.full(S + 1, np.nan) for _ in range(3)] + [np.full(S, np.nan) for _ in range(5)]
        state = np.zeros(4)
        p = ad.controller_params(dt, 1.0, -3.0)
        kern = ad.controller_kernels(APPROX, EXACT, generator=gen)
        nxt = kern.track_plan(plan_x, plan_u, 1, spi, dt_h, mode, gen.theta, 0, S, state, p,
                              APPROX.theta, EXACT.theta, 100.0, *arrs)
        assert nxt == S
        tau = np.arange(S + 1) * dt
        np.testing.assert_allclose(arrs[0], 0.2 * tau + 0.5 * a_exp * tau**2, rtol=1e-12,
                                   atol=1e-15)
        # eq. 45 at step 0: plant at rest at x1 = 0, reference velocity v1 = 0.2 m/s
        np.testing.assert_allclose(arrs[3][0], a_exp + 2.0 * (0.2 - 0.0), rtol=1e-12)


def _free_oscillation(integrator: str, dt: float, T: float = 1.0) -> tuple[float, float]:
    """(q, q̇) at T of the unforced, undamped linear oscillator q̈ = −ω² q (ω = 10 rad/s) from
    q = 0.1, q̇ = 0, stepped by the exact-plant kernel."""
    plant = Duffing(m=1.0, k=100.0, l=0.0, b=0.0)
    kern = ad.controller_kernels(plant, plant)
    lk_ = __import__("fptmpc.engine.loop_kernels", fromlist=["x"])
    code = lk_.RK4 if integrator == "rk4" else lk_.EULER
    q, v = 0.1, 0.0
    for _ in range(int(round(T / dt))):
        q, v, _ = kern.plant_step(q, v, 0.0, dt, plant.theta, code)
    return q, v


def test_rk4_plant_converges_with_fourth_order():
    """Halving Δt divides the RK4 error of a free oscillation by 2⁴ (Euler's by 2)."""
    exact = 0.1 * math.cos(10.0)
    steps = {"rk4": (1e-2, 5e-3, 2.5e-3), "euler": (2e-4, 1e-4, 5e-5)}
    err = {m: [abs(_free_oscillation(m, dt)[0] - exact) for dt in dts]
           for m, dts in steps.items()}
    for e0, e1 in zip(err["rk4"], err["rk4"][1:], strict=False):
        assert math.log2(e0 / e1) == pytest.approx(4.0, abs=0.15)
    for e0, e1 in zip(err["euler"], err["euler"][1:], strict=False):
        assert math.log2(e0 / e1) == pytest.approx(1.0, abs=0.15)
    assert err["rk4"][-1] < 1e-8 < err["euler"][-1]  # RK4 at 2.5 ms beats Euler at 0.05 ms


def test_actuator_limits_clip_the_applied_force_only():
    """With |u| <= 20 N the plant receives the clipped force, the controller's request is
    kept, and the plant integrates the clipped one."""
    dt, S = 1e-3, 2000
    t = np.arange(S) * dt
    x_ref, v_ref, a_ref = 0.4 * np.sin(5 * t), 2.0 * np.cos(5 * t), -10.0 * np.sin(5 * t)
    p = ad.controller_params(dt, 1.0, -3.0, u_min=-20.0, u_max=20.0)
    ret, q, v, (_, _, req, acc, applied) = _run(x_ref, v_ref, a_ref, p, APPROX, EXACT)
    assert ret == -1
    np.testing.assert_array_equal(applied, np.clip(req, -20.0, 20.0))
    assert np.any(np.abs(req) > 20.0) and np.max(np.abs(applied)) <= 20.0
    f = np.array([EXACT.f(qq, vv, uu) for qq, vv, uu in zip(q[:-1], v[:-1], applied,
                                                            strict=True)])
    np.testing.assert_allclose(acc, f, rtol=1e-12, atol=1e-12)
