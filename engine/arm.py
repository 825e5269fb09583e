"""A two-link planar arm (2 coordinates, 2 joint torques): the worked example of a
hand-written plant with several coordinates, kind ``"arm2"``.

    M(q) q̈ + C(q, q̇) q̇ + G(q) + D q̇ = τ,    q̈ = f(q, q̇, τ) = M(q)⁻¹ (τ − C q̇ − G − D q̇)

q1 [rad] is the angle of link 1 from the horizontal, q2 [rad] the angle of link 2
relative to link 1; gravity g acts along −y; τ1, τ2 [N m] are the joint torques; links
i = 1, 2 have mass m_i, length l_i, centre of mass at lc_i from its joint, inertia I_i
about its centre of mass and viscous joint friction b_i::

    M11 = I1 + I2 + m1 lc1² + m2 (l1² + lc2² + 2 l1 lc2 cos q2)
    M12 = I2 + m2 (lc2² + l1 lc2 cos q2),      M22 = I2 + m2 lc2²
    C q̇ = h (−2 q̇1 q̇2 − q̇2², q̇1²),          h = m2 l1 lc2 sin q2
    G   = ((m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2), m2 lc2 g cos(q1 + q2))
    D   = diag(b1, b2)

(l2 only places the end effector; the dynamics do not use it.)  f is written out with
the 2 × 2 inverse of M; its partials are derived once by SymPy from these lines
(:mod:`fptmpc.engine.vector_codegen`, exact, no finite differences) and cached like an
expression plant's, on first use of ``vf``/``vderivs``/``affine``.  The arm is affine in
τ (``affine`` gives a = f(q, q̇, 0), B = M(q)⁻¹).
"""

from __future__ import annotations

import threading
from typing import Any, ClassVar

from fptmpc.engine import registry
from fptmpc.engine.expression_tree import parse_expression
from fptmpc.engine.registry import Param
from fptmpc.engine.vector_plants import VectorPlant, _LazyVector

__all__ = ["TwoLinkArm", "ARM_EQUATIONS"]


def _equations() -> tuple[str, str]:
    m11 = "(I1 + I2 + m1*lc1**2 + m2*(l1**2 + lc2**2 + 2*l1*lc2*cos(q2)))"
    m12 = "(I2 + m2*(lc2**2 + l1*lc2*cos(q2)))"
    m22 = "(I2 + m2*lc2**2)"
    h = "(m2*l1*lc2*sin(q2))"
    r1 = (f"(tau1 + {h}*(2*q1_dot*q2_dot + q2_dot**2) - (m1*lc1 + m2*l1)*g*cos(q1) "
          f"- m2*lc2*g*cos(q1 + q2) - b1*q1_dot)")
    r2 = f"(tau2 - {h}*q1_dot**2 - m2*lc2*g*cos(q1 + q2) - b2*q2_dot)"
    det = f"({m11}*{m22} - {m12}**2)"
    return (f"({m22}*{r1} - {m12}*{r2})/{det}", f"({m11}*{r2} - {m12}*{r1})/{det}")


#: f1, f2 of the arm in the expression language (names as in TwoLinkArm.PARAMS)
ARM_EQUATIONS: tuple[str, str] = _equations()


class TwoLinkArm(VectorPlant):
    """Two-link planar arm q̈ = M(q)⁻¹(τ − C(q, q̇) q̇ − G(q) − D q̇) (module docstring).

    Coordinates q1, q2 [rad], inputs tau1, tau2 [N m]; defaults: two uniform 1 m, 1 kg
    links (I = m l²/12), g = 9.81 m/s², b = 0.1 N m s/rad."""

    kind: ClassVar[str] = "arm2"
    COORDS = ("q1", "q2")
    INPUTS = ("tau1", "tau2")
    UNITS = {"q1": "rad", "q2": "rad", "tau1": "N m", "tau2": "N m"}
    PARAMS = (
        Param("m1", 1.0, "kg", "mass of link 1", lo=0.0, lo_open=True),
        Param("m2", 1.0, "kg", "mass of link 2", lo=0.0, lo_open=True),
        Param("l1", 1.0, "m", "length of link 1", lo=0.0, lo_open=True),
        Param("l2", 1.0, "m", "length of link 2 (end effector only)", lo=0.0, lo_open=True),
        Param("lc1", 0.5, "m", "joint 1 to the centre of mass of link 1", lo=0.0),
        Param("lc2", 0.5, "m", "joint 2 to the centre of mass of link 2", lo=0.0),
        Param("I1", 1.0 / 12.0, "kg m^2", "inertia of link 1 about its centre of mass",
              lo=0.0, lo_open=True),
        Param("I2", 1.0 / 12.0, "kg m^2", "inertia of link 2 about its centre of mass",
              lo=0.0, lo_open=True),
        Param("g", 9.81, "m/s^2", "gravity (along -y)", lo=0.0),
        Param("b1", 0.1, "N m s/rad", "viscous friction of joint 1", lo=0.0),
        Param("b2", 0.1, "N m s/rad", "viscous friction of joint 2", lo=0.0),
    )
    is_affine = True
    vf = _LazyVector("vf")
    vderivs = _LazyVector("vderivs")
    affine = _LazyVector("affine")
    _module: ClassVar[Any] = None
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, **params: float) -> None:
        super().__init__(**params)

    @classmethod
    def expression_source(cls) -> tuple[tuple[tuple, ...], tuple[str, ...]]:
        """The trees of :data:`ARM_EQUATIONS` and the parameter names in θ's order (what
        method "ipopt" builds its CasADi f from; the generated ``vf`` calls ``math``)."""
        return (tuple(parse_expression(t).tree for t in ARM_EQUATIONS),
                tuple(p.name for p in TwoLinkArm.PARAMS))

    @classmethod
    def _vector_module(cls) -> Any:
        with cls._lock:
            if TwoLinkArm._module is None:
                from fptmpc.engine.vector_codegen import vector_module

                exprs = tuple(parse_expression(t) for t in ARM_EQUATIONS)
                names = tuple(p.name for p in TwoLinkArm.PARAMS)   # theta's order
                TwoLinkArm._module = vector_module(exprs, TwoLinkArm.COORDS,
                                                   ("q1_dot", "q2_dot"), TwoLinkArm.INPUTS,
                                                   names)
        return TwoLinkArm._module


registry._builtin("arm2", TwoLinkArm)
