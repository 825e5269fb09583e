"""fptmpc engine: pure numerics (numba-jitted kernels, no I/O, no Dask).

Everything the documentation calls on ``fptmpc.engine`` is here: the configs, plants,
costs, the horizon problem and its solvers, the closed loop (:func:`run_scenario`, its
Python reference :func:`simulate`), the paper's presets (:func:`paper_scenario`) and every
submodule as an attribute (``engine.presets``, ``engine.ipopt``, …).

Names load on first use (PEP 562), so importing a light submodule such as
``fptmpc.engine.config`` or ``fptmpc.engine.presets`` does not compile or even import
numba; ``from fptmpc.engine import Duffing`` works as before.  ``__all__`` is the
exported names followed by the submodules; ``dir(engine)`` shows both."""

from __future__ import annotations

import importlib

from fptmpc import _submodule_names

#: exported name -> submodule that defines it
_WHERE = {
    "ControllerConfig": "config",
    "CostConfig": "config",
    "ExactConfig": "config",
    "FieldInfo": "config",
    "FrozenMap": "config",
    "ConfigError": "config",
    "NominalConfig": "config",
    "PlantConfig": "config",
    "ScenarioConfig": "config",
    "SolverConfig": "config",
    "config_from_dict": "config",
    "config_replace": "config",
    "config_to_flat": "config",
    "describe_fields": "config",
    "field_info": "config",
    "field_paths": "config",
    "PowerCost": "costs",
    "TamedPowerCost": "costs",
    "cost_from_config": "costs",
    "BANDWIDTH": "horizon",
    "HorizonProblem": "horizon",
    "VectorHorizonProblem": "horizon",
    "Duffing": "models",
    "ExpressionPlant": "expression",
    "Param": "models",
    "Plant": "models",
    "VanDerPol": "models",
    "TwoLinkArm": "arm",
    "VectorPlant": "vector_plants",
    "check_derivatives": "models",
    "model_from_config": "models",
    "plant_class": "registry",
    "plant_kinds": "registry",
    "register_plant": "registry",
    "unregister_plant": "registry",
    "KernelReport": "closed_loop",
    "compile_kernels": "closed_loop",
    "kernel_key": "closed_loop",
    "run_scenario": "closed_loop",
    "run_scenarios": "batch",
    "simulate": "closed_loop",
    "PAPER_SCENARIOS": "presets",
    "paper_scenario": "presets",
    "ScenarioResult": "result",
    "result_shapes": "result",
    "STATUS_CONVERGED": "solvers",
    "STATUS_MAX_ITER": "solvers",
    "STATUS_LINESEARCH": "solvers",
    "STATUS_NOT_MINIMUM": "solvers",
    "STATUS_NONFINITE": "solvers",
    "STATUS_STATIONARY": "solvers",
    "STATUS_FAILED": "solvers",
    "STATUS_INACCURATE": "solvers",
    "STATUS_NAMES": "solvers",
    "SolverStatus": "status",
    "LoopStatus": "status",
    "HorizonSolution": "solvers",
    "HorizonSolver": "solvers",
    "phi_fixed_point": "solvers",
    "solve_horizon": "solvers",
    "contraction_factor": "spectrum",
    "extreme_jtj_eigenvalues": "spectrum",
    "jtj_eigenvalues": "spectrum",
}


#: every submodule of the engine, each an attribute of the package (listed from the folder,
#: so a new module is never missing)
_SUBMODULES: tuple[str, ...] = _submodule_names(__path__)

__all__ = sorted(_WHERE) + list(_SUBMODULES)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        if name in _SUBMODULES:
            return importlib.import_module(f"fptmpc.engine.{name}")
        raise AttributeError(f"module 'fptmpc.engine' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"fptmpc.engine.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(__all__) | {n for n in globals() if n.startswith("__")})
