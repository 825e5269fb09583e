"""``lane_select(c, a, b)``: ``a if c else b`` as one LLVM ``select``, for the lane blocks.

numba lowers a conditional expression to branches; a branch splits the basic block, and
LLVM's SLP vectorizer packs only within a block, so the L copies of a lane block stop
packing at every ``x if c else y``.  fptmpc.engine.lane_expand rewrites the conditional
expressions of lane blocks into this intrinsic: both values are computed (they are pure
and already at hand in the lanes kernels) and one of them is chosen, bit for bit the value
the branch would give (the same unification of the two types as numba's).
"""

from __future__ import annotations

from typing import Any

from numba.core import types
from numba.extending import intrinsic

__all__ = ["lane_select"]


@intrinsic
def lane_select(typingctx: Any, cond: Any, a: Any, b: Any) -> Any:
    """``a if cond else b`` without a branch; ``cond`` a boolean, a and b numbers or
    booleans (unified as numba unifies the arms of a conditional expression)."""
    if not isinstance(cond, types.Boolean):
        return None
    ty = typingctx.unify_types(a, b)
    if isinstance(ty, types.Literal):
        ty = ty.literal_type
    if not isinstance(ty, (types.Number, types.Boolean)):
        return None
    sig = ty(cond, a, b)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        c, x, y = args
        x = context.cast(builder, x, signature.args[1], signature.return_type)
        y = context.cast(builder, y, signature.args[2], signature.return_type)
        return builder.select(c, x, y)

    return sig, codegen
