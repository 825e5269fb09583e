"""Measurement noise and disturbance force in the closed loop (docs/method.md §11):
defaults bit for bit, seeded reproducibility across processes, the noise the loop really
measures with, the disturbance shapes the plant really receives, and bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_paper_bits import result_digest

from fptmpc.cli import main
from fptmpc.engine import config_replace, run_scenario, simulate
from fptmpc.engine.config import ConfigError, ScenarioConfig, config_from_dict, config_to_flat
from fptmpc.engine.loop_noise import (
    EXT_STATE_SIZE,
    P_ACC_ALPHA,
    S_ACC_OBS,
    S_N_MEAS,
    S_NV,
    S_NX,
    measure,
)
from fptmpc.engine.models import Duffing
from fptmpc.engine.noise import (
    SIG_FORCE,
    SIG_V_NOISE,
    SIG_X_NOISE,
    config_entropy,
    loop_signals,
)

BASE = config_replace(ScenarioConfig(), {"T": 1.0, "controller.phi_gain": 3.0})
NOISY = {"noise.x_std": 1e-3, "noise.v_std": 5e-3, "noise.accel_filter_tau": 5e-3,
         "noise.seed": 7}


def same_arrays(a, b) -> bool:
    return sorted(a.arrays) == sorted(b.arrays) and all(
        np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True) for k in a.arrays)


def same_metrics(a, b) -> bool:
    return all(a.metrics[k] == b.metrics[k] or (math.isnan(a.metrics[k]) and
                                                 math.isnan(b.metrics[k]))
               for k in a.metrics if k != "wall_time_s")


# ------------------------------------------------------------------------ defaults


@pytest.mark.slow
def test_zero_noise_and_no_disturbance_are_the_defaults_bit_for_bit():
    ref = run_scenario(BASE)
    explicit = config_replace(BASE, {"noise.x_std": 0.0, "noise.v_std": 0.0,
                                     "noise.accel_filter_tau": 0.0, "noise.seed": 3,
                                     "disturbance.kind": "none", "disturbance.amplitude": 5.0,
                                     "controller.kind": "fpt"})
    res = run_scenario(explicit)
    assert res.status == ref.status == "ok"
    assert same_arrays(res, ref) and same_metrics(res, ref)
    # a zero-amplitude step takes the disturbance branch and still adds nothing
    zero_step = run_scenario(config_replace(BASE, {"disturbance.kind": "step",
                                                   "disturbance.amplitude": 0.0}))
    assert same_arrays(zero_step, ref) and same_metrics(zero_step, ref)


def test_default_fields_stay_out_of_the_flat_dict_so_ids_do_not_move():
    flat = config_to_flat(BASE)
    assert not any(k.startswith(("noise.", "disturbance.")) or k == "controller.kind"
                   for k in flat)
    cfg = config_replace(BASE, {"noise.x_std": 0.01, "disturbance.kind": "sine",
                                "controller.kind": "mpc-hold"})
    flat = config_to_flat(cfg)
    assert flat["noise.x_std"] == 0.01 and flat["disturbance.kind"] == "sine"
    assert flat["controller.kind"] == "mpc-hold" and "noise.v_std" not in flat
    assert config_from_dict(flat) == cfg  # the flat dict still says everything


def test_measured_loop_without_noise_is_the_exact_loop_up_to_rounding():
    """An unfiltered measured loop (τ so small that α = 1) with zero noise: the finite
    difference of the exact Euler velocity is the previous step's acceleration."""
    ref = run_scenario(BASE)
    cfg = config_replace(BASE, {"noise.accel_filter_tau": 1e-12})
    res = run_scenario(cfg)
    assert res.status == "ok"
    assert not np.array_equal(res.x_realized, ref.x_realized)  # the other branch ran
    np.testing.assert_allclose(res.x_realized, ref.x_realized, rtol=0, atol=1e-9)


# ------------------------------------------------------------------------ reproducible


