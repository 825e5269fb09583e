"""Horizon inputs that a float conversion would silently change are refused (issue 24,
N11): complex numbers lose their imaginary part, strings parse as numbers."""

from __future__ import annotations

import numpy as np
import pytest

from fptmpc import engine


def _problem(**kw):
    args = dict(model=engine.Duffing(), cost=engine.TamedPowerCost(), dt=0.05,
                x_init=(0.0, 0.0), x_nominal=np.zeros(4))
    args.update(kw)
    return engine.HorizonProblem(**args)


@pytest.mark.parametrize("field,value,match", [
    ("x_init", (0.1 + 0.5j, 0.0), r"x_init: expected real numbers, got complex"),
    ("x_init", np.array([0.1, 0.2], dtype=complex), r"x_init: expected real numbers"),
    ("x_nominal", ["0.1", "0.2", "0.3", "0.4"], r"x_nominal: expected real numbers, got str"),
    ("x_nominal", [True, False, True, False], r"x_nominal: expected real numbers, got bool"),
    ("x_nominal", [0.1, None, 0.3, 0.4], r"x_nominal: expected real numbers, got object"),
])
def test_inputs_a_float_conversion_would_change_are_refused(field, value, match):
    with pytest.raises(ValueError, match=match):
        _problem(**{field: value})


def test_retargeting_refuses_them_too():
    solver = engine.HorizonSolver(_problem(), "fpt", iterations=2)
    with pytest.raises(ValueError, match=r"x_init: expected real numbers, got complex"):
        solver.solve(x_init=(0.0, 1j))
    with pytest.raises(ValueError, match=r"x_nominal: expected real numbers, got str"):
        solver.solve(x_nominal=np.array(["0"] * 4))


def test_integer_and_float_inputs_are_the_same_problem():
    a, b = _problem(x_init=(0, 0), x_nominal=[0, 1, 2, 3]), _problem(
        x_nominal=[0.0, 1.0, 2.0, 3.0])
    z = a.initial_guess()
    assert np.array_equal(a.gradient(z), b.gradient(z))


def test_a_multidof_nominal_of_strings_is_refused():
    arm = engine.TwoLinkArm()
    with pytest.raises(ValueError, match=r"x_nominal: expected real numbers, got str"):
        engine.HorizonProblem(model=arm, cost=engine.TamedPowerCost(), dt=0.05,
                              x_init=(np.zeros(2), np.zeros(2)),
                              x_nominal=np.full((4, 2), "0.1"))
