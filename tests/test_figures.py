"""analysis.figures / tables / cli: plotted data equals stored data (read back
from the matplotlib artists), the whole paper set is written and not blank,
summaries match the file, and the CLI works — on synthetic files and on a real
file written by fptmpc.store from real short runs."""

from __future__ import annotations

import argparse
import csv
import json
import warnings
from pathlib import Path

import h5py
import matplotlib.image as mpimg
import numpy as np
import pytest
from helpers import (
    PAPER,
    PAPER_AXES,
    paper_configs,
    synthetic_arrays,
    write_real_paper_study,
    write_synthetic_paper_study,
    write_synthetic_study,
)

from fptmpc.analysis import figures as F
from fptmpc.analysis.reader import open_study
from fptmpc.analysis.tables import plot_metric_grid, summary_markdown, write_summary
from fptmpc.cli import main
from fptmpc.cli.analysis import add_analysis_parsers, write_figures, write_paper_outputs
from fptmpc.engine.result import METRIC_NAMES
from fptmpc.store.read import text


@pytest.fixture(scope="module")
def syn(tmp_path_factory):
    return write_synthetic_paper_study(tmp_path_factory.mktemp("syn") / "paper.h5")


def expected_figure_names() -> list[str]:
    out = []
    for i, name in enumerate(PAPER):
        for j, kind in enumerate(("trajectories", "gradient-norm", "jtj-eigenvalues")):
            out.append(f"fig{2 + 3 * i + j:02d}_{name}_{kind}")
    return out


def assert_not_blank(png: Path) -> None:
    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300, png
    gray = img[..., :3].mean(axis=2)
    assert gray.var() > 1e-3, f"{png}: blank (pixel variance {gray.var():.2e})"
    assert (gray < 0.5).mean() > 0.005, f"{png}: almost no dark pixels"


def stored(h5: Path, name: str, array: str) -> np.ndarray:
    """Read one array straight from the file with h5py (independent of analysis.reader):
    per-row arrays at the scenario's row; in schema 2, ``t`` is the group's ``time``
    coordinate and ``t_horizon`` (and a shared ``x_nominal``) group variables."""
    with h5py.File(h5, "r") as f:
        i = list(text(f["scenarios/name"])).index(name)
        g, r = int(f["scenarios/group"][i]), int(f["scenarios/row"][i])
        grp = f[f"arrays/g{g}"]
        if f.attrs["schema_version"] >= 2 and array == "t":
            return grp["time"][:]
        ds = grp[array]
        per_row = f.attrs["schema_version"] == 1 or ds.dims[0].label == "scenario"
        return ds[r] if per_row else ds[:]