def test_signals_are_seeded_by_the_config_and_not_by_its_name():
    cfg = config_replace(BASE, NOISY)
    a, b = loop_signals(cfg), loop_signals(config_replace(cfg, {"name": "other"}))
    assert np.array_equal(a, b)
    assert config_entropy(cfg) == config_entropy(config_replace(cfg, {"name": "x"}))
    c = loop_signals(config_replace(cfg, {"noise.seed": 8}))
    d = loop_signals(config_replace(cfg, {"exact.params.m": 1.1}))
    assert not np.array_equal(a[SIG_X_NOISE], c[SIG_X_NOISE])
    assert not np.array_equal(a[SIG_X_NOISE], d[SIG_X_NOISE])


def test_compared_settings_see_the_same_realization():
    """Common random numbers: the controller kind, the planner and the noise level do not
    change the draws (the noise is the same standard normals, scaled)."""
    cfg = config_replace(BASE, NOISY)
    a = loop_signals(cfg)
    for change in ({"controller.kind": "computed-torque"}, {"controller.Lambda": 2.0},
                   {"solver.method": "newton"}, {"cost.B_x": 10.0}):
        assert np.array_equal(a, loop_signals(config_replace(cfg, change))), change
    scaled = loop_signals(config_replace(cfg, {"noise.x_std": 2 * cfg.noise.x_std}))
    assert np.array_equal(scaled[SIG_X_NOISE], 2 * a[SIG_X_NOISE])
    assert loop_signals(BASE).shape == (3, 0)  # nothing drawn without noise


@pytest.mark.slow
def test_kernel_and_python_reference_agree_bit_for_bit_with_noise_and_disturbance():
    cfg = config_replace(BASE, {**NOISY, "disturbance.kind": "white",
                                "disturbance.amplitude": 2.0, "disturbance.onset": 0.3})
    a, b = run_scenario(cfg), simulate(cfg)
    assert a.status == b.status == "ok"
    assert same_arrays(a, b)  # the metrics: kernel sums vs NumPy's, equal up to rounding
    for k in a.metrics:
        if k != "wall_time_s":
            assert a.metrics[k] == pytest.approx(b.metrics[k], rel=1e-12, nan_ok=True), k


_CHILD = """
import json, sys
sys.path.insert(0, {tests!r})
from test_paper_bits import result_digest
from fptmpc.engine import config_from_dict, run_scenario
cfg = config_from_dict(json.loads({flat!r}))
print(json.dumps(result_digest(run_scenario(cfg))))
"""


@pytest.mark.slow
@pytest.mark.subprocess
def test_a_noisy_scenario_is_identical_in_another_process():
    cfg = config_replace(BASE, {**NOISY, "disturbance.kind": "white",
                                "disturbance.amplitude": 1.0, "name": "here"})
    here = result_digest(run_scenario(cfg))
    flat = config_to_flat(config_replace(cfg, {"name": "there"}))  # another label too
    code = _CHILD.format(tests=str(Path(__file__).parent), flat=json.dumps(flat))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=900, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == here


# ------------------------------------------------------------------------ noise present


def test_noise_sequences_have_the_configured_std():
    cfg = config_replace(BASE, {"T": 20.0, "noise.x_std": 2e-3, "noise.v_std": 3e-2})
    sig = loop_signals(cfg)
    S = cfg.n_steps
    assert sig.shape == (3, S)
    for row, std in ((SIG_X_NOISE, 2e-3), (SIG_V_NOISE, 3e-2)):
        x = sig[row]
        assert abs(np.std(x) / std - 1.0) < 0.03  # 20,000 draws: σ of the ratio ≈ 0.5 %
        assert abs(np.mean(x)) < 4 * std / math.sqrt(S)
        assert abs(np.corrcoef(x[1:], x[:-1])[0, 1]) < 4 / math.sqrt(S)  # white
    assert abs(np.corrcoef(sig[SIG_X_NOISE], sig[SIG_V_NOISE])[0, 1]) < 4 / math.sqrt(S)
    assert np.all(sig[SIG_FORCE] == 0.0)


