"""Figures that do not flatter and honest small outputs (issue 24): diverged and failed
scenarios drawn apart, bounded legends, panels named with units, summary-level figures
that say what their samples are, wrapped failure reasons, a subscriptable
ScenarioResult, the Parquet extra, the README's command list and show's estimates.
Figures are checked from the drawn matplotlib artists."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import paper_configs, write_synthetic_study

from fptmpc.analysis import figures as F
from fptmpc.analysis import tables as T
from fptmpc.analysis.reader import open_study
from fptmpc.engine.config import ScenarioConfig, config_replace
from fptmpc.engine.result import METRIC_NAMES, ScenarioResult

ROOT = Path(__file__).resolve().parents[1]


def _legend_labels(fig) -> list[str]:
    return [t.get_text() for leg in fig.legends for t in leg.get_texts()]


def _zip_study(tmp_path, n: int = 64, statuses=None) -> Path:
    """``n`` scenarios whose controller.A and cost.A_x vary together (a zip): one line per
    A_x value, i.e. ``n`` lines of one point each."""
    base = ScenarioConfig(T=0.2)
    cfgs = [config_replace(base, {"controller.A": -3.0 + 0.04 * i,
                                  "cost.A_x": 0.05 + 0.002 * i}) for i in range(n)]
    return write_synthetic_study(tmp_path / f"zip{n}.h5", cfgs, [f"z-{i:02d}" for i in range(n)],
                                 axes=["controller.A", "cost.A_x"], study_name="zip",
                                 statuses=statuses)


@pytest.mark.slow
def test_diverged_and_failed_scenarios_are_drawn_apart(tmp_path):
    cfgs = paper_configs()
    statuses = ["ok", "diverged", "ok", "failed", "ok", "ok", "diverged", "ok"]
    path = write_synthetic_study(tmp_path / "mixed.h5", cfgs, [f"s{i}" for i in range(8)],
                                 axes=["controller.A", "cost.A_x", "cost.alpha_x"],
                                 statuses=statuses)
    with open_study(path) as st:
        fig, panels = T.plot_metric_grid(st)
        ax = next(a for a in panels if a.get_gid() == "rms_force")
        y = st.metric_column("rms_force")
    j = METRIC_NAMES.index("rms_force")
    # lines use the ok scenarios only: no line point carries a diverged/failed value
    line_y = np.concatenate([ln.get_ydata() for ln in ax.get_lines()]).astype(float)
    for i in (1, 3, 6):
        assert 1000.0 * i + j not in line_y
    # the diverged scenarios are crosses at their metric values, the failed one a triangle
    div = [c for c in ax.collections if c.get_gid() == "diverged"]
    assert len(div) == 1
    assert sorted(div[0].get_offsets()[:, 1]) == [y[1], y[6]]
    assert div[0].get_paths()  # a marker, coloured apart from the lines
    assert [c for c in ax.collections if c.get_gid() == "failed"]
    labels = _legend_labels(fig)
    assert any("2 diverged (metrics up to the divergence)" in lb for lb in labels), labels
    assert any("1 failed" in lb for lb in labels), labels
    assert "up to the divergence" in " ".join(labels)
    assert "2 diverged and 1 failed of 8 scenarios" in fig._suptitle.get_text()


@pytest.mark.slow
def test_legend_of_many_lines_becomes_a_colour_scale(tmp_path):
    path = _zip_study(tmp_path, 64, statuses=["ok"] * 60 + ["diverged"] * 4)
    with open_study(path) as st:
        fig, panels = T.plot_metric_grid(st)
    labels = _legend_labels(fig)
    assert len(labels) <= T.MAX_LEGEND_LINES + 2, labels
    # a colorbar carries the 64 lines' values instead
    cbars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert len(cbars) == 1 and "A_x" in cbars[0].get_ylabel()
    assert len(panels[0].get_lines()) == 64
    # a few lines keep their legend
    few = _zip_study(tmp_path, 6)
    with open_study(few) as st:
        fig, _ = T.plot_metric_grid(st)
    assert len(_legend_labels(fig)) == 6
    assert not [a for a in fig.axes if a.get_label() == "<colorbar>"]


@pytest.mark.slow
def test_panels_have_names_and_units_and_leave_out_timing_and_constants(tmp_path):
    from helpers import write_real_study

    path = write_real_study(tmp_path / "real.h5", "summary", rows=[0, 1, 2])
    with open_study(path) as st:
        fig, panels = T.plot_metric_grid(st)
        gids = [a.get_gid() for a in panels]
        assert "wall_time_s" not in gids
        constant = [m for m in st.metric_names
                    if np.ptp(st.metric_column(m)[np.isfinite(st.metric_column(m))]) == 0]
        assert constant and not set(constant) & set(gids)
        note = fig._suptitle.get_text().replace("\n", " ")
        assert "wall_time_s" in note and all(m in note for m in constant)
        ax = panels[gids.index("rms_realized_nominal")]
        title = ax.get_title().replace("\n", " ")
        assert title == "RMS of realized minus nominal position [m]"
        assert ax.get_ylabel() == "rms_realized_nominal [m]"
        # asked for explicitly, a metric is drawn whatever it is
        _, one = T.plot_metric_grid(st, ["wall_time_s"])
        assert one[0].get_gid() == "wall_time_s" and "[s]" in one[0].get_title()


# ------------------------------------------------------------- summary-level figures
@pytest.fixture(scope="module")
def summary_file(tmp_path_factory):
    from helpers import write_real_study

    return write_real_study(tmp_path_factory.mktemp("summ") / "s.h5", "summary", rows=[0, 2])


def test_summary_trajectories_say_the_samples_are_replan_instants(summary_file):
    with open_study(summary_file) as st:
        scn = st.scenario("port-00000")
        fig, (top, bottom) = F.plot_trajectories(scn)
        diff = bottom.get_lines()[2].get_ydata()  # realized − optimized at the samples
    title = fig._suptitle.get_text().replace("\n", " ")
    assert "sampled every 0.05 s" in title and "re-plan instant" in title, title
    assert "realized − optimized ≈ 0 at each sample" in title
    assert np.nanmax(np.abs(diff[:-1])) < 1e-6  # what the note explains (the last sample
    # is the end of the run, not a re-plan)


@pytest.mark.slow
def test_summary_level_draws_gradient_and_eigenvalue_summaries(summary_file, tmp_path):
    with open_study(summary_file) as st:
        scn = st.scenario("port-00000")
        assert F.missing_kinds(scn) == {}
        figs = F.figure_set(scn)
        g = scn["final_grad_norm"]
        lo, hi = scn["jtj_eigenvalue_min"], scn["jtj_eigenvalue_max"]
        paths = F.save_figure_set(scn, tmp_path, formats=("png",))
    fig, axes = figs["gradient-norm"]
    np.testing.assert_array_equal(axes[0].get_lines()[0].get_ydata(), g)
    assert "summary" in fig._suptitle.get_text() and "full level" in fig._suptitle.get_text()
    fig, (ax,) = figs["jtj-eigenvalues"]
    np.testing.assert_array_equal(ax.get_lines()[0].get_ydata(), lo)
    np.testing.assert_array_equal(ax.get_lines()[1].get_ydata(), hi)
    assert "Smallest and largest JᵀJ eigenvalue per horizon (summary)" in \
        fig._suptitle.get_text()
    assert sorted(p.name for p in paths) == [
        "port-00000_gradient-norm.png", "port-00000_jtj-eigenvalues.png",
        "port-00000_trajectories.png"]


class _Stored(dict):
    """Arrays plus the name/status/reason attributes of a stored scenario."""

    def __init__(self, arrays, **meta):
        super().__init__(arrays)
        self.__dict__.update(meta)


def test_a_long_failure_reason_is_wrapped_not_cut():
    from helpers import synthetic_arrays

    cfg = ScenarioConfig(T=0.2)
    reason = ("plant state not finite at step 1234 (t = 1.234 s): the realized position "
              "left every bound; END-OF-REASON")
    scn = type("Scn", (), {"name": "x", "status": "diverged", "reason": reason,
                           "diverged_step": 5, "__getitem__":
                           lambda self, k: synthetic_arrays(cfg, 0)[k]})()
    fig, _ = F.plot_trajectories(scn)
    text = fig._suptitle.get_text()
    assert "END-OF-REASON" in text.replace("\n", " ")
    lines = text.split("\n")
    assert len(lines) >= 3 and max(len(line) for line in lines) < 100  # 8-inch figure


# ------------------------------------------------------------------ small outputs
def test_scenario_result_is_subscriptable():
    res = ScenarioResult("ok", "", -1, {"x_realized": np.arange(3.0), "t": np.zeros(3)},
                         {"rms_force": 2.5})
    assert res["x_realized"] is res.arrays["x_realized"] and res["rms_force"] == 2.5
    assert res.keys() == ["x_realized", "t", "rms_force"]
    assert "t" in res and "rms_force" in res and "nope" not in res
    with pytest.raises(KeyError, match="known keys: x_realized, t, rms_force"):
        res["x_realised"]


def test_parquet_needs_the_extra_and_says_so(tmp_path, monkeypatch, syn_study):
    import tomllib

    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert any(d.startswith("pyarrow") for d in extras["parquet"])
    from fptmpc.analysis.reader import read_parquet

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if not installed
    with open_study(syn_study) as st, pytest.raises(ImportError, match=r"fptmpc\[parquet\]"):
        st.to_parquet(tmp_path / "t.parquet")
    with pytest.raises(ImportError, match=r"pip install 'fptmpc\[parquet\]'"):
        read_parquet(tmp_path / "t.parquet")


@pytest.fixture(scope="module")
def syn_study(tmp_path_factory):
    from helpers import write_synthetic_paper_study

    return write_synthetic_paper_study(tmp_path_factory.mktemp("syn") / "paper.h5")


def test_readme_command_list_is_generated_from_the_parser():
    from fptmpc.cli.usage import command_list, readme_block

    block = readme_block((ROOT / "README.md").read_text())
    assert block == command_list(), "run `python -m fptmpc.cli.usage --write README.md`"
    for flag in ("--batch-size K", "--connect-timeout S", "--formats FORMATS", "--dpi DPI",
                 "--calibrate"):
        assert flag in block


def test_show_prints_the_compile_estimate_and_the_overheads(capsys):
    from fptmpc.cli import main

    assert main(["show", str(ROOT / "benchmarks" / "study200.toml")]) == 0
    text = capsys.readouterr().out
    assert "plus the kernel compile at start" not in text  # the old sentence without a number
    assert "kernel compile ~" in text and "benchmarks/bench_show.py" in text
    assert "of start-up and per-scenario overhead" in text
