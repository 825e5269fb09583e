"""`fptmpc show STUDY.toml`: a dry run of every shipped study file, its estimates against
the cost model and the store's size estimate, and a 10⁸-scenario study answered from a
sample without expanding it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fptmpc.cli import main
from fptmpc.cli.show import EXACT_LIMIT
from fptmpc.store.writer import estimate_scenario_bytes
from fptmpc.studies.runner import (
    COMPILE_S,
    RUN_START_S,
    SCENARIO_OVERHEAD_S,
    SECONDS_PER_UNIT,
    cost_units,
)
from fptmpc.studies.spec import load_study

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "studies").glob("*.toml"))


def show(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["show", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_every_shipped_study_file_is_covered():
    assert {p.name for p in SHIPPED} >= {"paper.toml", "sensitivity.toml", "departures.toml"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
@pytest.mark.slow
def test_show_on_each_shipped_study(path, capsys):
    study = load_study(path)
    sc = study.expand()
    rc, out, err = show(capsys, str(path), "--json", "--workers", "3")
    assert rc == 0 and err == ""
    o = json.loads(out)
    assert o["name"] == study.name and o["scenarios"] == len(sc)
    assert [a["path"] for a in o["axes"]] == list(study.grid) + list(study.zip)
    assert o["named"] == [n for n, _ in study.named]
    assert [c["name"] for c in o["configs"]] == [s.name for s in sc[:3 * study.repeats:
                                                                   study.repeats]]
    e = o["estimate"]
    # above EXACT_LIMIT configurations the estimate evaluates an even sample of them
    exact = len(sc) // study.repeats <= EXACT_LIMIT
    assert e["sampled"] == (not exact) and e["workers"] == 3
    compute = sum(cost_units(s.config) for s in sc) * SECONDS_PER_UNIT
    assert e["compute_s"] == pytest.approx(compute, rel=1e-9 if exact else 0.05)
    overhead = RUN_START_S + len(sc) * SCENARIO_OVERHEAD_S
    assert e["overhead_s"] == pytest.approx(overhead, rel=1e-9)
    assert e["wall_s"] == pytest.approx(compute / 3 + overhead, rel=1e-9)
    assert e["compile_s"] == COMPILE_S * e["kernel_sets"] > 0
    size = sum(estimate_scenario_bytes(s.config, study.store) for s in sc)
    assert e["file_bytes"] == pytest.approx(size, rel=0 if exact else 0.05)
    # the text form says the same things
    rc, text, _ = show(capsys, str(path))
    assert rc == 0
    assert text.startswith(f"study {study.name!r} ({path})")
    assert f"scenarios: {len(sc):,} = " in text
    for axis in study.grid:
        assert f"  {axis} " in text
    for name, _ in study.named:
        assert name in text
    assert "estimate: run time ~" in text and "file ~" in text


def test_show_names_what_the_paper_study_sets(capsys):
    rc, text, _ = show(capsys, str(ROOT / "studies" / "paper.toml"), "--configs", "2")
    assert rc == 0
    assert "scenarios: 8 = 8 named" in text
    assert "  they set: controller.A, cost.A_x, cost.alpha_x" in text
    assert "store: level full" in text
    assert "first 2 of 8 configurations (fields that differ from the engine defaults):" in text
    assert "  fast-loose-sharp: controller.phi_gain = 3.0" in text
    assert "  fast-loose-soft: cost.alpha_x = 2.0, controller.phi_gain = 3.0" in text


@pytest.mark.slow
def test_show_a_huge_study_from_a_sample(tmp_path, capsys):
    axes = "\n".join(f'"{k}" = [{", ".join(str(0.01 * (i + 1)) for i in range(10))}]'
                     for k in ("cost.A_x", "cost.B_x", "cost.A_u", "controller.Lambda"))
    path = tmp_path / "huge.toml"
    path.write_text('[study]\nname = "huge"\nrepeats = 1000\n[grid]\n' + axes + "\n"
                    '"controller.A" = [-1, -2, -3, -4, -5, -6, -7, -8, -9, -10]\n')
    rc, out, _ = show(capsys, str(path), "--json")
    assert rc == 0
    o = json.loads(out)
    assert o["scenarios"] == 10**8 and o["configurations"] == 10**5 > EXACT_LIMIT
    e = o["estimate"]
    assert e["sampled"] and e["evaluated"] == 500
    one = load_study(path).scenario(0).config  # every configuration costs the same here
    assert e["compute_s"] == pytest.approx(10**8 * cost_units(one) * SECONDS_PER_UNIT)
    assert e["file_bytes"] == pytest.approx(
        10**8 * estimate_scenario_bytes(one, load_study(path).store), rel=1e-3)  # JSON lengths
    rc, text, _ = show(capsys, str(path))
    assert "scenarios: 100,000,000 = 10 (cost.A_x) x 10 (cost.B_x)" in text
    assert "1000 repeats" in text and "from 500 evenly sampled configurations" in text


def test_show_refuses_bad_files_and_options(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[study]\nname = "b"\n[grid]\n"cost.Ax" = [0.1]\n')
    rc, _, err = show(capsys, str(bad))
    assert rc == 2 and err.startswith(f"fptmpc show: error: {bad}: [grid] cost.Ax: no such")
    rc, _, err = show(capsys, str(ROOT / "studies" / "paper.toml"), "--workers", "0")
    assert rc == 2 and "--workers: must be >= 1, got 0" in err


def test_calibrate_measures_this_machine(capsys):
    path = ROOT / "studies" / "paper.toml"
    rc, out, _ = show(capsys, str(path), "--json", "--calibrate")
    assert rc == 0
    e = json.loads(out)["estimate"]
    assert e["calibrated"] and 0 < e["seconds_per_unit"] < 1e-3
    assert e["compute_s"] == pytest.approx(
        sum(cost_units(s.config) for s in load_study(path).expand()) * e["seconds_per_unit"])
    rc, text, _ = show(capsys, str(path), "--calibrate")
    assert "s per cost unit, measured here (--calibrate)" in text


def test_show_lists_every_parameter_of_a_plant_of_another_kind(tmp_path, capsys):
    """An expression generator whose parameters equal the default Duffing's values is
    still shown whole (its l = 0.4 is its own, not a default)."""
    study = tmp_path / "expr.toml"
    study.write_text('[study]\nname = "expr"\n[base]\nT = 0.2\n[base.generator]\n'
                     'kind = "expression"\nf = "(-k*x - l*x**3 - b*v + u)/m"\n'
                     'params = { m = 0.9, k = 90.0, l = 0.4, b = 0.7 }\n')
    rc, out, _ = show(capsys, str(study), "--json")
    assert rc == 0
    fields = json.loads(out)["configs"][0]["fields"]
    assert {k: fields[k] for k in fields if k.startswith("generator.params.")} == {
        "generator.params.m": 0.9, "generator.params.k": 90.0, "generator.params.l": 0.4,
        "generator.params.b": 0.7}
    assert "exact.integrator" not in fields


def test_the_cost_model_counts_what_dominates_large_or_ipopt_scenarios():
    """The terms that made estimates 4-20x too low: eigenvalues grow as unknowns² (at
    N = 300 they cost more than the 100 fpt iterations), an IPOPT horizon is a Python call
    of milliseconds, an fpt-newton iteration is a factorisation; and the model stays
    additive in horizons (benchmarks/bench_cost_model.py checks it against timings)."""
    from fptmpc.engine.config import config_replace
    from fptmpc.engine.presets import paper_scenario

    paper = paper_scenario("fast-loose-sharp")

    def units(**changes):
        return cost_units(config_replace(paper, {k.replace("__", "."): v
                                                 for k, v in changes.items()}))

    assert units(N=300) > 3 * units(N=300, eigenvalues=False)
    assert units(N=6) < 1.3 * units(N=6, eigenvalues=False)  # 12×12: cheap
    assert units(solver__method="ipopt") > 4 * units()
    assert units(solver__method="fpt-newton") > 2 * units()
    assert units(solver__iterations=1000) > 5 * units()
    # a fixed A_opt skips the power steps of the safe one: about half the iteration
    assert 0.4 * units() < units(solver__A_opt_mode="fixed") < 0.7 * units()
    # twice the run time: about twice the cost (the fixed part is one scenario's set-up)
    assert units(T=20.0) == pytest.approx(2 * units(), rel=0.02)
