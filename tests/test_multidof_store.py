"""Studies of d > 1 plants at the summary and full store levels (issue 20, part 5): the
``coord``/``input`` dimensions labelled by the plant's names, per-coordinate metrics as
(scenario, coord) variables read as ``m[q1]`` columns, check/status/resume, xarray."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.config import config_replace
from fptmpc.engine.result import metric_names, result_shapes
from fptmpc.store.format import reduce_result, row_variables
from fptmpc.store.inputs import StoreOptions

#: each process compiles the d > 1 kernels (not cached on disk): slow
pytestmark = pytest.mark.slow

ARM_STUDY = """
[study]
name = "arm"
[base]
T = 0.2
solver.method = "newton"
nominal.amplitude = [0.3, 0.2]
cost.A_u = [50.0, 20.0]
[base.exact]
kind = "arm2"
[base.approximate]
kind = "arm2"
params = { m1 = 1.2, m2 = 1.2 }
[base.generator]
kind = "arm2"
[grid]
"controller.A" = [-0.3, -1.0]
"""

COORDS, INPUTS = ("q1", "q2"), ("tau1", "tau2")


def _arm_cfg(A: float = -0.3) -> engine.ScenarioConfig:
    ch = {f"{r}.kind": "arm2" for r in ("exact", "approximate", "generator")}
    ch.update({"T": 0.2, "solver.method": "newton", "nominal.amplitude": [0.3, 0.2],
               "cost.A_u": [50.0, 20.0], "approximate.params.m1": 1.2,
               "approximate.params.m2": 1.2, "controller.A": A})
    return config_replace(engine.ScenarioConfig(), ch)


def _run(tmp_path, level: str):
    from fptmpc.cli import main

    study = tmp_path / "arm.toml"
    study.write_text(ARM_STUDY)
    out = tmp_path / f"arm-{level}.h5"
    assert main(["run", str(study), "--serial", "-o", str(out), "--store", level]) == 0
    return out


@pytest.mark.parametrize("level", ["summary", "full"])
def test_a_d2_study_is_stored_with_coord_and_input_dimensions(tmp_path, level):
    from fptmpc.analysis.reader import open_study
    from fptmpc.store.read import check_study, read_status

    out = _run(tmp_path, level)
    ref = engine.run_scenario(_arm_cfg(-0.3))
    with h5py.File(out, "r") as f:
        g = f["arrays/g0"]
        assert [v.decode() if isinstance(v, bytes) else v for v in g["coord"][:]] == \
            list(COORDS)
        assert [v.decode() if isinstance(v, bytes) else v for v in g["input"][:]] == \
            list(INPUTS)
        assert [g["x_realized"].dims[i].label for i in range(3)] == \
            ["scenario", "time", "coord"]
        assert [g["force"].dims[i].label for i in range(3)] == ["scenario", "step", "input"]
        m = f["scenarios/metrics"]
        assert m["rms_realized_nominal_per_coord"].shape == (2, 2)
        assert m["rms_force_per_input"].shape == (2, 2)
        assert not any("[" in k for k in m)  # no bracketed variable names
    assert check_study(out).ok
    assert read_status(out).counts["ok"] == 2
    with open_study(out) as st:
        assert st.coords == list(COORDS)
        df = st.to_dataframe()
        for name in metric_names(COORDS, INPUTS):
            col = name if name != "wall_time_s" else "metrics.wall_time_s"
            assert col in df.columns, name
            if name != "wall_time_s":
                assert df[col].iloc[0] == pytest.approx(ref.metrics[name], rel=1e-12,
                                                        nan_ok=True), name
        assert df.attrs["units"]["rms_realized_nominal[q1]"] == "rad"
        assert df.attrs["units"]["rms_force[tau2]"] == "N m"
        scn = st[0]
        k = int(st.file["arrays/g0"].attrs["k"])
        assert (k > 1) == (level == "summary")
        assert scn["x_realized"].shape[-1] == 2 and scn["force"].shape[-1] == 2
        np.testing.assert_allclose(scn["x_realized"], ref.x_realized[::k], rtol=0, atol=0)
        if level == "full":
            assert scn["x_plan"].shape == result_shapes(_arm_cfg())["x_plan"]
            assert scn["u_plan"].shape[-1] == 2
        ds = st.to_xarray(group=0)
        assert list(ds["coord"].values) == list(COORDS)
        assert list(ds["input"].values) == list(INPUTS)
        assert ds["x_realized"].dims == ("scenario", "time", "coord")
        sel = ds["x_realized"].sel(coord="q2").isel(scenario=0).values
        np.testing.assert_array_equal(sel, ref.x_realized[::k, 1])
        assert list(ds["coord_units"].values) == ["rad", "rad"]
        table = st.to_xarray()
        assert "rms_realized_nominal[q1]" in table


def test_reduce_result_keeps_the_trailing_axis():
    cfg = _arm_cfg()
    res = engine.run_scenario(cfg)
    red = reduce_result(res, cfg, StoreOptions(level="summary"))
    k = red.stored_as[1]
    assert red.arrays["x_realized"].shape == (res.x_realized[::k].shape)
    assert red.arrays["force"].shape[-1] == 2
    specs = {v.name: v for v in row_variables("summary", d=2)}
    assert specs["x_realized"].dims == ("time", "coord")
    assert specs["final_grad_norm"].dims == ("horizon",)
    # d = 1: the layout of a one-coordinate file has no coord dimension
    assert all("coord" not in v.dims and "input" not in v.dims
               for lev in ("summary", "full") for v in row_variables(lev, False, True))


@pytest.mark.parametrize("level", ["summary", "full"])
def test_per_scenario_figures_draw_a_d2_file_per_coordinate(tmp_path, level):
    """``fptmpc figures --all`` on an arm file: one row of panels per coordinate in the
    trajectory figure, labelled by the file's coord names and units, the plotted data the
    stored data; the solver figures as for d = 1."""
    import matplotlib.image as mpimg

    from fptmpc.analysis import figures as F
    from fptmpc.analysis.reader import open_study
    from fptmpc.cli import main

    out = _run(tmp_path, level)
    figs = tmp_path / "figs"
    assert main(["figures", str(out), "-o", str(figs), "--all", "--formats", "png"]) == 0
    names = sorted(p.name for p in figs.iterdir())
    assert names == sorted(f"arm-0000{i}_{k}.png" for i in (0, 1) for k in F.FIGURE_KINDS)
    for p in figs.iterdir():
        img = mpimg.imread(p)[..., :3].mean(axis=2)
        assert img.var() > 1e-3, p
    with open_study(out) as st:
        scn = st.scenario("arm-00000")
        assert scn.coords == list(COORDS) and scn.coord_units == ["rad", "rad"]
        fig, axes = F.plot_trajectories(scn)
        assert axes.shape == (2, 2)
        assert [ax.get_ylabel() for ax in axes[:, 0]] == ["q1 [rad]", "q2 [rad]"]
        for c in range(2):
            np.testing.assert_array_equal(axes[c, 0].get_lines()[2].get_ydata(),
                                          scn["x_realized"][:, c])
        kinds = F.figure_set(scn)
        assert set(kinds) == set(F.FIGURE_KINDS)


@pytest.mark.subprocess
def test_a_killed_d2_run_resumes_without_losing_finished_rows(tmp_path):
    """Kill ``fptmpc run --store summary`` (400 scenarios) mid-run (SIGKILL), resume it:
    every row finished before the kill keeps its stored values, the rest are computed."""
    from fptmpc.analysis.reader import open_study
    from fptmpc.store.read import check_study, read_status

    study = tmp_path / "arm.toml"
    grid = ('"controller.A" = [' + ", ".join(f"{-0.1 * (i + 1):.1f}" for i in range(20))
            + ']\n"cost.B_x" = [' + ", ".join(f"{1.0 + i:.1f}" for i in range(20)) + "]")
    study.write_text(ARM_STUDY.replace('"controller.A" = [-0.3, -1.0]', grid)
                     .replace("T = 0.2", "T = 1.0"))
    out = tmp_path / "arm.h5"
    cmd = [sys.executable, "-m", "fptmpc.cli", "run", str(study), "--serial", "-o", str(out),
           "--store", "summary"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=dict(os.environ))
    try:
        deadline = time.monotonic() + 600
        done = 0
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if out.exists():
                try:
                    done = read_status(out).counts.get("ok", 0)
                except Exception:  # the file being created
                    done = 0
                if done >= 2:
                    break
        assert proc.poll() is None, "the run finished before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with open_study(out) as st:
        status = list(st.column("status"))
        finished = [i for i, s in enumerate(status) if s == "ok"]
        assert 2 <= len(finished) < len(status)
        before = {i: (st[i]["x_realized"].copy(), st.column("rms_realized_nominal[q2]")[i])
                  for i in finished}
    assert check_study(out).ok
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr
    with open_study(out) as st:
        assert list(st.column("status")) == ["ok"] * len(status)
        for i, (x, rms) in before.items():
            np.testing.assert_array_equal(st[i]["x_realized"], x)
            assert st.column("rms_realized_nominal[q2]")[i] == rms


@pytest.mark.cluster
@pytest.mark.subprocess
def test_the_arm_study_runs_through_the_cli_on_two_workers(tmp_path):
    """``fptmpc run arm.toml --workers 2`` (a local Dask cluster of two worker processes):
    every scenario ok, the rows equal the serial run's, and xarray reads the file with
    ``coord`` labels."""
    from fptmpc.analysis.reader import open_study

    study = tmp_path / "arm.toml"
    study.write_text(ARM_STUDY)
    out = tmp_path / "arm2w.h5"
    cmd = [sys.executable, "-m", "fptmpc.cli", "run", str(study), "--workers", "2", "-o",
           str(out), "--store", "summary"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=1200,
                         env=dict(os.environ))
    assert res.returncode == 0, res.stderr[-2000:]
    ref = _run(tmp_path, "summary")
    with open_study(out) as st, open_study(ref) as sr:
        assert list(st.column("status")) == ["ok", "ok"]
        for name in ("arm-00000", "arm-00001"):
            np.testing.assert_array_equal(st.scenario(name)["x_realized"],
                                          sr.scenario(name)["x_realized"])
        ds = st.to_xarray(group=0)
        assert list(ds["coord"].values) == list(COORDS)
        assert ds["x_realized"].sel(coord="q1").dims == ("scenario", "time")
