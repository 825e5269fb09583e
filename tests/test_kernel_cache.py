"""Kernels compiled once per machine: generated modules keyed by their full text, cached by
numba on disk, loaded (not compiled) by a second process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from fptmpc.engine import kernels
from fptmpc.engine.models import Duffing, VanDerPol

_PROBE = textwrap.dedent("""
    import json, time
    t0 = time.perf_counter()
    from fptmpc.engine.closed_loop import compile_kernels, run_scenario
    from fptmpc.engine.presets import paper_scenario
    from fptmpc.engine.config import config_replace
    cfg = config_replace(paper_scenario("slow-loose-soft"), {"T": 0.5})
    rep = compile_kernels([cfg])
    res = run_scenario(cfg)
    print(json.dumps({"compiled": rep.compiled, "loaded": rep.loaded, "status": res.status,
                      "rms": res.metrics["rms_realized_nominal"],
                      "first_result_s": time.perf_counter() - t0}))
""")


def _probe() -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                         env=dict(os.environ), timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.subprocess
def test_a_second_process_loads_the_kernels_instead_of_compiling():
    first = _probe()           # compiles, or loads what an earlier test compiled
    second = _probe()
    assert first["status"] == second["status"] == "ok"
    assert second["compiled"] == 0 and second["loaded"] >= 1
    assert second["rms"] == first["rms"]


def test_generated_module_names_follow_plant_and_engine_sources(monkeypatch, tmp_path):
    duff = kernels.plan_kernels(Duffing().derivs)
    vdp = kernels.plan_kernels(VanDerPol().derivs)
    assert duff is kernels.plan_kernels(Duffing(m=2.0).derivs)  # parameters are runtime data
    assert duff.__name__ != vdp.__name__
    assert duff.__file__.startswith(str(kernels.codegen.cache_dir()))
    # a changed engine source gives other module names (no stale kernel is reused)
    monkeypatch.setattr(kernels, "_ENGINE_HASH", ["0123456789abcdef"])
    monkeypatch.setattr(kernels, "_MEMO", {})
    changed = kernels.plan_kernels(Duffing().derivs)
    assert changed.__name__ != duff.__name__


def test_a_plant_module_edit_changes_its_binding_key(tmp_path, monkeypatch):
    src = textwrap.dedent("""
        from numba import njit

        @njit(cache=True)
        def derivs(x, v, u, th):
            return (-th[0] * x + u, -th[0], 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """)
    path = tmp_path / "my_spring_plant.py"
    path.write_text(src)
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_spring_plant

    ref1 = kernels.plant_binding(my_spring_plant.derivs)
    path.write_text(src + "\n# the author tuned something\n")
    ref2 = kernels.plant_binding(my_spring_plant.derivs)
    assert ref1[0] == ref2[0] == "my_spring_plant:derivs" and ref1[1] != ref2[1]


@pytest.mark.slow
def test_a_plant_defined_in_a_function_is_compiled_in_memory():
    from numba import njit

    @njit
    def local_derivs(x, v, u, th):
        return (u - x, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    assert kernels.plant_binding(local_derivs) is None
    hk = kernels._load("fptmpc_hk", "horizon_kernels", "", "test", {"derivs": local_derivs})
    assert hk.CACHE is False and hk.derivs is local_derivs
    import numpy as np

    z = np.array([0.1, 2.0, 0.5, 0.2, 1.0, -0.5])
    grad, band = np.empty(6), np.zeros((9, 6))
    hk.evaluate(z, 0.0, 0.05, np.zeros(2), Duffing_cost(), np.zeros(1), 0.1, grad, band, True)
    assert grad[2] == pytest.approx(0.01 * (2.0 - 0.0) - (0.1 - 2 * 0.05 + 0.0), rel=1e-14)


def Duffing_cost():
    from fptmpc.engine.costs import TamedPowerCost

    return TamedPowerCost().params
