"""controller.kind (docs/method.md §11.4): computed-torque is fpt without adaptation bit for
bit; mpc-hold applies exactly the plan's input of each interval over Δt_h, checked against
the plan a result and a full-level study file store."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fptmpc.analysis.reader import open_study
from fptmpc.cli import main
from fptmpc.engine import config_replace, paper_scenario, run_scenario, simulate
from fptmpc.engine.config import ScenarioConfig

FLS = config_replace(paper_scenario("fast-loose-sharp"), {"T": 1.0})


def assert_same(a, b) -> None:
    assert (a.status, a.reason, a.diverged_step) == (b.status, b.reason, b.diverged_step)
    for k in a.arrays:
        assert a.arrays[k].tobytes() == b.arrays[k].tobytes(), k
    for k in a.metrics:
        if k != "wall_time_s":
            assert a.metrics[k] == b.metrics[k] or (math.isnan(a.metrics[k]) and
                                                     math.isnan(b.metrics[k])), k


@pytest.mark.slow
def test_computed_torque_is_fpt_without_adaptation_bit_for_bit():
    off = run_scenario(config_replace(FLS, {"controller.adaptive": False}))
    ct = run_scenario(config_replace(FLS, {"controller.kind": "computed-torque"}))
    assert ct.status == "ok"
    assert_same(ct, off)
    # adaptive is read only by kind = "fpt"
    ct_off = run_scenario(config_replace(FLS, {"controller.kind": "computed-torque",
                                               "controller.adaptive": False}))
    assert_same(ct_off, off)
    fpt = run_scenario(FLS)
    assert not np.array_equal(fpt.force, ct.force)
    # deformation is what makes the difference: q̈Def = q̈Des without it
    assert np.array_equal(ct.acc_deformed, ct.acc_desired)


def hold_windows(res, spi: int, n_int: int):
    """(step slice, planned input) of every tracked interval of every horizon."""
    S = res.force.shape[0]
    for h in range(res.u_plan.shape[0]):
        for j in range(n_int):
            n0 = (h * n_int + j) * spi
            if n0 >= S:
                return
            yield slice(n0, min(n0 + spi, S)), res.u_plan[h, j]


def test_mpc_hold_applies_the_plans_first_input_over_each_interval():
    cfg = config_replace(FLS, {"controller.kind": "mpc-hold"})
    res = run_scenario(cfg)
    assert res.status == "ok"
    windows = list(hold_windows(res, cfg.steps_per_interval, 1))
    assert len(windows) == res.u_plan.shape[0] == 20
    for sl, u in windows:
        assert np.all(res.force_requested[sl] == u) and np.all(res.force[sl] == u)
    # no tracking controller: the deformed and desired signals are the plan's acceleration
    assert np.array_equal(res.acc_desired, res.acc_deformed)
    # the Python reference loop agrees bit for bit
    ref = simulate(cfg)
    for k in res.arrays:
        assert res.arrays[k].tobytes() == ref.arrays[k].tobytes(), k


def test_mpc_hold_clips_the_held_input_and_follows_block_chaining():
    cfg = config_replace(FLS, {"controller.kind": "mpc-hold", "exact.u_max": 9.5,
                               "chaining": "block", "N": 8})
    res = run_scenario(cfg)
    n_int = cfg.N - 2
    seen = 0
    for sl, u in hold_windows(res, cfg.steps_per_interval, n_int):
        if np.isnan(res.force[sl][0]):
            break
        assert np.all(res.force_requested[sl] == u)
        assert np.all(res.force[sl] == min(u, 9.5))
        seen += 1
    assert seen == cfg.n_steps // cfg.steps_per_interval
    assert res.metrics["saturation_fraction"] > 0


def test_mpc_hold_is_refused_where_it_cannot_run():
    from fptmpc.engine.config import ConfigError

    with pytest.raises(ConfigError) as err:
        config_replace(FLS, {"controller.kind": "hold"})
    assert err.value.path == "controller.kind" and "mpc-hold" in str(err.value)


@pytest.mark.slow
def test_three_kinds_in_one_study_file_at_the_full_level(tmp_path, capsys):
    """The stored plan and forces of a full-level study: mpc-hold's force is u_plan[h, 0]
    over each Δt_h; the table names each row's kind (the default fpt included)."""
    study = tmp_path / "kinds.toml"
    study.write_text('[study]\nname = "kinds"\n[store]\nlevel = "full"\n[base]\nT = 0.5\n'
                     '"controller.phi_gain" = 3.0\n'
                     '[grid]\n"controller.kind" = ["fpt", "computed-torque", "mpc-hold"]\n')
    out = tmp_path / "kinds.h5"
    rc = main(["run", str(study), "-o", str(out), "--serial"])
    assert rc == 0, capsys.readouterr().err
    with open_study(out) as st:
        df = st.to_dataframe()
        assert list(df["controller.kind"]) == ["fpt", "computed-torque", "mpc-hold"]
        assert set(df["status"]) == {"ok"}
        hold = st.scenario(2)
        u_plan, force = np.asarray(hold["u_plan"]), np.asarray(hold["force"])
        spi = 50
        for h in range(u_plan.shape[0]):
            assert np.all(force[h * spi:(h + 1) * spi] == u_plan[h, 0])
        ct = st.scenario(1)
        direct = run_scenario(config_replace(ScenarioConfig(), {
            "T": 0.5, "controller.phi_gain": 3.0, "controller.adaptive": False}))
        assert np.asarray(ct["force"]).tobytes() == direct.force.tobytes()


@pytest.mark.slow
def test_the_kinds_for_a_two_link_arm():
    """d > 1 (each process compiles the vector kernels): computed-torque is adaptive off bit
    for bit, mpc-hold holds the plan's first input vector over each interval."""
    from test_multidof_loop import arm

    off = run_scenario(arm(**{"T": 0.5, "controller.adaptive": False}))
    ct = run_scenario(arm(**{"T": 0.5, "controller.kind": "computed-torque"}))
    assert ct.status == "ok", ct.reason
    assert_same(ct, off)
    cfg = arm(**{"T": 0.5, "controller.kind": "mpc-hold", "exact.u_max": [50.0, 1.0]})
    hold = run_scenario(cfg)
    assert hold.status == "ok", hold.reason
    spi = cfg.steps_per_interval
    for h in range(hold.u_plan.shape[0]):
        sl = slice(h * spi, (h + 1) * spi)
        assert np.all(hold.force_requested[sl] == hold.u_plan[h, 0])
        assert np.all(hold.force[sl] == np.minimum(hold.u_plan[h, 0], [50.0, 1.0]))
    assert np.array_equal(hold.acc_desired, hold.acc_deformed)
    ref = simulate(cfg)
    for k in hold.arrays:
        assert hold.arrays[k].tobytes() == ref.arrays[k].tobytes(), k
