"""fptmpc engine: pure numerics (numba-jitted kernels, no I/O, no Dask).

Names load on first use (PEP 562), so importing a light submodule such as
``fptmpc.engine.config`` or ``fptmpc.engine.presets`` does not compile or even import
numba; ``from fptmpc.engine import Duffing`` works as before."""

from __future__ import annotations

import importlib

#: exported name -> submodule that defines it
_WHERE = {
    "ControllerConfig": "config",
    "CostConfig": "config",
    "ExactConfig": "config",
    "FieldInfo": "config",
    "FrozenMap": "config",
    "ModelConfig": "config",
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
    "Duffing": "models",
    "ExpressionPlant": "expression",
    "Param": "models",
    "Plant": "models",
    "VanDerPol": "models",
    "check_derivatives": "models",
    "model_from_config": "models",
    "plant_class": "registry",
    "plant_kinds": "registry",
    "register_plant": "registry",
    "unregister_plant": "registry",
    "ScenarioResult": "result",
    "result_shapes": "result",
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


__all__ = [
    "BANDWIDTH",
    "Duffing",
    "ExpressionPlant",
    "HorizonProblem",
    "HorizonSolution",
    "HorizonSolver",
    "Param",
    "Plant",
    "PowerCost",
    "STATUS_NAMES",
    "SolverStatus",
    "LoopStatus",
    "TamedPowerCost",
    "VanDerPol",
    "check_derivatives",
    "contraction_factor",
    "cost_from_config",
    "extreme_jtj_eigenvalues",
    "jtj_eigenvalues",
    "model_from_config",
    "phi_fixed_point",
    "plant_class",
    "plant_kinds",
    "register_plant",
    "solve_horizon",
    "unregister_plant",
    "ControllerConfig",
    "CostConfig",
    "ExactConfig",
    "FieldInfo",
    "FrozenMap",
    "ModelConfig",
    "NominalConfig",
    "PlantConfig",
    "ScenarioConfig",
    "SolverConfig",
    "ScenarioResult",
    "config_from_dict",
    "config_replace",
    "config_to_flat",
    "describe_fields",
    "field_info",
    "field_paths",
    "result_shapes",
]


_SUBMODULES = ("adaptive", "closed_loop", "codegen", "config", "costs", "expression",
               "horizon", "horizon_kernels", "kernels", "linalg", "loop_common", "loop_kernels",
               "models", "phi", "presets", "reference", "registry", "result", "solver_kernels",
               "solvers", "spectrum", "status")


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
    return sorted(set(globals()) | set(_WHERE))
