"""The solver study's figures are drawn from the stored data (read back from the artists)."""

import math

import numpy as np
import pytest

from fptmpc.analysis import solver_figures as sf
from fptmpc.analysis.reader import open_study
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.status import solved as horizons_solved
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study

STUDY = """
[study]
name = "solvers-small"
[store]
level = "full"
[base]
T = 0.3
controller.phi_gain = 3.0
eigenvalues = false
[grid]
"cost.B_x" = [1.0, 100.0]
"cost.alpha_x" = [6.0, 2.0]
[[scenario]]
name = "fpt-100"
[[scenario]]
name = "fpt-newton"
solver.method = "fpt-newton"
solver.tol = 1e-10
[[scenario]]
name = "newton"
solver.method = "newton"
[[scenario]]
name = "ipopt"
solver.method = "ipopt"
[[scenario]]
name = "fpt-100-cert"
solver.certificate = true
[[scenario]]
name = "fpt-newton-cert"
solver.method = "fpt-newton"
solver.tol = 1e-10
solver.certificate = true
"""
PLAIN = ["fpt-100", "fpt-newton", "newton", "ipopt"]


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    """A real study file: the engine's results written by the store."""
    path = tmp_path_factory.mktemp("solvers") / "solvers-small.h5"
    study = parse_study(STUDY, source="solvers-small.toml")
    scenarios = study.expand()
    with StudyStore.open(path, study, scenarios) as store:
        store.write([(s.index, run_scenario(s.config), 0.0) for s in scenarios])
    return path


@pytest.mark.slow
def test_rows_are_the_stored_metrics(study_file):
    with open_study(study_file) as study:
        rows = sf.solver_rows(study)
        assert len(rows) == 24
        assert sf.method_order(rows) == PLAIN + ["fpt-100-cert", "fpt-newton-cert"]
        # the certificate changes no iterate: certified runs track exactly like the others
        for r in rows:
            if r.certificate:
                twin = next(q for q in rows if q.method == r.method.removesuffix("-cert")
                            and q.B_x == r.B_x and q.scenario == r.scenario)
                assert twin.rms_realized_nominal == r.rms_realized_nominal
        for r in rows:
            scn = study.at(r.index)
            assert r.rms_realized_nominal == scn.metrics["rms_realized_nominal"]
            solved = int(np.sum(horizons_solved(scn["solver_status"])))
            assert r.time_per_horizon == scn.metrics["wall_time_s"] / solved
            assert r.B_x == scn.params["cost.B_x"]


@pytest.mark.slow
def test_tracking_figure_plots_the_stored_points(study_file):
    with open_study(study_file) as study:
        rows = sf.solver_rows(study)
        fig, axes = sf.plot_tracking_vs_gradient(rows)
        assert [ax.get_title() for ax in axes] == ["B_x = 1", "B_x = 100"]
        drawn = 0
        for ax in axes:
            assert [c.get_gid().split("|")[0] for c in ax.collections] == PLAIN
            for coll in ax.collections:
                method, B = coll.get_gid().split("|")
                want = [(r.final_grad_norm_median, r.rms_realized_nominal) for r in rows
                        if r.method == method and r.B_x == float(B) and r.status == "ok"
                        and not r.certificate]
                np.testing.assert_array_equal(np.asarray(coll.get_offsets()),
                                              np.array(want).reshape(-1, 2))
                drawn += len(want)
        assert drawn == sum(r.status == "ok" and not r.certificate for r in rows) > 0


@pytest.mark.slow
def test_time_figure_plots_time_per_horizon_and_medians(study_file):
    with open_study(study_file) as study:
        rows = sf.solver_rows(study)
        fig, (ax,) = sf.plot_time_per_horizon(rows)
        for coll in ax.collections:
            gid = coll.get_gid()
            if gid.startswith("median|"):
                method = gid.split("|")[1]
                want = np.median([r.time_per_horizon for r in rows if r.method == method]) * 1e6
                seg = coll.get_segments()[0]
                assert seg[0, 1] == pytest.approx(want, rel=1e-12)
            else:
                method, _, status = gid.partition("|")
                want = sorted(r.time_per_horizon * 1e6 for r in rows if r.method == method
                              and r.status != "failed" and not r.certificate
                              and (r.status == "diverged") == (status == "diverged"))
                got = sorted(np.asarray(coll.get_offsets())[:, 1])
                np.testing.assert_allclose(got, want, rtol=1e-12)
        assert [t.get_text() for t in ax.get_xticklabels()] == PLAIN


@pytest.mark.slow
def test_contraction_figure_plots_every_certified_horizon(study_file):
    with open_study(study_file) as study:
        rows = sf.solver_rows(study)
        fig, axes = sf.plot_contraction(study, rows)
        colls = [c for ax in axes for c in ax.collections]
        assert [c.get_gid() for c in colls] == ["fpt-100-cert", "fpt-newton-cert"]
        for coll in colls:
            pred, obs = [], []
            for r in rows:
                if r.method == coll.get_gid():
                    scn = study.at(r.index)
                    pred.extend(scn["contraction_predicted"])
                    obs.extend(scn["contraction_observed"])
            pred, obs = np.array(pred), np.array(obs)
            assert np.all(np.isfinite(pred))
            want = np.column_stack((np.maximum(1 - pred, 1e-16), np.maximum(1 - obs, 1e-16)))
            np.testing.assert_array_equal(np.asarray(coll.get_offsets()), want)


@pytest.mark.slow
def test_summary_table_and_saved_files(study_file, tmp_path):
    with open_study(study_file) as study:
        rows = sf.solver_rows(study)
    table = sf.summary_table(rows)
    lines = table.strip().splitlines()
    assert len(lines) == 2 + 8  # 4 methods × 2 weights
    ok = [r for r in rows if r.method == "newton" and r.B_x == 100.0 and r.status == "ok"]
    line = next(x for x in lines if x.startswith("| newton | 100 |"))
    if ok:
        assert f"{np.median([r.rms_realized_nominal for r in ok]):.4g}" in line
    written = sf.save_solver_figures(study_file, tmp_path)
    assert [p.name for p in written] == ["solvers_tracking_vs_gradient.png",
                                         "solvers_time_per_horizon.png",
                                         "solvers_contraction.png", "solvers_summary.md"]
    assert all(p.stat().st_size > 1000 for p in written[:3])
    assert not math.isnan(rows[0].wall_time_s)


def test_time_figure_draws_diverged_scenarios_apart():
    def row(i, method, status):
        return sf.SolverRow(index=i, method=method, solver_method=method, B_x=1.0,
                            scenario="fast-loose-sharp", status=status,
                            rms_realized_nominal=0.01, final_grad_norm_median=0.5,
                            wall_time_s=0.1 * (i + 1), horizons=10,
                            time_per_horizon=0.01 * (i + 1), converged=1.0,
                            median_iterations=5.0)

    rows = [row(0, "newton", "ok"), row(1, "newton", "diverged"), row(2, "newton", "ok"),
            row(3, "fpt-100", "diverged")]
    fig, (ax,) = sf.plot_time_per_horizon(rows)
    by_gid = {c.get_gid(): np.asarray(c.get_offsets())[:, 1] for c in ax.collections}
    np.testing.assert_allclose(sorted(by_gid["newton"]), [1e4, 3e4])
    np.testing.assert_allclose(by_gid["newton|diverged"], [2e4])
    np.testing.assert_allclose(by_gid["fpt-100|diverged"], [4e4])
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["diverged (time per horizon up to the divergence)"]
