"""fptmpc engine: pure numerics (numba-jitted kernels, no I/O, no Dask)."""

from engine.config import (
    ControllerConfig,
    CostConfig,
    ModelConfig,
    NominalConfig,
    ScenarioConfig,
    SolverConfig,
    config_from_dict,
    config_replace,
    config_to_flat,
    field_paths,
)
from engine.result import ScenarioResult, result_shapes

__all__ = [
    "ControllerConfig",
    "CostConfig",
    "ModelConfig",
    "NominalConfig",
    "ScenarioConfig",
    "SolverConfig",
    "ScenarioResult",
    "config_from_dict",
    "config_replace",
    "config_to_flat",
    "field_paths",
    "result_shapes",
]
