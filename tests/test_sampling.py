"""Sampled study designs ([sample], studies/sampling.py): the draws, their place in the
expansion, the bad inputs refused before any work, `fptmpc show`, and (slow) that a run
serially, on a 2-worker local cluster and after a kill + resume stores the same table bit
for bit, and a small real study through `fptmpc sensitivity` and `fptmpc robustness`."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import finished, signal_run

from fptmpc.cli import main
from fptmpc.engine.config import field_paths
from fptmpc.store.read import text
from fptmpc.studies.spec import StudyError, parse_study

HEAD = '[study]\nname = "t"\n[base]\nT = 0.2\n'
CLI = [sys.executable, "-m", "fptmpc.cli"]


def sample(body: str, head: str = HEAD) -> str:
    return head + "[sample]\n" + body


def err(body: str, head: str = HEAD) -> str:
    with pytest.raises(StudyError) as info:
        parse_study(sample(body, head), source="bad.toml").expand()
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def column(study, key: str) -> list:
    return [s.config_json and json.loads(s.config_json)[key] for s in study.expand()]


# ------------------------------------------------------------------------- the draws


DISTS = '''n = 128
method = "{method}"
seed = 11
"exact.params.m" = {{ dist = "uniform", low = 0.8, high = 1.2 }}
"exact.params.k" = {{ dist = "normal", mean = 100.0, std = 8.0, low = 90.0, high = 130.0 }}
"exact.params.b" = {{ dist = "lognormal", mean = 0.2, std = 0.3, high = 2.0 }}
"exact.params.l" = {{ dist = "loguniform", low = 0.25, high = 1.0 }}
"cost.A_x" = {{ dist = "normal", mean = 0.1, std = 0.01 }}
"solver.method" = {{ dist = "choice", values = ["fpt", "fpt-newton"] }}
'''


@pytest.mark.slow
@pytest.mark.parametrize("method", ["random", "lhs", "sobol", "halton"])
def test_draws_lie_in_their_ranges_and_are_the_same_for_the_same_file(method):
    text_ = sample(DISTS.format(method=method))
    study = parse_study(text_)
    assert study.n_scenarios() == 128 and study.sampled[0] == "exact.params.m"
    cfgs = [s.config for s in study.expand()]
    m = np.array([c.exact.params["m"] for c in cfgs])
    k = np.array([c.exact.params["k"] for c in cfgs])
    b = np.array([c.exact.params["b"] for c in cfgs])
    lo = np.array([c.exact.params["l"] for c in cfgs])
    assert m.min() >= 0.8 and m.max() <= 1.2 and np.ptp(m) > 0.3
    assert k.min() >= 90.0 and k.max() <= 130.0
    assert b.min() > 0 and b.max() <= 2.0
    assert lo.min() >= 0.25 and lo.max() <= 1.0
    assert {c.solver.method for c in cfgs} == {"fpt", "fpt-newton"}
    again = parse_study(text_).expand()
    assert [s.config_json for s in again] == [s.config_json for s in study.expand()]
    assert [s.id for s in again] == [s.id for s in study.expand()]


def test_a_changed_seed_changes_the_draws_and_the_ids():
    a = parse_study(sample(DISTS.format(method="lhs")))
    b = parse_study(sample(DISTS.format(method="lhs").replace("seed = 11", "seed = 12")))
    ma, mb = column(a, "exact.params.m"), column(b, "exact.params.m")
    assert len(set(ma) & set(mb)) == 0
    assert not set(s.id for s in a.expand()) & set(s.id for s in b.expand())


@pytest.mark.parametrize("method", ["random", "lhs"])
def test_ten_thousand_uniform_draws_pass_a_ks_test_at_one_percent(method):
    from scipy import stats

    from fptmpc.studies.sampling import Dist, SampleDesign

    d = SampleDesign(n=10_000, method=method, seed=2,
                     fields={"exact.params.m": Dist("uniform", {"low": 0.8, "high": 1.2})})
    x = np.array(d.draws()["exact.params.m"])
    assert stats.kstest(x, stats.uniform(loc=0.8, scale=0.4).cdf).pvalue > 0.01


def test_normal_draws_have_their_mean_and_std():
    from fptmpc.studies.sampling import Dist, SampleDesign

    d = SampleDesign(n=4096, method="sobol", seed=0,
                     fields={"k": Dist("normal", {"mean": 100.0, "std": 8.0}),
                             "b": Dist("lognormal", {"mean": 0.0, "std": 0.5})})
    k, b = np.array(d.draws()["k"]), np.array(d.draws()["b"])
    assert abs(k.mean() - 100.0) < 0.05 and abs(k.std() - 8.0) < 0.05
    assert abs(np.log(b).mean()) < 0.01 and abs(np.log(b).std() - 0.5) < 0.01


def test_every_grid_point_named_scenario_and_zip_position_gets_the_same_draws():
    body = 'n = 3\nseed = 4\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n'
    head = HEAD + '[grid]\n"controller.A" = [-3.0, -0.3]\n[zip]\n"cost.A_x" = [0.1, 0.1]\n' \
        'N = [6, 8]\n[[scenario]]\nname = "a"\n[[scenario]]\nname = "b"\ncost.alpha_x = 2.0\n'
    study = parse_study(sample(body, head))
    sc = study.expand()
    assert len(sc) == 2 * 2 * 2 * 3 == study.n_scenarios()
    m = [s.config.exact.params["m"] for s in sc]
    assert m == m[:3] * 8 and len(set(m[:3])) == 3  # draws innermost, the same everywhere
    assert [s.config.controller.A for s in sc[:12]] == [-3.0] * 6 + [-0.3] * 6
    assert len({s.id for s in sc}) == len(sc) and sc[0].name == "a-00000"
    assert study.axes == ["controller.A", "cost.A_x", "N", "cost.alpha_x"]  # not the draws


def test_saltelli_has_n_times_d_plus_2_rows_in_salibs_layout():
    body = ('n = 8\nmethod = "saltelli"\n"exact.params.m" = { dist = "uniform", low = 0.8, '
            'high = 1.2 }\n"exact.params.k" = { dist = "uniform", low = 80.0, high = 120.0 }\n')
    study = parse_study(sample(body))
    assert study.n_scenarios() == 8 * 4
    rows = [(s.config.exact.params["m"], s.config.exact.params["k"]) for s in study.expand()]
    for j in range(8):
        a, ab1, ab2, b = rows[4 * j:4 * j + 4]
        assert ab1 == (b[0], a[1]) and ab2 == (a[0], b[1])


def test_a_shared_plant_parameter_and_an_expression_parameter_are_sampled():
    head = HEAD + '''[plants.pend]
kind = "expression"
f = "-(g/l)*sin(x) - c*v + u/(m*l**2)"
params = { g = 9.81, l = 0.5, c = 0.2, m = 1.0 }
[base.exact]
plant = "pend"
[base.approximate]
plant = "pend"
params = { c = 0.3 }
'''
    body = ('n = 4\n"plants.pend.params.l" = { dist = "uniform", low = 0.4, high = 0.6 }\n'
            '"exact.params.m" = { dist = "normal", mean = 1.0, std = 0.05 }\n')
    sc = parse_study(sample(body, head)).expand()
    ls = [s.config.exact.params["l"] for s in sc]
    assert ls == [s.config.approximate.params["l"] for s in sc] and len(set(ls)) == 4
    assert {s.config.approximate.params["c"] for s in sc} == {0.3}
    assert len({s.config.exact.params["m"] for s in sc}) == 4
    assert {s.config.approximate.params["m"] for s in sc} == {1.0}


def test_the_noise_seed_is_the_sample_seed_when_the_field_exists():
    body = 'n = 2\nseed = 17\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n'
    sc = parse_study(sample(body)).expand()
    if "noise.seed" in field_paths():  # declared by the in-loop noise (issue 21, item 2)
        assert {s.config.noise.seed for s in sc} == {17}
        own = parse_study(sample(body, HEAD + "noise.seed = 5\n")).expand()
        assert {s.config.noise.seed for s in own} == {5}
    else:  # not declared here: the configs carry no noise group at all
        assert all("noise.seed" not in json.loads(s.config_json) for s in sc)


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize("body, expected", [
    ('n = 4\n"exact.params.m" = { dist = "unifrom", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] exact.params.m: unknown distribution 'unifrom' (did you mean "
     "uniform?); use dist = one of uniform, normal, lognormal, loguniform, choice"),
    ('n = 4\n"exact.params.m" = { dist = "uniform", low = 1.2, high = 1.2 }\n',
     "bad.toml: [sample] exact.params.m: low must be < high, got low = 1.2, high = 1.2"),
    ('n = 4\n"exact.params.k" = { dist = "normal", mean = 100.0, std = -8.0 }\n',
     "bad.toml: [sample] exact.params.k: std must be > 0, got -8"),
    ('n = 0\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] n: must be a whole number > 0, got 0"),
    ('n = -3\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] n: must be a whole number > 0, got -3"),
    ('n = 2000000\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] n: 2,000,000 draws exceed the study size limit of 1,000,000 "
     "scenarios; lower n"),
    ('n = 4\nseed = 1.5\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] seed: must be a whole number >= 0 (no decimal point), got 1.5"),
    ('n = 4\nseed = "7"\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] seed: must be a whole number >= 0 (no decimal point), got '7'"),
    ('n = 4\n"controler.A" = { dist = "uniform", low = -3.0, high = -0.3 }\n',
     "bad.toml: [sample] controler.A: no such scenario field (did you mean controller.A?)"),
    ('n = 4\nmethod = "mc"\n"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n',
     "bad.toml: [sample] method: unknown method 'mc'; use one of random, lhs, sobol, "
     "halton, saltelli"),
    ('n = 4\n"exact.params.m" = { dist = "loguniform", low = 0.0, high = 1.2 }\n',
     "bad.toml: [sample] exact.params.m: loguniform takes values > 0: low must be > 0"),
    ('n = 4\n"exact.params.m" = { dist = "uniform", low = 0.8 }\n',
     "bad.toml: [sample] exact.params.m: uniform needs low and high; high is missing"),
    ('n = 4\n"N" = { dist = "uniform", low = 4, high = 9 }\n',
     'bad.toml: [sample] N: a field that is not a real number takes dist = "choice"'),
    ('n = 4\n"N" = { dist = "choice", values = [6, 6.5] }\n',
     "bad.toml: [sample] N: expected int, got 6.5"),
    ('n = 40\n"N" = { dist = "choice", values = [6, 8] }\n',
     "bad.toml: [sample]: draws 1 and 2 are equal (N = 6), the same scenario twice"),
    ('n = 4\n"cost.A_x" = { dist = "normal", mean = 0.01, std = 0.1 }\n',
     "bad.toml: [sample] cost.A_x: a draw of -0."),
])
def test_bad_sample_input_is_one_line_naming_the_field(body, expected):
    assert err(body).startswith(expected)


def test_a_sampled_field_that_is_also_an_axis_is_refused():
    body = 'n = 4\n"controller.A" = { dist = "uniform", low = -3.0, high = -0.3 }\n'
    msg = err(body, HEAD + '[grid]\n"controller.A" = [-3.0, -0.3]\n')
    assert msg == ("bad.toml: [sample] controller.A: also a [grid] axis; a field is either "
                   "sampled or an axis: remove it from one of them")
    msg = err(body, HEAD + '[[scenario]]\nname = "a"\ncontroller.A = -1.0\n')
    assert msg.startswith("bad.toml: [[scenario]] a: controller.A is also sampled")


@pytest.mark.slow
def test_a_bad_sample_stops_fptmpc_run_before_any_file(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(sample('n = 4\n"exact.params.m" = { dist = "uniform", low = 2, high = 1 }\n'))
    rc = main(["run", str(f), "-o", str(tmp_path / "out.h5"), "--serial"])
    err_ = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err_) == 1 and "[sample] exact.params.m: low must be < high" in \
        err_[0]
    assert not (tmp_path / "out.h5").exists()


def test_a_sobol_size_off_a_power_of_two_is_warned():
    from fptmpc.studies.sampling import SampleWarning

    body = ('n = {}\nmethod = "{}"\n'
            '"exact.params.m" = {{ dist = "uniform", low = 0.8, high = 1.2 }}\n')
    with pytest.warns(SampleWarning, match=r"\[sample\] n = 6: a Sobol sequence"):
        parse_study(sample(body.format(6, "sobol")), source="s.toml")
    with pytest.warns(SampleWarning, match="n = 4 or 8 would be better"):
        parse_study(sample(body.format(6, "saltelli")), source="s.toml")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parse_study(sample(body.format(8, "sobol")))
        parse_study(sample(body.format(6, "lhs")))


def test_show_prints_the_design_and_the_first_draws(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(sample('n = 6\nmethod = "sobol"\nseed = 3\n'
                        '"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }\n'
                        '"exact.params.k" = { dist = "normal", mean = 100.0, std = 8.0 }\n'))
    assert main(["show", str(f)]) == 0
    out = capsys.readouterr().out
    assert "scenarios: 6 = 6 draws ([sample] sobol)" in out
    assert "sample: n 6, method sobol, seed 3" in out
    assert "exact.params.m  uniform(0.8, 1.2)" in out
    assert "exact.params.k  normal(mean 100, std 8)" in out
    assert "first 5 draws:" in out and "#4: exact.params.m = " in out
    assert "note: [sample] n = 6: a Sobol sequence keeps its balance at powers of two" in out
    assert main(["show", "--json", str(f)]) == 0
    o = json.loads(capsys.readouterr().out)
    assert o["sample"]["n"] == 6 and len(o["sample"]["first_draws"]) == 5


@pytest.mark.slow
def test_sampled_fields_are_dataframe_columns_under_their_dotted_names(tmp_path):
    """An expression plant's parameter and a shared [plants.NAME] parameter (the table is
    created when the store opens: no scenario needs to run)."""
    from fptmpc.analysis import open_study
    from fptmpc.store.writer import StudyStore

    text_ = sample('n = 5\nseed = 9\n'
                   '"plants.pend.params.l" = { dist = "uniform", low = 0.4, high = 0.6 }\n'
                   '"exact.params.m" = { dist = "uniform", low = 0.9, high = 1.1 }\n',
                   HEAD + '[plants.pend]\nkind = "expression"\n'
                          'f = "-(g/l)*sin(x) - c*v + u/(m*l**2)"\n'
                          'params = { g = 9.81, l = 0.5, c = 0.2, m = 1.0 }\n'
                          '[base.exact]\nplant = "pend"\n[store]\nlevel = "metrics"\n')
    study = parse_study(text_, source="pend.toml")
    sc = study.expand()
    with StudyStore.open(tmp_path / "p.h5", study, sc):
        pass
    df = open_study(tmp_path / "p.h5").to_dataframe()
    assert list(df["exact.params.m"]) == [s.config.exact.params["m"] for s in sc]
    assert list(df["plants.pend.params.l"]) == [s.config.exact.params["l"] for s in sc]
    assert list(df["exact.params.l"]) == list(df["plants.pend.params.l"])


@pytest.mark.slow
def test_fptmpc_sensitivity_without_salib_says_how_to_install_it(tmp_path, capsys,
                                                                  monkeypatch):
    from fptmpc.store.writer import StudyStore

    study = parse_study(sample('n = 4\n"exact.params.m" = { dist = "uniform", low = 0.8, '
                               'high = 1.2 }\n', HEAD + '[store]\nlevel = "metrics"\n'))
    with StudyStore.open(tmp_path / "s.h5", study, study.expand()):
        pass
    for mod in ("SALib", "SALib.analyze", "SALib.analyze.rbd_fast"):
        monkeypatch.setitem(sys.modules, mod, None)
    rc = main(["sensitivity", str(tmp_path / "s.h5"), "--metric", "rms_realized_nominal"])
    lines = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(lines) == 1
    assert lines[0] == ("fptmpc sensitivity: error: --method rbd-fast needs SALib, which is "
                        "not installed: pip install 'fptmpc[sensitivity]' (or pip install "
                        "'SALib>=1.4'); --method spearman needs nothing more")


# ------------------------------------------------------------ runs (real kernels)

RUN_TEXT = """
[study]
name = "mc"
[base]
T = 1.0
[store]
level = "metrics"
[sample]
n = 800
method = "lhs"
seed = 21
"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }
"exact.params.k" = { dist = "normal", mean = 100.0, std = 8.0 }
"""


def table(path: Path) -> dict[str, np.ndarray]:
    """The scenario table's columns (no wall times, no run history), bit for bit."""
    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        sc = f["scenarios"]

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and "wall_time" not in name:
                out[name] = obj[()]
        sc.visititems(visit)
        out["status"] = np.asarray(text(sc["status"]))
    return out


