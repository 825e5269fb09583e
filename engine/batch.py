"""Many scenarios at once: :func:`run_scenarios`.

Every study batch runs through here.  Scenarios of one shape (fptmpc.engine.lanes.lane_key:
the fpt method, the same plants, N, steps and time grid, every field outside the lanes'
list at its default) run L at a time in one lane group (fptmpc.engine.lanes), the others
alone (:func:`fptmpc.engine.closed_loop.run_scenario`).  Grouping never changes a
scenario's bits: each result equals ``run_scenario(cfg)`` but for ``wall_time_s`` (a
lane group's wall time shared equally by its scenarios).  A group that cannot run in
lanes (a plant kernel that raises, a division the scalar kernel refuses) runs its
scenarios alone.  By default lanes run where their kernels are already compiled (in this
process or in the on-disk cache), so a batch never waits for their compile;
``FPTMPC_LANES`` turns them on everywhere or off (fptmpc.engine.lanes.lanes_mode).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.config import ScenarioConfig
from fptmpc.engine.result import ScenarioResult

#: a lane group costs about as much as L lanes however many are filled: at L = 8 a full
#: group ran at 0.61 of the scalar time per scenario, so a group holds at least
#: ceil(MIN_FILL * L) scenarios (fewer run alone)
MIN_FILL = 0.65


def run_scenarios(configs: Sequence[ScenarioConfig]) -> list[ScenarioResult]:
    """Results of ``configs`` in their order, each equal to ``run_scenario(cfg)`` bit for bit
    (``wall_time_s`` aside); scenarios of one lane key run in lane groups of L."""
    from fptmpc.engine import lanes

    configs = list(configs)
    out: list[ScenarioResult | None] = [None] * len(configs)
    groups: dict[tuple, list[int]] = {}
    mode = lanes.lanes_mode()
    if mode != "off" and len(configs) > 1:
        for i, cfg in enumerate(configs):
            key = lanes.lane_key(cfg)
            if key is not None:
                groups.setdefault(key, []).append(i)
    L = lanes.lane_count()
    for key, idxs in groups.items():
        if len(idxs) < 2 or mode == "auto" and not lanes.lanes_ready(key, configs[idxs[0]], L):
            continue
        for g in range(0, len(idxs), L):
            chunk = idxs[g:g + L]
            if len(chunk) < max(2, math.ceil(MIN_FILL * L)):  # a group costs L lanes
                continue
            try:
                results = lanes.run_lane_group([configs[i] for i in chunk], L)
            except Exception:  # noqa: BLE001 - the scenarios then run alone
                continue
            for i, res in zip(chunk, results, strict=True):
                out[i] = res
    for i, cfg in enumerate(configs):
        if out[i] is None:
            out[i] = run_scenario(cfg)
    return out  # type: ignore[return-value]