def check_artists_equal_stored(scn, h5: Path) -> None:
    """Every plotted value of the three figures equals the file's data."""
    name = scn.name
    t, xn, xo, xr = (stored(h5, name, k) for k in ("t", "x_nominal", "x_optimized",
                                                    "x_realized"))
    fig, (top, bottom) = F.plot_trajectories(scn)
    lines = top.get_lines()
    assert len(lines) == 3
    for line, want in zip(lines, (xn, xo, xr), strict=True):
        np.testing.assert_array_equal(line.get_xdata(), t)
        np.testing.assert_array_equal(line.get_ydata(), want)
    diffs = [ln for ln in bottom.get_lines() if len(ln.get_xdata()) == len(t)]
    for line, want in zip(diffs, (xn - xo, xn - xr, xr - xo), strict=True):
        np.testing.assert_array_equal(line.get_ydata(), want)
    assert top.get_ylabel() == "position x [m]" and bottom.get_xlabel() == "time t [s]"
    assert bottom.get_ylabel() == "difference [m]"

    g = stored(h5, name, "grad_norm")
    th = stored(h5, name, "t_horizon")
    fig, (left, right) = F.plot_gradient_norm(scn)
    (coll,) = left.collections
    segs = coll.get_segments()
    rows = [h for h in range(g.shape[0]) if np.isfinite(g[h]).any()]
    assert len(segs) == len(rows)
    for seg, h in zip(segs, rows, strict=True):
        ok = np.isfinite(g[h]) & (g[h] > 0)
        np.testing.assert_array_equal(seg[:, 0], np.flatnonzero(ok))
        np.testing.assert_array_equal(seg[:, 1], g[h, ok])
    np.testing.assert_array_equal(coll.get_array(), th[rows])
    (median,) = left.get_lines()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        np.testing.assert_allclose(median.get_ydata(), np.nanmedian(g, axis=0), rtol=1e-15)
    (final,) = right.get_lines()
    np.testing.assert_array_equal(final.get_xdata(), th)
    last = [g[h][np.isfinite(g[h])][-1] if np.isfinite(g[h]).any() else np.nan
            for h in range(g.shape[0])]
    np.testing.assert_array_equal(final.get_ydata(), last)
    assert left.get_yscale() == "log" and right.get_yscale() == "log"
    assert "[s]" in fig.axes[-1].get_ylabel()  # the colorbar: horizon start time [s]

    ev = stored(h5, name, "jtj_eigenvalues")
    fig, (ax,) = F.plot_jtj_eigenvalues(scn)
    lines = ax.get_lines()
    assert len(lines) == ev.shape[1]
    for j, line in enumerate(lines):
        np.testing.assert_array_equal(line.get_xdata(), th)
        np.testing.assert_array_equal(line.get_ydata(), ev[:, j])
    assert ax.get_yscale() == "log" and ax.get_xlabel() == "horizon start time t [s]"


