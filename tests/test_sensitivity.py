"""Sensitivity indices and robustness statistics on synthetic data with known answers
(no kernels, no study file): Sobol indices of the Ishigami function from the study
expansion's own saltelli design against the analytic values and SALib's own design, first-
order indices of a linear function on arbitrary samples, Spearman ρ, Wilson intervals,
and the install message when SALib is absent."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from fptmpc.analysis import robustness, sensitivity
from fptmpc.studies.sampling import Dist, SampleDesign

PI = math.pi
#: the Ishigami function's analytic indices for a = 7, b = 0.1
ISHIGAMI_FIRST = np.array([0.3139, 0.4424, 0.0])
ISHIGAMI_TOTAL = np.array([0.5576, 0.4424, 0.2437])


def ishigami(X: np.ndarray, a: float = 7.0, b: float = 0.1) -> np.ndarray:
    return np.sin(X[:, 0]) + a * np.sin(X[:, 1]) ** 2 + b * X[:, 2] ** 4 * np.sin(X[:, 0])


def design(method: str, n: int, fields: dict[str, Dist], seed: int = 1) -> np.ndarray:
    d = SampleDesign(n=n, method=method, seed=seed, fields=fields)
    cols = d.draws()
    return np.column_stack([cols[k] for k in fields])


U_PI = Dist("uniform", {"low": -PI, "high": PI})
NAMES = ["x1", "x2", "x3"]


@pytest.mark.slow
def test_sobol_indices_of_ishigami_from_the_saltelli_design_match_the_analytic_values():
    X = design("saltelli", 4096, dict.fromkeys(NAMES, U_PI))
    assert X.shape == (4096 * 5, 3)
    res = sensitivity.sensitivity_indices(X, ishigami(X), NAMES, "sobol", saltelli=True)
    np.testing.assert_allclose(res["first_order"], ISHIGAMI_FIRST, atol=0.03)
    np.testing.assert_allclose(res["total_order"], ISHIGAMI_TOTAL, atol=0.03)
    assert np.all(res["first_order_conf"] < 0.1) and res["rows"][0] == X.shape[0]


@pytest.mark.slow
def test_the_saltelli_layout_is_salibs_and_gives_salibs_indices():
    from SALib.analyze import sobol
    from SALib.sample import sobol as sobol_sample

    problem = {"num_vars": 3, "names": NAMES, "bounds": [[-PI, PI]] * 3}
    X = design("saltelli", 1024, dict.fromkeys(NAMES, U_PI))
    blocks = X.reshape(1024, 5, 3)
    A, B = blocks[:, 0], blocks[:, 4]
    for i in range(3):  # AB^(i) is A with column i from B
        expect = A.copy()
        expect[:, i] = B[:, i]
        np.testing.assert_array_equal(blocks[:, 1 + i], expect)
    ours = sensitivity.sobol_indices(ishigami(X), NAMES, seed=3)
    ref = sobol.analyze(problem, ishigami(X), calc_second_order=False, seed=3)
    np.testing.assert_array_equal(ours["first_order"], ref["S1"])
    np.testing.assert_array_equal(ours["total_order"], ref["ST"])
    # and SALib's own design of the same size agrees with ours within tolerance
    Xs = sobol_sample.sample(problem, 1024, calc_second_order=False, seed=3)
    theirs = sobol.analyze(problem, ishigami(Xs), calc_second_order=False, seed=3)
    np.testing.assert_allclose(ours["first_order"], theirs["S1"], atol=0.05)
    np.testing.assert_allclose(ours["total_order"], theirs["ST"], atol=0.05)


@pytest.mark.parametrize("method", ["lhs", "random", "sobol", "halton"])
def test_first_order_indices_of_a_linear_function_on_any_design(method):
    # y = 2 x1 + x2 + 0 x3, x ~ U(0, 1): variance shares 4/5, 1/5, 0
    X = design(method, 1024, dict.fromkeys(NAMES, Dist("uniform", {"low": 0.0, "high": 1.0})))
    y = 2.0 * X[:, 0] + X[:, 1]
    exact = np.array([0.8, 0.2, 0.0])
    rbd = sensitivity.sensitivity_indices(X, y, NAMES, "rbd-fast")
    np.testing.assert_allclose(rbd["first_order"], exact, atol=0.05)
    pawn = sensitivity.sensitivity_indices(X, y, NAMES, "pawn")
    assert pawn["pawn_median"][0] > pawn["pawn_median"][1] > pawn["pawn_median"][2]
    rho = rbd["spearman"]
    assert rho[0] > 0.8 and 0.3 < rho[1] < 0.6 and abs(rho[2]) < 0.1
    assert rbd["spearman_p"][0] < 1e-10


@pytest.mark.slow
def test_delta_indices_of_a_linear_function():
    X = design("lhs", 512, dict.fromkeys(NAMES, Dist("uniform", {"low": 0.0, "high": 1.0})))
    y = 2.0 * X[:, 0] + X[:, 1]
    delta = sensitivity.sensitivity_indices(X, y, NAMES, "delta")
    np.testing.assert_allclose(delta["first_order"], [0.8, 0.2, 0.0], atol=0.06)
    assert delta["delta"][0] > delta["delta"][1] > delta["delta"][2]


def test_spearman_matches_scipy_and_needs_no_salib(monkeypatch):
    from scipy import stats

    rng = np.random.default_rng(5)
    X = rng.random((300, 2))
    y = np.exp(3 * X[:, 0]) - X[:, 1]
    for mod in ("SALib", "SALib.analyze", "SALib.analyze.rbd_fast"):
        monkeypatch.setitem(sys.modules, mod, None)
    res = sensitivity.sensitivity_indices(X, y, ["a", "b"], "spearman")
    for j in range(2):
        assert res["spearman"][j] == stats.spearmanr(X[:, j], y).statistic


@pytest.mark.parametrize("method", ["rbd-fast", "delta", "pawn", "sobol"])
def test_without_salib_the_salib_methods_are_refused_with_the_install_line(monkeypatch,
                                                                            method):
    for mod in ("SALib", "SALib.analyze", f"SALib.analyze.{method.replace('-', '_')}"):
        monkeypatch.setitem(sys.modules, mod, None)
    X = design("saltelli", 8, dict.fromkeys(NAMES, U_PI))
    with pytest.raises(sensitivity.SALibMissing) as info:
        sensitivity.sensitivity_indices(X, ishigami(X), NAMES, method, saltelli=True)
    msg = str(info.value)
    assert "pip install 'fptmpc[sensitivity]'" in msg and "\n" not in msg
    assert msg.startswith(f"--method {method} needs SALib")


def test_sobol_needs_a_saltelli_design_and_drops_incomplete_base_points():
    X = design("lhs", 64, dict.fromkeys(NAMES, U_PI))
    with pytest.raises(ValueError, match='method = "saltelli"'):
        sensitivity.sensitivity_indices(X, ishigami(X), NAMES, "sobol")
    X = design("saltelli", 256, dict.fromkeys(NAMES, U_PI))
    y = ishigami(X)
    y[7] = np.nan  # a diverged row: its whole base point (rows 5..9) is left out
    res = sensitivity.sensitivity_indices(X, y, NAMES, "sobol", saltelli=True)
    assert res["rows"][0] == X.shape[0] - 5


def test_wilson_interval_known_values():
    lo, hi = robustness.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-5)
    lo, hi = robustness.wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.23659, abs=1e-5), pytest.approx(0.76341, abs=1e-5))
    assert robustness.wilson_interval(10, 10)[1] == 1.0
    assert all(math.isnan(v) for v in robustness.wilson_interval(0, 0))


@pytest.mark.slow
def test_robustness_table_counts_fractions_and_quantiles_per_group(tmp_path):
    """A synthetic study file (tests/helpers.py: metric m of row k = 1000 k + j): the ok
    rows give the quantiles, diverged and failed rows the fractions."""
    from helpers import write_synthetic_study

    from fptmpc.analysis import open_study
    from fptmpc.analysis.robustness_figures import plot_ecdf, plot_scatter
    from fptmpc.engine.config import ScenarioConfig, config_replace

    a_values = [-3.0] * 5 + [-0.3] * 5
    configs = [config_replace(ScenarioConfig(T=0.2), {"controller.A": a, "name": f"s{i}"})
               for i, a in enumerate(a_values)]
    statuses = ["ok", "ok", "diverged", "ok", "failed"] + ["ok"] * 5
    path = write_synthetic_study(tmp_path / "syn.h5", configs, [f"s{i}" for i in range(10)],
                                 axes=["controller.A"], statuses=statuses)
    with open_study(path) as study:
        df = robustness.robustness_table(study, by="controller.A",
                                         metrics=["rms_realized_nominal"])
        j = study.metric_names.index("rms_realized_nominal")
        fast, slow = df.loc[-3.0], df.loc[-0.3]
        assert (fast["n"], fast["ok"], fast["diverged"], fast["failed"]) == (5, 3, 1, 1)
        assert fast["diverged_frac"] == 0.2 and fast["not_ok_frac"] == 0.4
        assert (fast["diverged_lo"], fast["diverged_hi"]) == robustness.wilson_interval(1, 5)
        ok_values = np.array([0, 1, 3]) * 1000.0 + j  # rows 2 and 4 left out
        assert fast["rms_realized_nominal:q50"] == np.quantile(ok_values, 0.5)
        assert fast["rms_realized_nominal:q05"] == np.quantile(ok_values, 0.05)
        assert slow["diverged_frac"] == 0.0 and slow["diverged_hi"] < 0.5
        text = robustness.robustness_markdown(df)
        assert text.splitlines()[0].startswith("| controller.A | n | ok | diverged (95 % CI)")
        fig = plot_ecdf(study, "rms_realized_nominal", by="controller.A")
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        assert labels == ["controller.A = -3.0 (2/5 diverged or failed)",
                          "controller.A = -0.3 (0/5 diverged or failed)"]
        with pytest.raises(ValueError, match="no \\[sample\\] table"):
            plot_scatter(study, "rms_realized_nominal")
        with pytest.raises(ValueError, match="--by 'cost.Ax': not a parameter"):
            robustness.robustness_table(study, by="cost.Ax")
        with pytest.raises(ValueError, match="no \\[sample\\] table"):
            sensitivity.sensitivity(study, "rms_realized_nominal")