def assert_same_table(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


@pytest.mark.slow
@pytest.mark.cluster
@pytest.mark.subprocess
def test_serial_two_workers_and_kill_resume_store_the_same_draws(tmp_path):
    study_file = tmp_path / "mc.toml"
    study_file.write_text(RUN_TEXT)
    serial, pair, killed = tmp_path / "serial.h5", tmp_path / "pair.h5", tmp_path / "kill.h5"
    run = subprocess.run(CLI + ["run", str(study_file), "-o", str(serial), "--serial"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    run = subprocess.run(CLI + ["run", str(study_file), "-o", str(pair), "--workers", "2"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    proc, _, stderr = signal_run(study_file, killed, 1, lambda _p: killed.exists() and
                                 finished(killed) >= 10, signal.SIGTERM, False, poll_s=0.05)
    assert proc.returncode == 143, stderr
    assert 10 <= finished(killed) < 800
    run = subprocess.run(CLI + ["run", str(study_file), "-o", str(killed), "--serial"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "already finished" in run.stdout, run.stderr
    a = table(serial)
    assert len(np.unique(a["params/exact.params.m"])) == 800
    assert_same_table(a, table(pair))
    assert_same_table(a, table(killed))


@pytest.mark.slow
def test_a_small_sampled_study_end_to_end_through_the_cli(tmp_path, capsys):
    study_file = tmp_path / "small.toml"
    study_file.write_text("""
[study]
name = "small"
[base]
T = 0.5
controller.phi_gain = 3.0
[grid]
"controller.A" = [-3.0, -0.3]
[store]
level = "metrics"
[sample]
n = 16
method = "saltelli"
seed = 5
"exact.params.m" = { dist = "uniform", low = 0.8, high = 1.2 }
"exact.params.k" = { dist = "uniform", low = 80.0, high = 120.0 }
""")
    out = tmp_path / "small.h5"
    assert main(["run", str(study_file), "-o", str(out), "--serial"]) == 0
    capsys.readouterr()
    assert main(["sensitivity", str(out), "--metric", "rms_realized_nominal"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "method sobol" in lines[0]
    head = lines[1].split()
    assert head[:3] == ["field", "controller.A", "rows"]
    assert "first_order" in head and "total_order" in head
    rows = [ln.split() for ln in lines[2:]]
    assert [r[0] for r in rows] == ["exact.params.m", "exact.params.k"] * 2
    assert main(["sensitivity", str(out), "--metric", "rms_realized_nominal", "--method",
                 "spearman", "--json"]) == 0
    o = json.loads(capsys.readouterr().out)
    assert [r["field"] for r in o["rows"]] == ["exact.params.m", "exact.params.k"] * 2
    assert all(-1 <= r["spearman"] <= 1 for r in o["rows"])
    assert main(["sensitivity", str(out), "--metric", "nope"]) == 2
    assert "metric 'nope' not in the study" in capsys.readouterr().err
    assert main(["robustness", str(out), "--by", "controller.A", "-o",
                 str(tmp_path / "rob"), "--metric", "rms_realized_nominal"]) == 0
    made = sorted(p.name for p in (tmp_path / "rob").iterdir())
    assert made == ["ecdf_rms_realized_nominal.png", "robustness.csv", "robustness.md",
                    "scatter_rms_realized_nominal.png"]
    capsys.readouterr()
    assert main(["robustness", str(out), "--by", "controller.A"]) == 0
    table_md = capsys.readouterr().out
    assert table_md.startswith("| controller.A | n | ok | diverged (95 % CI)")
    assert "| -3 | 64 |" in table_md and "| -0.3 | 64 |" in table_md
    assert main(["robustness", str(out), "--by", "nope"]) == 2