# ---------------------------------------------------------------------------- synthetic
def test_plotted_data_equals_stored_data(syn):
    with open_study(syn) as st:
        for name in ("fast-loose-sharp", "slow-strict-soft"):
            check_artists_equal_stored(st.scenario(name), syn)
        # the NaN-padded horizon 1 of the synthetic data: its final norm is the
        # last finite iterate, K//2 − 1
        scn = st.scenario("fast-loose-soft")
        g = synthetic_arrays(paper_configs()[1], 1)["grad_norm"]
        _, (_, right) = F.plot_gradient_norm(scn)
        assert right.get_lines()[0].get_ydata()[1] == g[1, g.shape[1] // 2 - 1]


def test_plain_arrays_work_like_scenarios(syn):
    with open_study(syn) as st:
        scn = st.scenario("fast-strict-sharp")
        arrays = {k: scn[k] for k in scn.keys()}
    fig, axes = F.plot_jtj_eigenvalues(arrays, title="my title")
    assert fig.get_suptitle() == "my title"
    np.testing.assert_array_equal(axes[0].get_lines()[3].get_ydata(),
                                  arrays["jtj_eigenvalues"][:, 3])
    with pytest.raises(ValueError, match="lacks the array 'grad_norm'"):
        F.plot_gradient_norm({"t_horizon": np.zeros(3)})


def test_captions_numbering_and_typo_fixes():
    assert F.PAPER_SCENARIOS == PAPER
    from fptmpc.engine.presets import PAPER_SCENARIOS

    assert F.PAPER_SCENARIOS == PAPER_SCENARIOS
    numbers = [F.paper_figure_number(n, k) for n in PAPER for k in F.FIGURE_KINDS]
    assert numbers == list(range(2, 26))
    c4 = F.paper_caption("fast-loose-sharp", "jtj-eigenvalues")
    assert c4 == "Fig. 4. The Real Part of the JᵀJ Eigenvalues for fast, loose, and sharp tracking"
    c9 = F.paper_caption("fast-strict-sharp", "gradient-norm")
    assert c9 == "Fig. 9. The Norm of the Gradient: Iterations=100 for fast, strict, and sharp " \
                 "tracking"
    assert "JᵀJ" in F.paper_caption("fast-strict-sharp", "jtj-eigenvalues")  # Fig. 10
    assert F.paper_caption("slow-strict-soft", "gradient-norm").startswith("Fig. 24.")
    for kind in ("gradient-norm", "jtj-eigenvalues"):  # Figs. 24, 25: soft, not sharp
        assert F.paper_caption("slow-strict-soft", kind).endswith("slow, strict, and soft tracking")
    assert F.paper_caption("slow-loose-soft", "gradient-norm").startswith("Fig. 18. The Norm")
    assert F.paper_caption("slow-loose-sharp", "jtj-eigenvalues").startswith("Fig. 16. The Real")
    assert F.figure_filename("fast-loose-sharp", "trajectories") == \
        "fig02_fast-loose-sharp_trajectories.png"
    with pytest.raises(ValueError, match="not a paper scenario"):
        F.paper_figure_number("fast-loose", "trajectories")


def test_missing_or_pending_paper_scenarios_are_named(tmp_path):
    cfgs = paper_configs()
    partial = write_synthetic_study(tmp_path / "partial.h5", cfgs[:6], list(PAPER[:6]),
                                    axes=PAPER_AXES, study_name="paper")
    with pytest.raises(ValueError, match="missing scenario.*slow-strict-sharp, slow-strict-soft"):
        write_paper_outputs(partial, tmp_path / "o1")
    statuses = ["ok"] * 7 + ["pending"]
    pend = write_synthetic_paper_study(tmp_path / "pend.h5", statuses=statuses)
    with pytest.raises(ValueError, match="slow-strict-soft not finished"):
        write_paper_outputs(pend, tmp_path / "o2")


@pytest.mark.slow
def test_non_paper_study_gets_per_scenario_sets(tmp_path):
    cfgs = paper_configs()[:3]
    path = write_synthetic_study(tmp_path / "grid.h5", cfgs, ["grid-00000", "grid-00001",
                                                              "grid-00002"],
                                 axes=PAPER_AXES, study_name="grid",
                                 statuses=["ok", "diverged", "pending"])
    paths = write_figures(path, tmp_path / "figs", formats=("png",), all_scenarios=True)
    assert sorted(p.name for p in paths) == sorted(
        f"grid-0000{i}_{k}.png" for i in (0, 1) for k in F.FIGURE_KINDS)
    for p in paths:
        assert_not_blank(p)
    with open_study(path) as st:
        fig, _ = F.plot_trajectories(st.scenario("grid-00001"))
        assert "status: diverged" in fig.get_suptitle()
        assert fig.get_suptitle().startswith("grid-00001")
    with pytest.raises(ValueError, match="no scenario named nope"):
        write_figures(path, tmp_path / "f2", scenarios=["nope"])


@pytest.mark.slow
def test_summary_table_and_small_multiples(syn, tmp_path):
    paths = write_summary(open_study(syn), tmp_path)
    rows = list(csv.DictReader((tmp_path / "summary.csv").open()))
    assert [r["name"] for r in rows] == list(PAPER)
    header = list(rows[0])
    assert header[:5] == ["name", "status", *PAPER_AXES]
    for i, r in enumerate(rows):
        assert float(r["rms_force"]) == 1000.0 * i + METRIC_NAMES.index("rms_force")
        assert float(r["metrics/wall_time_s"]) == 1000.0 * i + METRIC_NAMES.index("wall_time_s")
        assert float(r["wall_time_s"]) == 0.5 * i  # the table column, not the metric
        assert float(r["cost.A_x"]) == paper_configs()[i].cost.A_x
        assert r["solver.method"] == "fpt" and r["N"] == "6"
    md = (tmp_path / "summary.md").read_text()
    assert "| slow-strict-soft | ok | -0.3 | 0.05 | 2 | 7000 |" in md
    assert "8 scenarios: 8 ok" in md and "`solver.method` = fpt" in md
    assert (tmp_path / "summary_metrics.png") in paths
    assert_not_blank(tmp_path / "summary_metrics.png")

    with open_study(syn) as st:
        fig, axes = plot_metric_grid(st)
        # every metric but the timing wall_time_s (none is constant here)
        assert [a.get_gid() for a in axes] == [m for m in METRIC_NAMES if m != "wall_time_s"]
        ax = axes[METRIC_NAMES.index("rms_force")]
        assert ax.get_title() == "RMS of the applied force [N]"
        j = METRIC_NAMES.index("rms_force")
        # x = controller.A (sorted: -3, -0.3); one line per (A_x, alpha_x) combination
        got = {ln.get_label(): list(ln.get_ydata()) for ln in ax.get_lines()}
        for k in range(4):
            cfg = paper_configs()[k]
            label = f"A_x = {cfg.cost.A_x:.4g}, alpha_x = {cfg.cost.alpha_x:.4g}"
            assert got[label] == [1000.0 * k + j, 1000.0 * (k + 4) + j]
        fig, axes = plot_metric_grid(st, ["rms_force"], x_axis="cost.A_x", max_lines=1,
                                     line_axis="controller.A")
        got = {ln.get_label(): list(ln.get_ydata()) for ln in axes[0].get_lines()}
        # aggregated: median over the remaining axis (alpha_x) per (A, A_x)
        assert got["A = -3"] == [np.median([2000.0 + j, 3000.0 + j]),
                                            np.median([0.0 + j, 1000.0 + j])]
        with pytest.raises(ValueError, match="x_axis='nope'"):
            plot_metric_grid(st, x_axis="nope")
        assert summary_markdown(st).count("\n| ") == 9  # header + 8 rows


@pytest.mark.slow
def test_cli_figures_and_summary(syn, tmp_path, capsys):
    parser = argparse.ArgumentParser(prog="fptmpc")
    add_analysis_parsers(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["figures", str(syn), "-o", str(tmp_path / "f"), "--formats", "png",
                              "--dpi", "50", "--scenario", "fast-loose-soft",
                              "--scenario", "slow-strict-soft"])
    assert args.func(args) == 0
    assert sorted(p.stem for p in (tmp_path / "f").glob("*")) == [
        n for n in expected_figure_names() if "fast-loose-soft" in n or "slow-strict-soft" in n]
    assert main(["summary", str(syn)]) == 0
    out = capsys.readouterr().out
    assert "| fast-loose-sharp | ok |" in out
    assert main(["summary", str(syn), "-o", str(tmp_path / "s"), "--formats", "png"]) == 0
    assert (tmp_path / "s" / "summary.csv").exists()
    assert main(["figures", str(tmp_path / "nope.h5"), "-o", str(tmp_path)]) == 2
    assert "no such study file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["figures", str(syn)])  # -o is required


# ---------------------------------------------------------------------------- real file
@pytest.fixture(scope="module")
def real(tmp_path_factory):
    return write_real_paper_study(tmp_path_factory.mktemp("real") / "paper.h5")


@pytest.mark.slow
def test_real_file_figures_and_summary(real, tmp_path):
    with open_study(real) as st:
        assert st.names == list(PAPER)
        assert set(PAPER_AXES) <= set(st.axes)
        assert [p for p in st.varying_params() if p != "name"] == [
            a for a in st.axes if a in PAPER_AXES]
        statuses = [s.status for s in st]
        assert set(statuses) <= {"ok", "diverged"}, statuses
        for name in ("fast-loose-sharp", "slow-strict-soft"):
            scn = st.scenario(name)
            assert scn.params["T"] == 0.5
            assert scn["t"].shape == (501,) and scn["grad_norm"].shape[1] == 101
            check_artists_equal_stored(scn, real)
        cfg = json.loads(text(st.file["scenarios/config_json"], 3))
        assert st.at(3).config == cfg
    paths = write_paper_outputs(real, tmp_path / "out")
    names = sorted(p.name for p in paths)
    want = sorted([f"{n}.{e}" for n in expected_figure_names() for e in ("png", "pdf")]
                  + ["summary.csv", "summary.md", "summary_metrics.png", "summary_metrics.pdf"])
    assert names == want
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == want
    for p in paths:
        assert p.exists() and p.stat().st_size > 1000, p
        if p.suffix == ".png":
            assert_not_blank(p)
        if p.suffix == ".pdf":
            assert p.read_bytes()[:5] == b"%PDF-"
    with open_study(real) as st:  # the captions are the titles
        figs = F.figure_set(st.scenario("slow-strict-soft"))
    assert figs["gradient-norm"][0].get_suptitle() == (
        "Fig. 24. The Norm of the Gradient: Iterations=100 for slow, strict, and soft tracking")
    rows = list(csv.DictReader((tmp_path / "out" / "summary.csv").open()))
    with h5py.File(real, "r") as f:
        want = f["scenarios/metrics/rms_realized_nominal"][:]
    np.testing.assert_array_equal([float(r["rms_realized_nominal"]) for r in rows], want)


@pytest.mark.slow
def test_non_paper_study_draws_the_study_figure_unless_asked(tmp_path, capsys):
    cfgs = paper_configs()[:3]
    path = write_synthetic_study(tmp_path / "grid.h5", cfgs, ["g-0", "g-1", "g-2"],
                                 axes=PAPER_AXES, study_name="grid")
    assert main(["figures", str(path), "-o", str(tmp_path / "f"), "--formats", "png"]) == 0
    out = capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == ["summary_metrics.png"]
    assert "--scenario NAME" in out and "--all" in out
    assert_not_blank(tmp_path / "f" / "summary_metrics.png")


@pytest.mark.slow
def test_figures_say_which_store_level_they_need(tmp_path, capsys):
    """A summary-level file draws the trajectories (sampled) and the gradient-norm and
    eigenvalue figures from its per-horizon summaries (the iteration history itself needs
    the full level); a metrics-level file has no per-scenario figures at all."""
    from helpers import write_real_study

    summ = write_real_study(tmp_path / "s.h5", "summary", rows=[0, 2])
    rc = main(["figures", str(summ), "-o", str(tmp_path / "f"), "--formats", "png", "--all"])
    err = capsys.readouterr().err
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == sorted(
        f"port-0000{i}_{k}.png" for i in (0, 2) for k in F.FIGURE_KINDS)
    assert not [ln for ln in err.splitlines() if ln.startswith("fptmpc figures: skipped")]
    with open_study(summ) as st:
        with pytest.raises(ValueError, match="store level 'full'"):
            F.plot_gradient_norm(st.scenario("port-00000"))
        fig, _ = F.plot_trajectories(st.scenario("port-00000"))
        assert len(fig.axes[0].get_lines()[0].get_xdata()) == 7  # sampled every 50 ms
    met = write_real_study(tmp_path / "m.h5", "metrics", rows=[0])
    rc = main(["figures", str(met), "-o", str(tmp_path / "m"), "--all"])
    err = capsys.readouterr().err
    assert rc == 2 and "nothing to draw" in err and "fptmpc summary" in err


@pytest.mark.slow
def test_paper_study_without_arrays_gets_its_study_level_figure(tmp_path, capsys):
    """The paper study stored at the metrics level keeps none of Figs. 2-25's arrays:
    `fptmpc figures` draws its summary-metrics figure, says which figures it skipped and
    why, and exits 0 (it used to stop with "nothing to draw")."""
    from fptmpc.cli import main as cli

    h5 = tmp_path / "paper-metrics.h5"
    study = Path(__file__).resolve().parents[1] / "studies" / "paper.toml"
    assert cli(["run", str(study), "-o", str(h5), "--serial", "--store", "metrics"]) == 0
    capsys.readouterr()
    rc = main(["figures", str(h5), "-o", str(tmp_path / "f"), "--formats", "png"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert [p.name for p in (tmp_path / "f").iterdir()] == ["summary_metrics.png"]
    assert_not_blank(tmp_path / "f" / "summary_metrics.png")
    notes = [ln for ln in err.splitlines() if ln.startswith("fptmpc figures: skipped")]
    assert len(notes) == 3 and "--store full" in notes[-1]
    assert "--all" not in out  # per-scenario sets cannot be drawn from this file either


@pytest.mark.slow
def test_metric_grid_legend_has_only_the_combinations_that_exist(tmp_path):
    """Named scenarios need not span the product of their overrides: two named scenarios
    over controller.A x cost.A_x give two lines, not four; the x axis carries its unit."""
    from fptmpc.cli import main as cli

    study = tmp_path / "named.toml"
    study.write_text('[study]\nname = "named"\n[base]\nT = 0.2\n[grid]\nN = [6, 8]\n'
                     '[[scenario]]\nname = "a"\n"controller.A" = -3.0\n"cost.A_x" = 0.1\n'
                     '[[scenario]]\nname = "b"\n"controller.A" = -1.0\n"cost.A_x" = 0.05\n')
    out = tmp_path / "named.h5"
    assert cli(["run", str(study), "-o", str(out), "--serial"]) == 0
    with open_study(out) as st:
        _, panels = plot_metric_grid(st, x_axis="N")
        _, by_width = plot_metric_grid(st, x_axis="cost.A_x")
    labels = panels[0].get_legend_handles_labels()[1]
    assert labels == ["A = -3, A_x = 0.1", "A = -1, A_x = 0.05"], labels
    assert by_width[0].get_xlabel() == "cost.A_x [m]" and panels[0].get_xlabel() == "N"


# ---------------------------------------------------------------------------- d > 1
class _VectorScenario:
    """Stored-scenario stand-in with d = 3 coordinates of different units (the reader's
    Scenario gives ``coords``/``coord_units`` from the file's ``coord`` axis)."""

    coords = ["shoulder", "elbow", "slide"]
    coord_units = ["rad", "rad", "m"]
    name = "chain"
    status = "ok"

    def __init__(self):
        rng = np.random.default_rng(5)
        t = np.linspace(0.0, 1.0, 51)
        self._a = {"t": t, "x_nominal": np.sin(np.outer(t, [1.0, 2.0, 3.0])),
                   "x_optimized": rng.normal(size=(51, 3)), "x_realized": rng.normal(size=(51, 3))}

    def keys(self):
        return list(self._a)

    def __getitem__(self, name):
        return self._a[name]


def test_d_gt_1_trajectories_get_one_row_of_panels_per_coordinate():
    scn = _VectorScenario()
    fig, axes = F.plot_trajectories(scn, title="three coordinates")
    assert axes.shape == (3, 2)
    xn, xo, xr = scn["x_nominal"], scn["x_optimized"], scn["x_realized"]
    for c, (name, unit) in enumerate(zip(scn.coords, scn.coord_units, strict=True)):
        left, right = axes[c]
        assert left.get_ylabel() == f"{name} [{unit}]"
        assert right.get_ylabel() == f"error in {name} [{unit}]"
        assert name in left.get_title(loc="left")
        assert "tracking error" in right.get_title(loc="left")
        got = [ln.get_ydata() for ln in left.get_lines()]
        for want, line in zip((xn, xo, xr), got, strict=True):
            np.testing.assert_array_equal(line, want[:, c])
        diffs = [ln.get_ydata() for ln in right.get_lines()][:3]
        for want, line in zip((xn[:, c] - xo[:, c], xn[:, c] - xr[:, c], xr[:, c] - xo[:, c]),
                              diffs, strict=True):
            np.testing.assert_array_equal(line, want)
    assert axes[-1, 0].get_xlabel() == "time t [s]"
    assert fig.get_suptitle() == "three coordinates"


@pytest.mark.slow
def test_d_gt_1_plain_arrays_are_labelled_q1_to_qd(tmp_path):
    arrays = dict(_VectorScenario()._a)
    fig, axes = F.plot_trajectories(arrays)
    assert [ax.get_ylabel() for ax in axes[:, 0]] == ["q1", "q2", "q3"]
    path = tmp_path / "d3.png"
    fig.savefig(path, dpi=60)
    assert_not_blank(path)
    # the d = 1 figure keeps its two panels
    one = {k: v[:, 0] for k, v in arrays.items() if k != "t"} | {"t": arrays["t"]}
    _, axes1 = F.plot_trajectories(one)
    assert axes1.shape == (2,) and axes1[0].get_ylabel() == "position x [m]"
