"""Kernels specialised to plants, compiled once per machine.

The kernels that call a plant (horizon_kernels, solver_kernels, loop_kernels) are
*templates*: ordinary modules whose plant is a module global bound in a marked
block.  For a plant, this module writes a copy of each template with that block
replaced into the kernel cache directory (fptmpc.engine.codegen) and imports it;
numba's ``cache=True`` then keeps the machine code on disk, so a second process
loads it instead of compiling.

A generated module's name carries a hash of its text, which records the source
hash of the plant's module and of the whole engine package: a changed plant,
template or package never reuses a stale kernel.  A plant whose ``derivs`` is not
importable by name from a file (defined in ``__main__`` or a notebook cell) gets
an in-memory copy compiled without the disk cache.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

from fptmpc.engine import codegen

__all__ = ["plan_kernels", "vplan_kernels", "loop_kernels", "engine_source_hash", "plant_binding",
           "kernel_variant", "ALL_METHODS", "SOLVER_FLAGS", "vloop_kernels", "kernel_features",
           "ALL_FEATURES", "FEATURE_FLAGS"]

_ENGINE_DIR = Path(__file__).resolve().parent
_BEGIN = "# >>> plant binding: generated modules replace this block"
_END = "# <<< plant binding"
_MEMO: dict[tuple, ModuleType] = {}
_ENGINE_HASH: list[str] = []


def engine_source_hash() -> str:
    """sha256 (16 hex) of every engine source file: part of every generated module's key."""
    if not _ENGINE_HASH:
        h = hashlib.sha256()
        for path in sorted(_ENGINE_DIR.glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
        _ENGINE_HASH.append(h.hexdigest()[:16])
    return _ENGINE_HASH[0]


def _template(name: str) -> str:
    return (_ENGINE_DIR / f"{name}.py").read_text()


def _bind(text: str, binding: str) -> str:
    """The template ``text`` with its binding block replaced by ``binding``."""
    i = text.index(_BEGIN)
    j = text.index(_END, i) + len(_END)
    return text[:i] + _BEGIN + "\n" + binding.rstrip() + "\n" + text[j:]


def plant_binding(derivs: Any) -> tuple[str, str] | None:
    """How a generated module imports the jitted ``derivs``: (module, attribute, source
    hash of that module), or None if it is not importable by name from a file."""
    py = getattr(derivs, "py_func", None)
    if py is None:
        raise ValueError(f"derivs: expected a numba-jitted function, got {derivs!r}")
    modname = py.__module__
    mod = sys.modules.get(modname)
    file = getattr(mod, "__file__", None)
    if modname == "__main__" or not file or getattr(mod, py.__name__, None) is not derivs:
        return None
    try:
        src = Path(file).read_bytes()
    except OSError:
        return None
    return f"{modname}:{py.__name__}", hashlib.sha256(src).hexdigest()[:16]


def _load(prefix: str, template: str, binding: str, key: str,
          injected: dict[str, Any] | None) -> ModuleType:
    """Import the template ``template`` bound by ``binding`` (cached on disk unless
    ``injected`` names objects that cannot be imported, then compiled in memory)."""
    if injected is None:
        text = _bind(_template(template), f"# key {key}\n{binding}\nCACHE = True")
        name = f"{prefix}_{codegen.source_hash(text)}"
        return codegen.load_module(name, text)
    text = _bind(_template(template), f"# key {key} (in memory)\n{binding}\nCACHE = False")
    name = f"{prefix}_mem_{codegen.source_hash(text, *map(str, map(id, injected.values())))}"
    if name in sys.modules:
        return sys.modules[name]
    module = ModuleType(name)
    module.__dict__.update(injected)
    exec(compile(text, f"<fptmpc {template} for {name}>", "exec"), module.__dict__)
    sys.modules[name] = module
    return module


def _import_line(ref: str, alias: str) -> str:
    mod, attr = ref.split(":")
    return f"from {mod} import {attr} as {alias}"


#: the solver methods a kernel module can compile, as (name, flag of the solver template)
SOLVER_FLAGS = (("fpt", "WITH_FPT"), ("anderson", "WITH_ANDERSON"), ("newton", "WITH_NEWTON"),
                ("fpt-scaled", "WITH_FPT_SCALED"), ("fpt-newton", "WITH_FPT_NEWTON"))
ALL_METHODS = tuple(name for name, _ in SOLVER_FLAGS)


def kernel_variant(methods: Any = None, certificate: bool = True) -> tuple[tuple[str, ...], bool]:
    """The normalised (methods, certificate) of a solver module: ``methods`` a collection of
    solver names (None: every kernel method; "ipopt" has no kernel and is dropped), in
    :data:`ALL_METHODS` order; ``certificate`` whether the contraction certificate is
    compiled.  A module leaves everything else out, so a study compiles only what it runs."""
    if methods is None:
        return ALL_METHODS, bool(certificate)
    wanted = set(methods)
    unknown = wanted - set(ALL_METHODS) - {"ipopt"}
    if unknown:
        raise ValueError(f"methods: unknown solver method(s) {sorted(unknown)}; expected some "
                         f"of {list(ALL_METHODS)}")
    return tuple(m for m in ALL_METHODS if m in wanted), bool(certificate)


#: the scenario features a kernel module can leave out, as (name, flag of the template):
#: "bounds" the planner's box (bounds.*; the solver template's flag), "noise" the noise
#: and disturbance signals (noise.*, disturbance.*), "mpc-hold" controller.kind = "mpc-hold"
FEATURE_FLAGS = (("bounds", "WITH_BOX"), ("noise", "WITH_SIGNALS"), ("mpc-hold", "WITH_HOLD"))
ALL_FEATURES = tuple(name for name, _ in FEATURE_FLAGS)
_SOLVER_FEATURES = ("bounds",)


def kernel_features(features: Any = None) -> tuple[str, ...]:
    """The normalised features of a kernel module: ``features`` a collection of
    :data:`ALL_FEATURES` names (None: all), in that order.  A module compiled without a
    feature refuses to run it (the solver answers STATUS_FAILED for a box, the loop kernels
    raise ValueError), so a config must get a module with every feature it uses
    (fptmpc.engine.closed_loop.kernel_variant_of)."""
    if features is None:
        return ALL_FEATURES
    wanted = set(features)
    unknown = wanted - set(ALL_FEATURES)
    if unknown:
        raise ValueError(f"features: unknown kernel feature(s) {sorted(unknown)}; expected "
                         f"some of {list(ALL_FEATURES)}")
    return tuple(f for f in ALL_FEATURES if f in wanted)


def _flags(variant: tuple[tuple[str, ...], bool], features: tuple[str, ...] = ALL_FEATURES,
           names: tuple[str, ...] = _SOLVER_FEATURES) -> str:
    methods, cert = variant
    lines = [f"{flag} = {int(name in methods)}" for name, flag in SOLVER_FLAGS]
    lines.append(f"WITH_CERTIFICATE = {int(cert)}")
    return "\n".join(lines + _feature_lines(features, names))


def _feature_lines(features: tuple[str, ...], names: tuple[str, ...]) -> list[str]:
    return [f"{flag} = {int(name in features)}" for name, flag in FEATURE_FLAGS
            if name in names]


def plan_kernels(derivs: Any, methods: Any = None, certificate: bool = True,
                 features: Any = None) -> ModuleType:
    """The horizon and solver kernels of one plant (a generated solver_kernels module;
    its globals include the plant's ``evaluate``, ``objective``, ``constraints`` and
    ``cost_gradient``).  ``methods``/``certificate`` (:func:`kernel_variant`): the solver
    methods its ``solve`` compiles (default all); a left-out method returns STATUS_FAILED.
    ``features`` (:func:`kernel_features`, default all): without "bounds" ``solve_box``
    refuses a box (STATUS_FAILED); the other features do not concern the solver."""
    variant = kernel_variant(methods, certificate)
    feats = tuple(f for f in kernel_features(features) if f in _SOLVER_FEATURES)
    memo = ("plan", derivs, variant, feats)
    if memo in _MEMO:
        return _MEMO[memo]
    ref = plant_binding(derivs)
    eh = engine_source_hash()
    flags = _flags(variant, feats)
    if ref is None:
        hk = _load("fptmpc_hk", "horizon_kernels", "", f"engine {eh}", {"derivs": derivs})
        sk = _load("fptmpc_sk", "solver_kernels", flags, f"engine {eh}",
                   {n: getattr(hk, n) for n in _SOLVER_NAMES})
    else:
        key = f"engine {eh}; plant {ref[0]} {ref[1]}"
        hk = _load("fptmpc_hk", "horizon_kernels", _import_line(ref[0], "derivs"), key, None)
        sk = _load("fptmpc_sk", "solver_kernels", _solver_binding(hk.__name__) + "\n" + flags,
                   key, None)
    _MEMO[memo] = sk
    return sk


#: what the solver template takes from a horizon-kernel module (d = 1 or d > 1)
_SOLVER_NAMES = ("BANDWIDTH", "DOF", "band_ldlt", "constraints", "convexify",
                 "cost_gradient", "evaluate", "objective")


def _solver_binding(module: str) -> str:
    return f"from {module} import (\n" + "".join(f"    {n},\n" for n in _SOLVER_NAMES) + ")"


def vplan_kernels(vf: Any, vderivs: Any, d: int, methods: Any = None,
                  certificate: bool = True) -> ModuleType:
    """The horizon and solver kernels of a plant with d > 1 coordinates: the solver
    template (fptmpc.engine.solver_kernels) bound to the d > 1 horizon template
    (fptmpc.engine.vhorizon_kernels) of the plant's jitted ``vf`` and ``vderivs``, with
    the block size DOF = d a compile-time constant.  The generated module's ``solve``,
    ``evaluate``, ``objective``, ``constraints`` take x1, x2 of shape (d,), xn (N−2, d),
    z (3d(N−2),) and the per-coordinate cost vector (fptmpc.engine.costs.VCOST_FIELDS).
    ``methods``/``certificate``: what its ``solve`` compiles (:func:`kernel_variant`)."""
    d = int(d)
    if d < 2:
        raise ValueError(f"d: vplan_kernels is for plants with d >= 2 coordinates, got {d}")
    variant = kernel_variant(methods, certificate)
    flags = _flags(variant)
    memo = ("vplan", vf, vderivs, d, variant)
    if memo in _MEMO:
        return _MEMO[memo]
    refs = [plant_binding(fn) for fn in (vf, vderivs)]
    eh = engine_source_hash()
    if any(r is None for r in refs):
        hk = _load("fptmpc_vhk", "vhorizon_kernels", f"DOF = {d}", f"engine {eh}; d {d}",
                   {"vf": vf, "vderivs": vderivs, "DOF": d})
        sk = _load("fptmpc_vsk", "solver_kernels", flags, f"engine {eh}; d {d}",
                   {n: getattr(hk, n) for n in _SOLVER_NAMES})
    else:
        key = f"engine {eh}; d {d}; plant " + "; ".join(f"{r[0]} {r[1]}" for r in refs)
        lines = [_import_line(refs[0][0], "vf"), _import_line(refs[1][0], "vderivs"),
                 f"DOF = {d}"]
        hk = _load("fptmpc_vhk", "vhorizon_kernels", "\n".join(lines), key, None)
        sk = _load("fptmpc_vsk", "solver_kernels", _solver_binding(hk.__name__) + "\n" + flags,
                   key, None)
    _MEMO[memo] = sk
    return sk


def loop_kernels(gen_derivs: Any, approx_derivs: Any, exact_derivs: Any, methods: Any = None,
                 certificate: bool = True, features: Any = None) -> ModuleType:
    """The controller, plant stepping and whole-scenario kernels for one triple of plants
    (generator, approximate, exact): a generated loop_kernels module whose horizon solver
    compiles ``methods``/``certificate`` only (:func:`kernel_variant`; default all), with
    the scenario ``features`` (:func:`kernel_features`; default all): a kernel asked to run
    a feature it was compiled without raises ValueError."""
    variant = kernel_variant(methods, certificate)
    feats = kernel_features(features)
    memo = ("loop", gen_derivs, approx_derivs, exact_derivs, variant, feats)
    if memo in _MEMO:
        return _MEMO[memo]
    sk = plan_kernels(gen_derivs, *variant, feats)
    loop_flags = "\n".join(_feature_lines(feats, tuple(n for n in ALL_FEATURES
                                                         if n not in _SOLVER_FEATURES)))
    refs = [plant_binding(d) for d in (gen_derivs, approx_derivs, exact_derivs)]
    eh = engine_source_hash()
    aliases = ("gen_derivs", "approx_derivs", "exact_derivs")
    if any(r is None for r in refs) or sk.__name__.startswith("fptmpc_sk_mem"):
        injected = dict(zip(aliases, (gen_derivs, approx_derivs, exact_derivs), strict=True))
        injected.update(solve=sk.solve, constraints=sk.constraints, evaluate=sk.evaluate,
                        solve_box=sk.solve_box)
        injected["WITH_BOX"] = sk.WITH_BOX
        module = _load("fptmpc_lk", "loop_kernels", loop_flags, f"engine {eh}", injected)
    else:
        key = f"engine {eh}; plants " + "; ".join(f"{r[0]} {r[1]}" for r in refs)
        lines = [_import_line(r[0], a) for r, a in zip(refs, aliases, strict=True)]
        lines.append(f"from {sk.__name__} import WITH_BOX, constraints, evaluate, solve, "
                     f"solve_box")
        module = _load("fptmpc_lk", "loop_kernels", "\n".join(lines + [loop_flags]), key,
                       None)
    _MEMO[memo] = module
    return module


def vloop_kernels(approx_affine: Any, exact_vf: Any, gen_vf: Any) -> ModuleType:
    """The d > 1 controller, plant step and tracking kernels (the template
    fptmpc.engine.vloop_kernels) for the approximate model's jitted ``affine``, the exact
    plant's ``vf`` and the generator's ``vf``: cached on disk like the d = 1 kernels when
    the three are importable by name, else compiled in memory."""
    memo = ("vloop", approx_affine, exact_vf, gen_vf)
    if memo in _MEMO:
        return _MEMO[memo]
    fns = (approx_affine, exact_vf, gen_vf)
    aliases = ("approx_affine", "exact_vf", "gen_vf")
    refs = [plant_binding(fn) for fn in fns]
    eh = engine_source_hash()
    if any(r is None for r in refs):
        module = _load("fptmpc_vlk", "vloop_kernels", "", f"engine {eh}",
                       dict(zip(aliases, fns, strict=True)))
    else:
        key = f"engine {eh}; plants " + "; ".join(f"{r[0]} {r[1]}" for r in refs)
        lines = [_import_line(r[0], a) for r, a in zip(refs, aliases, strict=True)]
        module = _load("fptmpc_vlk", "vloop_kernels", "\n".join(lines), key, None)
    _MEMO[memo] = module
    return module