def test_the_loop_plans_from_the_measured_state():
    """Each horizon starts at x_1 = q + n_x, x_2 = x_1 + Δt_h (q̇ + n_v) (stored plan vs the
    stored true state): the measured-minus-true signal is the drawn noise, of its std."""
    cfg = config_replace(BASE, {"T": 10.0, "noise.x_std": 1e-3, "noise.v_std": 1e-2})
    res = run_scenario(cfg)
    assert res.status == "ok"
    sig = loop_signals(cfg)
    n0 = np.arange(res.x_plan.shape[0]) * cfg.steps_per_interval
    ex = res.x_plan[:, 0] - res.x_realized[n0]
    ev = (res.x_plan[:, 1] - res.x_plan[:, 0]) / cfg.dt_h - res.v_realized[n0]
    np.testing.assert_allclose(ex, sig[SIG_X_NOISE, n0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(ev, sig[SIG_V_NOISE, n0], rtol=0, atol=1e-12)
    assert abs(np.std(ex) / 1e-3 - 1.0) < 0.25 and abs(np.std(ev) / 1e-2 - 1.0) < 0.25
    # and the controller acted on it: the forces differ from the noise-free run
    assert not np.array_equal(res.force, run_scenario(BASE).force)


def test_observed_acceleration_is_the_filtered_difference_of_the_measured_velocity():
    dt, tau = 1e-3, 5e-3
    params = np.zeros(24)
    params[7] = dt
    params[P_ACC_ALPHA] = -math.expm1(-dt / tau)
    alpha = params[P_ACC_ALPHA]
    rng = np.random.default_rng(1)
    v, nv, nx = rng.normal(size=50), rng.normal(size=50) * 0.1, rng.normal(size=50) * 0.01
    state = np.zeros(EXT_STATE_SIZE)
    want_a = 0.0
    for n in range(50):
        state[0], state[1], state[S_NX], state[S_NV] = 0.3 * n, v[n], nx[n], nv[n]
        qm, vm, a = measure(state, params)
        assert qm == 0.3 * n + nx[n] and vm == v[n] + nv[n]
        fd = ((v[n] + nv[n]) - (v[n - 1] + nv[n - 1])) / dt if n else 0.0
        want_a = 0.0 if n == 0 else fd if n == 1 else want_a + alpha * (fd - want_a)
        assert a == pytest.approx(want_a, rel=1e-12, abs=1e-12)
        assert state[S_ACC_OBS] == a and state[S_N_MEAS] == n + 1


def test_filtered_acceleration_noise_is_about_sigma_v_over_tau():
    """White velocity noise through the difference and the filter: σ_a = α√(2/(2−α))σ_v/Δt."""
    dt, tau, sv = 1e-3, 1e-2, 1e-3
    params = np.zeros(24)
    params[7] = dt
    alpha = params[P_ACC_ALPHA] = -math.expm1(-dt / tau)
    nv = np.random.default_rng(2).normal(size=40_000) * sv
    state = np.zeros(EXT_STATE_SIZE)
    out = np.empty(nv.size)
    for n in range(nv.size):
        state[S_NV] = nv[n]
        out[n] = measure(state, params)[2]
    want = alpha * math.sqrt(2.0 / (2.0 - alpha)) * sv / dt
    assert abs(np.std(out[200:]) / want - 1.0) < 0.05
    assert abs(want / (sv / tau) - 1.0) < 0.1


# ------------------------------------------------------------------------ disturbance


EXACT = Duffing(m=1.0, k=100.0, l=0.5, b=1.2)  # the default exact plant


def realized_disturbance(res) -> np.ndarray:
    """d/m from the stored arrays: realized q̈ minus the exact model's f at the applied force
    (Duffing: f = (u − kx − lx³ − bv)/m, so the difference is d/m, m = 1)."""
    S = res.force.shape[0]
    x, v = res.x_realized[:S], res.v_realized[:S]
    return res.acc_realized - np.vectorize(EXACT.f)(x, v, res.force)


def test_step_disturbance_starts_at_its_onset():
    cfg = config_replace(BASE, {"disturbance.kind": "step", "disturbance.amplitude": 3.0,
                                "disturbance.onset": 0.4037})
    res = run_scenario(cfg)
    assert res.status == "ok"
    d = realized_disturbance(res)
    first = math.ceil(0.4037 / cfg.dt)
    np.testing.assert_allclose(d[:first], 0.0, atol=1e-9)
    np.testing.assert_allclose(d[first:], 3.0, atol=1e-9)


def test_sine_disturbance_has_its_frequency_and_amplitude():
    f, a, t0 = 7.0, 2.5, 0.1
    cfg = config_replace(BASE, {"T": 2.0, "disturbance.kind": "sine",
                                "disturbance.amplitude": a, "disturbance.frequency": f,
                                "disturbance.onset": t0})
    res = run_scenario(cfg)
    d = realized_disturbance(res)
    t = res.t[:-1]
    want = np.where(t >= t0, a * np.sin(2 * np.pi * f * (t - t0)), 0.0)
    np.testing.assert_allclose(d, want, atol=1e-9)
    # the spectrum's peak is at f
    spec = np.abs(np.fft.rfft(d[t >= t0]))
    freqs = np.fft.rfftfreq(int(np.sum(t >= t0)), cfg.dt)
    assert abs(freqs[np.argmax(spec)] - f) <= freqs[1]


def test_white_disturbance_has_its_std_and_bandwidth():
    a, bw = 1.5, 5.0
    cfg = config_replace(BASE, {"T": 20.0, "disturbance.kind": "white",
                                "disturbance.amplitude": a, "disturbance.bandwidth": bw})
    d = loop_signals(cfg)[SIG_FORCE]
    rho = math.exp(-2 * math.pi * bw * cfg.dt)
    assert abs(np.corrcoef(d[1:], d[:-1])[0, 1] - rho) < 1e-3
    # 20 s at a 32 ms correlation time: ~600 independent samples, σ of the ratio ≈ 3 %
    assert abs(np.std(d) / a - 1.0) < 0.15
    short = config_replace(cfg, {"T": 1.0})  # another config: its own draws
    res = run_scenario(short)
    np.testing.assert_allclose(realized_disturbance(res), loop_signals(short)[SIG_FORCE],
                               atol=1e-9)


# ------------------------------------------------------------------------ bad input


@pytest.mark.parametrize("changes, path", [
    ({"noise.x_std": -1e-3}, "noise.x_std"),
    ({"noise.v_std": -1.0}, "noise.v_std"),
    ({"noise.accel_filter_tau": -1e-3}, "noise.accel_filter_tau"),
    ({"noise.x_std": math.inf}, "noise.x_std"),
    ({"noise.seed": -1}, "noise.seed"),
    ({"noise.seed": 1.5}, "noise.seed"),
    ({"disturbance.kind": "impulse"}, "disturbance.kind"),
    ({"disturbance.kind": "white", "disturbance.amplitude": -1.0}, "disturbance.amplitude"),
    ({"disturbance.frequency": 0.0}, "disturbance.frequency"),
    ({"disturbance.bandwidth": -1.0}, "disturbance.bandwidth"),
    ({"disturbance.onset": -0.1}, "disturbance.onset"),
    ({"controller.kind": "pid"}, "controller.kind"),
])
def test_bad_values_name_the_field(changes, path):
    with pytest.raises(ConfigError) as err:
        config_replace(BASE, changes)
    assert err.value.path == path and "\n" not in str(err.value)


def test_a_disturbance_is_refused_for_d_above_one():
    two = {"exact.kind": "arm2", "approximate.kind": "arm2", "generator.kind": "arm2"}
    with pytest.raises(ConfigError) as err:
        config_replace(BASE, {**two, "disturbance.kind": "step"})
    assert err.value.path == "disturbance.kind" and "d = 1" in str(err.value)


@pytest.mark.slow
def test_measurement_noise_for_a_two_link_arm():
    """d > 1 (each process compiles the vector kernels): the plan starts at the measured
    state per coordinate; without noise the measured loop is the exact one up to rounding."""
    from test_multidof_loop import arm

    cfg = arm(**{"T": 0.5, "noise.x_std": 1e-3, "noise.v_std": 1e-2,
                 "noise.accel_filter_tau": 2e-3})
    res = run_scenario(cfg)
    assert res.status == "ok", res.reason
    sig = loop_signals(cfg)
    assert sig.shape == (3, cfg.n_steps, 2)
    n0 = np.arange(res.x_plan.shape[0]) * cfg.steps_per_interval
    np.testing.assert_allclose(res.x_plan[:, 0] - res.x_realized[n0], sig[0, n0], atol=1e-15)
    ev = (res.x_plan[:, 1] - res.x_plan[:, 0]) / cfg.dt_h - res.v_realized[n0]
    np.testing.assert_allclose(ev, sig[1, n0], atol=1e-12)
    ref = simulate(cfg)
    for k in res.arrays:
        assert res.arrays[k].tobytes() == ref.arrays[k].tobytes(), k
    exact = run_scenario(arm(**{"T": 0.5}))
    limit = run_scenario(arm(**{"T": 0.5, "noise.accel_filter_tau": 1e-12}))
    assert not np.array_equal(limit.x_realized, exact.x_realized)
    np.testing.assert_allclose(limit.x_realized, exact.x_realized, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_a_bad_noise_field_in_a_study_file_is_one_line(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[study]\nname = "t"\n[base]\nT = 0.1\n"noise.x_std" = -0.01\n')
    rc = main(["run", str(path), "-o", str(tmp_path / "b.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and "noise.x_std" in err and ">= 0" in err
    assert "Traceback" not in err and len(err.splitlines()) == 1


NOISY_STUDY = """
[study]
name = "noisy"
[store]
level = "full"
[base]
T = 0.5
"noise.v_std" = 0.01
"noise.accel_filter_tau" = 0.005
"disturbance.kind" = "white"
"disturbance.amplitude" = 1.0
[grid]
"noise.x_std" = [0.0, 0.001]
"controller.kind" = ["fpt", "mpc-hold"]
"""


@pytest.mark.slow
@pytest.mark.cluster
def test_a_noisy_study_on_two_workers_equals_the_serial_run(tmp_path):
    """Each scenario's draws come from its own config: a 2-worker local Dask run (batches
    of one, so the rows spread over the workers) writes the file a serial run writes."""
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.cluster import InProcess, open_client
    from fptmpc.studies.runner import run_study
    from fptmpc.studies.spec import parse_study

    study = parse_study(NOISY_STUDY, source="noisy.toml")
    sc = study.expand()
    serial, local = tmp_path / "serial.h5", tmp_path / "local.h5"
    with StudyStore.open(serial, study, sc) as store:
        run_study(sc, store, InProcess())
    with open_client(None, workers=2) as client, StudyStore.open(local, study, sc) as store:
        run_study(sc, store, client, batch_size=1)
    from fptmpc.analysis import open_study

    with open_study(serial) as a, open_study(local) as b:
        assert list(a.to_dataframe()["status"]) == ["ok"] * 4
        for s in sc:
            ra, rb = a.at(s.index), b.at(s.index)
            assert (ra.id, ra.status) == (rb.id, rb.status) == (s.id, "ok")
            for name in ra.keys():
                np.testing.assert_array_equal(ra[name], rb[name], err_msg=name)
            for m, v in ra.metrics.items():
                if m != "wall_time_s":
                    np.testing.assert_array_equal(rb.metrics[m], v, err_msg=m)
