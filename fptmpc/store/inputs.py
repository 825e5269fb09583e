"""What the store is given: the store options, the study and its scenarios.

The store does not import the study language (``fptmpc.studies``): it takes any object
with the attributes of :class:`StudyInput` and :class:`ScenarioInput` (in practice
:class:`fptmpc.studies.spec.StudySpec` and :class:`fptmpc.studies.spec.ScenarioSpec`).
The scenario id and the study fingerprint are defined here because the file records
them and a resume compares them.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from fptmpc.store.format import LEVELS

__all__ = ["StoreOptions", "StudyInput", "ScenarioInput", "scenario_id", "study_fingerprint"]


@dataclass(frozen=True)
class StoreOptions:
    """What the study file keeps (the ``[store]`` table; ``fptmpc run --store`` overrides
    ``level``).

    level : "metrics" (the scenario table only), "summary" (metrics, trajectories sampled
        every ``trajectory_step``, final ‖∇Φ‖ and iteration count per horizon, eigenvalue
        extremes) or "full" (every array at full resolution).
    trajectory_step : sample step of the summary level's trajectories [s]; None: each
        scenario's horizon step dt_h.
    float32 : store trajectories as float32 instead of float64.
    """

    level: str = "summary"
    trajectory_step: float | None = None
    float32: bool = False

    def __post_init__(self) -> None:
        if self.level not in LEVELS:
            raise ValueError(f"level: must be one of {', '.join(LEVELS)}; "
                             f"got {self.level!r}")
        ts = self.trajectory_step
        if ts is not None and (isinstance(ts, bool) or not isinstance(ts, (int, float))
                               or not 0 < ts < float("inf")):
            raise ValueError(f"trajectory_step: must be a number of seconds > 0, got {ts!r}")
        if not isinstance(self.float32, bool):
            raise ValueError(f"float32: expected true or false, got {self.float32!r}")


class ScenarioInput(Protocol):
    """One expanded scenario as the store needs it: ``index`` is its row in the scenario
    table, ``id`` the 16-hex :func:`scenario_id`, ``config`` its
    :class:`fptmpc.engine.config.ScenarioConfig` and ``config_json`` the canonical flat
    config JSON."""

    @property
    def index(self) -> int: ...
    @property
    def id(self) -> str: ...
    @property
    def name(self) -> str: ...
    @property
    def repeat(self) -> int: ...
    @property
    def config(self) -> Any: ...
    @property
    def config_json(self) -> str: ...


class StudyInput(Protocol):
    """A study as the store records it: its name, description, source path, full text,
    varied axes (dotted config paths) and default store options."""

    @property
    def name(self) -> str: ...
    @property
    def description(self) -> str: ...
    @property
    def source(self) -> str: ...
    @property
    def text(self) -> str: ...
    @property
    def axes(self) -> list[str]: ...
    @property
    def store(self) -> StoreOptions: ...


def scenario_id(config_json: str, repeat: int = 0) -> str:
    """16-hex id: sha1 of ``config_json`` (plus ``"#repeat=k"`` for repeat k > 0)."""
    text = config_json if repeat == 0 else f"{config_json}#repeat={repeat}"
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def study_fingerprint(scenarios: Sequence[ScenarioInput]) -> str:
    """sha256 hex of the ordered scenario ids: equal iff the expanded studies agree."""
    return hashlib.sha256("\n".join(s.id for s in scenarios).encode()).hexdigest()
