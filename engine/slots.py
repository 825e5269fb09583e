"""Named slots of the kernels' packed parameter vectors, generated from the field
declarations (fptmpc.engine.config: each declaration's ``slot``).

The cost vector ``cp`` holds one float per CostConfig field that declares a slot, in
declaration order: ``cp[C_KIND]`` (0 tamed, 1 power), ``cp[C_A_X]``, ``cp[C_ALPHA_X]``,
``cp[C_B_X]``, ``cp[C_A_U]``, ``cp[C_ALPHA_U]``, ``cp[C_B_U]``, ``cp[C_M]``, ``cp[C_W]``,
``cp[C_B_TERMINAL]``.  Kernels import the names; numba reads them as compile-time
constants (the kernel cache key covers this package's sources, so a changed layout
never reuses a stale kernel).
"""

from __future__ import annotations

from fptmpc.engine.config import CostConfig
from fptmpc.engine.fields import declared_fields, slots_of

#: slot name -> index in the cost vector
COST_SLOTS: dict[str, int] = slots_of(CostConfig)
#: CostConfig field name of each cost-vector entry, in slot order
COST_FIELDS: tuple[str, ...] = tuple(name for name, d in declared_fields(CostConfig)
                                     if d.slot is not None)
#: length of the cost vector
N_COST = len(COST_SLOTS)

globals().update(COST_SLOTS)

__all__ = ["COST_SLOTS", "COST_FIELDS", "N_COST", *COST_SLOTS]
