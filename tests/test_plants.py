"""Expression plants in every layer: the closed loop, the three roles, the start check,
a study grid over a plant's own parameters, the CLI end to end, and the example script."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.store.read import text
from fptmpc.studies.spec import StudyError, parse_study

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "fptmpc.cli"]
DUFFING = "(-k*x - l*x**3 - b*v + u)/m"
PENDULUM = "-(g/l)*sin(x) - c*v + u/(m*l**2)"


def _as_expression(cfg: engine.ScenarioConfig, role: str, text: str) -> dict:
    changes = {f"{role}.kind": "expression", f"{role}.f": text}
    changes.update({f"{role}.params.{k}": v for k, v in getattr(cfg, role).params.items()})
    return changes


@pytest.mark.slow
def test_duffing_and_the_equivalent_expression_give_identical_results():
    base = engine.config_replace(engine.ScenarioConfig(), {"T": 1.0})
    changes = {}
    for role in ("exact", "approximate", "generator"):
        changes.update(_as_expression(base, role, DUFFING))
    expr = engine.config_replace(base, changes)
    assert expr.exact.kind == "expression" and expr.exact.params == base.exact.params
    a, b = run_scenario(base), run_scenario(expr)
    assert a.status == b.status == "ok"
    for name, value in a.metrics.items():
        if name != "wall_time_s":
            assert b.metrics[name] == pytest.approx(value, rel=1e-12, abs=0.0), name
    for name in ("x_realized", "force", "x_plan", "u_plan", "grad_norm", "jtj_eigenvalues"):
        np.testing.assert_allclose(b.arrays[name], a.arrays[name], rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_the_three_roles_are_independent_plants():
    """An approximate Duffing controls an exact pendulum-like plant planned by van der Pol."""
    changes = {"T": 1.0, "generator.kind": "vanderpol", "generator.params.k": 25.0,
               "exact.kind": "expression", "exact.f": PENDULUM,
               # g/l = 100 1/s^2, m l^2 = 1 kg m^2: near the default exact Duffing
               "exact.params.g": 9.81, "exact.params.l": 0.0981, "exact.params.c": 1.2,
               "exact.params.m": 103.9}
    cfg = engine.config_replace(engine.ScenarioConfig(), changes)
    assert (cfg.approximate.kind, cfg.exact.kind, cfg.generator.kind) == \
        ("duffing", "expression", "vanderpol")
    res = run_scenario(cfg)
    assert res.status == "ok", res.reason
    q, v, u, acc = (res.arrays[n] for n in ("x_realized", "v_realized", "force",
                                             "acc_realized"))
    exact = engine.ExpressionPlant(PENDULUM, params=cfg.exact.params)
    duffing = engine.Duffing()       # the exact plant of the defaults
    n = np.arange(0, cfg.n_steps, 37)
    want = np.array([exact.f(q[i], v[i], u[i]) for i in n])
    np.testing.assert_allclose(acc[n], want, rtol=1e-12, atol=1e-12)
    other = np.array([duffing.f(q[i], v[i], u[i]) for i in n])
    assert np.max(np.abs(other - want)) > 0.1     # the plant really is the pendulum
    assert res.metrics["rms_realized_nominal"] < 0.1


def test_roles_must_agree_on_the_units_of_x_and_u():
    changes = {"exact.kind": "expression", "exact.f": PENDULUM, "exact.params.g": 9.81,
               "exact.params.l": 0.5, "exact.params.c": 0.2, "exact.params.m": 1.0,
               "exact.units.x": "rad", "exact.units.u": "N m"}
    with pytest.raises(ValueError, match=r"units\.x: the plants disagree on the unit of x: "
                                         r"exact \(expression\) in 'rad'"):
        engine.config_replace(engine.ScenarioConfig(), changes)
    for role in ("approximate", "generator"):
        changes.update(_as_expression(engine.ScenarioConfig(), role, DUFFING))
        changes.update({f"{role}.units.x": "rad", f"{role}.units.u": "N m"})
    cfg = engine.config_replace(engine.ScenarioConfig(), changes)
    assert cfg.generator.units_of()["v"] == "rad/s"


# (role, f, the message's key phrase): each plant is finite somewhere but not at the start
NOT_FINITE = [
    ("generator", "log(x) + u", "generator.f: not finite at the scenario's start "
     "(x = 0, v = 0, u = 0): f = -inf"),
    ("exact", "u/x - v", "exact.f: not finite at the scenario's start (x = 0, v = 0, u = 0)"),
    ("approximate", "sqrt(x) + u", "approximate.f: not finite at the scenario's start "
     "(x = 0, v = 0, u = 0): f_x = inf"),
    ("generator", "sqrt(10 - u) + u", "generator.f: not finite at the scenario's start "
     "(x = 0, v = 0, u = 10): f_u = -inf"),
    ("approximate", "u*x - v", "approximate.f: ∂f/∂u = 0 at the scenario's start"),
]


@pytest.mark.parametrize("role, text, message", NOT_FINITE)
def test_a_plant_not_finite_at_the_start_is_refused_naming_its_role(role, text, message):
    changes = {f"{role}.kind": "expression", f"{role}.f": text}
    with pytest.raises(ValueError) as info:
        engine.config_replace(engine.ScenarioConfig(), changes)
    assert str(info.value).startswith(message), str(info.value)
    # the same plant away from its singular point is accepted
    fine = engine.config_replace(engine.ScenarioConfig(), {**changes, "q0": 1.0,
                                                           "solver.u_ini": 1.0})
    assert getattr(fine, role).kind == "expression"


@pytest.mark.parametrize("role, text, message", NOT_FINITE[:2])
def test_a_plant_not_finite_at_the_start_is_refused_from_a_study_file(role, text, message):
    study = f'[study]\nname = "s"\n[base.{role}]\nkind = "expression"\nf = "{text}"\n'
    with pytest.raises(StudyError) as info:
        parse_study(study, source="s.toml").expand()
    assert str(info.value).startswith(f"s.toml: [base]: {message}"), str(info.value)


def test_a_grid_sweeps_an_expression_plants_own_parameters():
    text = (ROOT / "studies" / "pendulum.toml").read_text()
    study = parse_study(text, source="pendulum.toml")
    scenarios = study.expand()
    assert study.axes == ["exact.params.c", "controller.A"]
    assert [s.config.exact.params["c"] for s in scenarios] == [0.1, 0.1, 0.2, 0.2, 0.4, 0.4]
    assert {s.config.exact.params["l"] for s in scenarios} == {0.5}
    assert all(s.config.approximate.params["l"] == 0.6 for s in scenarios)
    flat = engine.config_to_flat(scenarios[0].config)
    assert flat["exact.params.c"] == 0.1 and "exact.params.k" not in flat
    info = engine.field_info("exact.params.c", scenarios[0].config)
    assert info.unit == "1/s" and info.path == "exact.params.c"
    assert engine.field_info("cost.A_x", scenarios[0].config).unit == "rad"
    assert engine.field_info("solver.u_ini", scenarios[0].config).unit == "N m"


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True,
                          env=dict(os.environ), timeout=600)


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_pendulum_study_runs_end_to_end_through_the_cli(tmp_path):
    out = tmp_path / "pendulum.h5"
    run = _cli("run", str(ROOT / "studies" / "pendulum.toml"), "-o", str(out),
               "--workers", "1", cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    assert "ran 6 scenarios" in run.stdout and "ok 6" in run.stdout
    with h5py.File(out, "r") as f:
        params = f["scenarios/params"]
        c = params["exact.params.c"]
        np.testing.assert_array_equal(c[:], [0.1, 0.1, 0.2, 0.2, 0.4, 0.4])
        assert c.attrs["units"] == "1/s"
        expected = {"g": "m/s^2", "l": "m", "c": "1/s", "m": "kg"}
        for role in ("exact", "approximate", "generator"):
            for name, unit in expected.items():
                assert params[f"{role}.params.{name}"].attrs["units"] == unit
            assert text(params[f"{role}.f"], 0) == PENDULUM
            assert not any(k.startswith(f"{role}.params.") and k.split(".")[-1] in "kb"
                           for k in params)   # no Duffing names for a pendulum
        assert params["cost.A_x"].attrs["units"] == "rad"
        assert params["solver.u_ini"].attrs["units"] == "N m"
        status = list(text(f["scenarios/status"]))
        assert status == ["ok"] * 6
        rms = f["scenarios/metrics/rms_realized_nominal"][:]
        assert np.all(np.isfinite(rms)) and np.all(rms < 0.1)

    summary = _cli("summary", str(out), cwd=tmp_path)
    assert summary.returncode == 0, summary.stderr
    assert "exact.params.c" in summary.stdout and "pendulum-00005" in summary.stdout
    assert "rms_realized_nominal [rad]" in summary.stdout  # the pendulum's own units
    figs = _cli("figures", str(out), "-o", str(tmp_path / "figs"), "--all", cwd=tmp_path)
    assert figs.returncode == 0, figs.stderr
    pngs = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    # the study is stored at the summary level: every scenario's trajectories, and its
    # gradient-norm and eigenvalue figures drawn from the stored per-horizon summaries
    assert pngs == sorted(f"pendulum-{i:05d}_{kind}.png" for i in range(6)
                          for kind in ("trajectories", "gradient-norm", "jtj-eigenvalues"))


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_example_script_runs(tmp_path):
    script = ROOT / "examples" / "expression_plant.py"
    done = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    lines = done.stdout
    for step in ("1. ExpressionPlant(", "2. one horizon:", "3. one scenario: ok",
                 "4. grid: 2 scenarios"):
        assert step in lines
    assert lines.count(", ok, RMS") == 2
    assert (tmp_path / "pendulum-example.h5").exists()
    assert math.isfinite(float(lines.split("largest relative error ")[1].split()[0]))


@pytest.mark.slow
def test_the_python_examples_of_docs_plants_md_run():
    import re

    text = (ROOT / "docs" / "plants.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 5
    namespace: dict = {}
    try:
        for block in blocks:
            # numba can only disk-cache functions that live in a file, not in exec'd text
            block = block.replace("cache=True", "cache=False")
            exec(compile(block, "docs/plants.md", "exec"), namespace)
        assert namespace["sol"].z.shape == (12,)
        assert namespace["cfg"].exact.kind == "expression"
        assert engine.plant_class("pendulum") is namespace["Pendulum"]
        assert namespace["pair"].d == 2 and namespace["pair"].is_affine
        assert engine.plant_class("chain2") is namespace["MassChain"]
    finally:
        engine.unregister_plant("pendulum")
        engine.unregister_plant("chain2")


def test_a_named_scenario_overrides_an_expression_plant():
    text = (ROOT / "studies" / "pendulum.toml").read_text().split("[grid]")[0] + (
        '[[scenario]]\nname = "stiff"\nexact.params.l = 0.25\n'
        '[[scenario]]\nname = "cubic"\nexact.f = "-(g/l)*sin(x) - c*v**3 + u/(m*l**2)"\n')
    a, b = (s.config for s in parse_study(text, source="p.toml").expand())
    assert a.exact.params["l"] == 0.25 and a.exact.params["c"] == 0.2
    assert b.exact.f.endswith("c*v**3 + u/(m*l**2)") and b.exact.params["l"] == 0.5


_LAZY = """
import sys
from fptmpc.studies.spec import parse_study
text = open(sys.argv[1]).read().replace(
    '"exact.params.c" = [0.1, 0.2, 0.4]',
    '"exact.params.c" = [' + ", ".join(str(0.01 * i) for i in range(1, 101)) + ']')
scenarios = parse_study(text, source="p.toml").expand()
generated = [m for m in sys.modules if m.startswith("fptmpc_plant_")]
print(len(scenarios), "sympy" in sys.modules, "numba" in sys.modules and bool(generated))
"""


@pytest.mark.slow
@pytest.mark.subprocess
def test_validating_a_study_neither_runs_sympy_nor_compiles(tmp_path):
    env = dict(os.environ, FPTMPC_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", _LAZY, str(ROOT / "studies" / "pendulum.toml")],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["200", "False", "False"]
    assert not list(tmp_path.rglob("fptmpc_plant_*.py"))
