"""Many scenarios at once: :func:`run_scenarios`.

Every study batch runs through here.  Today each scenario runs alone
(:func:`fptmpc.engine.closed_loop.run_scenario`); grouping scenarios of the same
shape into SIMD lanes happens here, and never changes a scenario's bits.
"""

from collections.abc import Sequence

from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.config import ScenarioConfig
from fptmpc.engine.result import ScenarioResult


def run_scenarios(configs: Sequence[ScenarioConfig]) -> list[ScenarioResult]:
    """Results of ``configs`` in their order, each equal to ``run_scenario(cfg)`` bit for bit."""
    return [run_scenario(cfg) for cfg in configs]
