"""IPOPT (through CasADi) on the horizon NLP: a reference planner for the same problem.

The NLP is the one every engine solver works on (docs/method.md §2): unknowns
w = (x_3, u_1, x_4, u_2, …), cost Σ (B_x + B_T[last]) h_q(x^N − x) + Σ B_u h_u(u) and the
equality constraints g_i = Δt²·f(x_i, v_i, u_i) − (x_{i+2} − 2x_{i+1} + x_i) = 0.  The
plant's f is built on CasADi symbols from its expressions (expression plants, the two-link
arm) or traced by calling the Python body of its jitted ``derivs``/``vf`` on them, so
CasADi's automatic differentiation (not the engine's hand-written derivatives) gives
IPOPT its exact gradients and Hessians.  CasADi's Lagrangian is f + λᵀg, the engine's
Φ = cost + Σ λ_i g_i, so IPOPT's ``lam_g`` are the engine's λ.
IPOPT starts from the same (x, u) as the engine; its first multipliers are its own
least-squares estimate (a start at λ = 0, the engine's, made it fail on the paper's
N = 1000 horizon: restoration failed after 27 s, against 15 iterations and 0.08 s).

A solver is built once per process for each (plant function, number of plant parameters,
N, cost kind, IPOPT tolerance and budget, history on/off) and reused for every horizon:
the boundary values, the nominal, Δt, the plant parameters and the cost parameters are
NLP parameters, not constants.  A solve writes its inputs into numpy arrays bound once to
the solver's CasADi FunctionBuffer and reads x and λ from two more (:class:`_Call`): no CasADi
matrix is made per horizon; only IPOPT's return status and iteration count come from its stats.
With the history on, the iteration callback copies each iterate's bytes into a table and
fptmpc.engine.solvers computes ‖∇Φ‖ of all rows in one kernel call after the solve.
CasADi is an optional extra; without it every entry point raises :class:`IpoptUnavailable`
whose message says ``pip install 'fptmpc[ipopt]'``.
"""

from __future__ import annotations

import importlib
import importlib.util
import threading
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from fptmpc.engine.slots import COST_SLOTS

__all__ = ["IpoptUnavailable", "INSTALL_HINT", "available", "require_casadi", "IpoptHorizon",
           "ipopt_for", "IpoptResult", "VectorIpoptHorizon", "vipopt_for", "casadi_vf"]

INSTALL_HINT = "pip install 'fptmpc[ipopt]'"

#: the engine's cost-vector entries the CasADi NLP takes as parameters, in its order
#: (the kind selects the NLP's form; w only softens the engine's h', h'')
_CASADI_COST = ("C_A_X", "C_ALPHA_X", "C_B_X", "C_A_U", "C_ALPHA_U", "C_B_U", "C_M",
                "C_B_TERMINAL")
_CASADI_COST_INDEX = np.array([COST_SLOTS[name] for name in _CASADI_COST])


class IpoptUnavailable(ImportError):
    """The optional CasADi/IPOPT extra is not installed (message: how to install it)."""


def available() -> bool:
    """True if CasADi can be imported (checked without importing it)."""
    try:
        return importlib.util.find_spec("casadi") is not None
    except (ImportError, ValueError):
        return False


def require_casadi() -> Any:
    """The ``casadi`` module, or :class:`IpoptUnavailable` with the install command."""
    try:
        return importlib.import_module("casadi")
    except ImportError as exc:
        raise IpoptUnavailable(
            f"method 'ipopt' needs CasADi, which is not installed ({exc}); install the "
            f"optional extra: {INSTALL_HINT}") from None


@dataclass
class IpoptResult:
    """One IPOPT solve: z interleaved like the engine's (x, u, λ), IPOPT's own return
    status and iteration count, its wall time [s], and (if recorded) the iterates'
    (x, u, λ) as rows of ``iterates`` (iterations + 1, 3n)."""

    z: np.ndarray
    return_status: str
    success: bool
    iterations: int
    t_wall: float
    iterates: np.ndarray | None


def _h(ca: Any, e: Any, kind: float, A: Any, alpha: Any, M: Any) -> Any:
    z = ca.fabs(e) / A
    if kind == 0.0:
        return ca.log1p(M * z**alpha)
    return z**alpha


def _casadi_functions(ca: Any) -> dict[str, Any]:
    """CasADi's counterparts of the expression functions (fptmpc.engine.expression_tree)."""
    return {"sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos,
            "atan": ca.atan, "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh,
            "exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "abs": ca.fabs, "sign": ca.sign,
            "atan2": ca.atan2, "min": ca.fmin, "max": ca.fmax}


def _expression_f(ca: Any, text: str, names: tuple[str, ...], sx: Any, sv: Any, su: Any,
                  sth: Any) -> Any:
    """An expression plant's f on CasADi symbols, built from its validated tree (the same
    whitelist as its numba kernel; θ ordered as the kernel's ``names``)."""
    from fptmpc.engine.expression_tree import parse_expression

    var = {"x": sx, "v": sv, "u": su}
    par = {name: sth[i] for i, name in enumerate(names)}
    return _casadi_tree(ca, parse_expression(text).tree, var, par)


def _casadi_tree(ca: Any, tree: tuple, var: dict[str, Any], par: dict[str, Any]) -> Any:
    """A validated expression tree (fptmpc.engine.expression_tree) on CasADi symbols: its
    variables and parameters by name from ``var`` and ``par`` (a name is looked up in
    ``var`` first, whatever its tag)."""
    fns = _casadi_functions(ca)
    names = {**par, **var}

    def build(node: tuple) -> Any:
        tag = node[0]
        if tag == "n":
            return node[1]
        if tag in ("var", "par"):
            return names[node[1]]
        if tag == "neg":
            return -build(node[1])
        if tag == "fn":
            return fns[node[1]](*(build(a) for a in node[2]))
        a, b = build(node[1]), build(node[2])
        return {"+": lambda: a + b, "-": lambda: a - b, "*": lambda: a * b,
                "/": lambda: a / b, "**": lambda: a ** b}[tag]()

    return build(tree)


def _traced_plant(ca: Any, derivs: Any, n_theta: int) -> Any:
    """The plant's f(x, v, u, θ) as a CasADi Function and checked against the jitted plant
    at a few points.  An expression plant's f is built from its expression; any other
    plant's is traced from the Python body of its jitted ``derivs`` (a body CasADi cannot
    follow — ``math.sin`` turns a symbol into NaN — is refused by name)."""
    py = getattr(derivs, "py_func", None)
    if py is None:
        raise ValueError(f"derivs: expected a numba-jitted plant function, got {derivs!r}")
    name = f"{py.__module__}.{py.__qualname__}"
    sx, sv, su = ca.SX.sym("x"), ca.SX.sym("v"), ca.SX.sym("u")
    sth = ca.SX.sym("theta", n_theta)
    glb = getattr(py, "__globals__", {})
    expression = glb.get("EXPRESSION") if "PARAMS" in glb else None
    why = ""
    try:
        with warnings.catch_warnings():
            # numpy functions on CasADi symbols (np.sin in a plant) work; CasADi announces a
            # future change of that behaviour once per process
            warnings.simplefilter("ignore", FutureWarning)
            if isinstance(expression, str):
                body = _expression_f(ca, expression, tuple(glb["PARAMS"]), sx, sv, su, sth)
            else:
                body = py(sx, sv, su, sth)[0]
            f = ca.Function("fptmpc_plant", [sx, sv, su, sth], [body])
        theta = np.linspace(0.8, 1.3, n_theta)
        compared = 0
        for x, v, u in ((0.3, -0.7, 2.0), (-0.45, 1.1, -3.0), (0.05, 0.2, 0.5),
                        (0.7, 0.4, 1.5)):
            want = float(derivs(x, v, u, theta)[0])
            got = float(f(x, v, u, theta))
            if not np.isfinite(want):  # outside the plant's domain (log(x) at x < 0)
                continue
            compared += 1
            if not (np.isfinite(got) and abs(got - want) <= 1e-9 * max(1.0, abs(want))):
                why = (f"the traced f({x}, {v}, {u}) = {got!r} differs from the plant's "
                       f"{want!r}")
                break
        if not why and not compared:
            why = "the plant's f is not finite at any of the check points"
    except Exception as exc:  # noqa: BLE001 - a plant body CasADi cannot trace
        why = f"{type(exc).__name__}: {exc}"
    if why:
        raise ValueError(
            f"generator plant: its derivs ({name}) cannot be evaluated on CasADi symbols "
            f"({why}); method 'ipopt' needs a plant written with arithmetic operators and "
            f"numpy functions CasADi knows (np.sin, np.exp, …; math.* functions turn "
            f"symbols into NaN)")
    return f


_ZERO = bytes(8)  # one float64 0.0: the iteration callback's "go on"


class _History:
    """CasADi iteration callback that copies every IPOPT iterate (w, then λ) into a
    preallocated table (built lazily: the class derives from casadi.Callback).  It takes
    CasADi's raw buffers (``eval_buffer``): one byte copy of x and one of λ per iterate,
    no CasADi matrix and no numpy call; ‖∇Φ‖ of the rows is computed after the solve."""

    @staticmethod
    def make(ca: Any, nw: int, ng: int, rows: int) -> Any:
        class History(ca.Callback):
            def __init__(self) -> None:
                ca.Callback.__init__(self)
                self.table = np.empty((rows, nw + ng))
                self.count = 0
                self._flat = memoryview(self.table).cast("B")
                self._row, self._nx = 8 * (nw + ng), 8 * nw
                self.construct("fptmpc_ipopt_history", {})

            def get_n_in(self) -> int:
                return ca.nlpsol_n_out()

            def get_n_out(self) -> int:
                return 1

            def get_name_in(self, i: int) -> str:
                return ca.nlpsol_out(i)

            def get_name_out(self, i: int) -> str:
                return "ret"

            def get_sparsity_in(self, i: int) -> Any:
                name = ca.nlpsol_out(i)
                if name == "f":
                    return ca.Sparsity.scalar()
                if name in ("x", "lam_x"):
                    return ca.Sparsity.dense(nw)
                if name in ("g", "lam_g"):
                    return ca.Sparsity.dense(ng)
                return ca.Sparsity(0, 0)

            def has_eval_buffer(self) -> bool:
                return True

            def eval_buffer(self, arg: tuple, res: tuple) -> int:
                k = self.count
                if k < rows:
                    o = k * self._row
                    self._flat[o:o + self._nx] = arg[0]  # x
                    self._flat[o + self._nx:o + self._row] = arg[4]  # lam_g
                res[0][:] = _ZERO
                self.count = k + 1
                return 0

        return History()


def _ipopt_options(tol: float, max_iter: int, warm: bool) -> dict[str, Any]:
    """nlpsol options of the horizon NLP; ``warm``: IPOPT starts from the given
    multipliers (its warm_start_init_point) instead of its least-squares estimate."""
    opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.tol": float(tol), "ipopt.max_iter": int(max_iter),
                            # no multipliers of the parameters: d/dα |e|^α = |e|^α ln|e|
                            # is NaN at e = 0 (the start, x = nominal)
                            "calc_lam_p": False,
                            # box bounds exactly as given (IPOPT relaxes them by 1e-8)
                            "ipopt.bound_relax_factor": 0.0}
    if warm:
        opts.update({"ipopt.warm_start_init_point": "yes",
                     "ipopt.warm_start_bound_push": 1e-9,
                     "ipopt.warm_start_mult_bound_push": 1e-9})
    return opts


class _Call:
    """One nlpsol and its CasADi FunctionBuffer bound once to numpy arrays: a solve writes
    the start and parameters into ``x0``, ``p`` (and the box into ``lbx``/``ubx``, the
    multipliers into ``lam_g0``), runs, and reads ``x``, ``lam_g``; no CasADi matrix is
    made and nothing is allocated per call.  Unset inputs hold nlpsol's defaults: no box
    (±inf), g = 0 (lbg = ubg = 0), zero starting multipliers."""

    def __init__(self, ca: Any, name: str, nlp: dict[str, Any], opts: dict[str, Any],
                 nw: int, ng: int, n_p: int) -> None:
        self.solver = ca.nlpsol(name, "ipopt", nlp, opts)  # the buffer needs it alive
        self.buffer, self._eval = self.solver.buffer()
        self.x0, self.p = np.zeros(nw), np.zeros(n_p)
        self.lbx, self.ubx = np.full(nw, -np.inf), np.full(nw, np.inf)
        self.lbg, self.ubg = np.zeros(ng), np.zeros(ng)
        self.lam_x0, self.lam_g0 = np.zeros(nw), np.zeros(ng)
        self.x, self.lam_g = np.zeros(nw), np.zeros(ng)
        for i, arg in enumerate(ca.nlpsol_in()):
            self.buffer.set_arg(i, memoryview(getattr(self, arg)))
        outs = ca.nlpsol_out()
        self.buffer.set_res(outs.index("x"), memoryview(self.x))
        self.buffer.set_res(outs.index("lam_g"), memoryview(self.lam_g))
        self._boxed = False

    def box(self, lo: np.ndarray | None, hi: np.ndarray | None, n: int, d: int) -> None:
        """The bounds lbx/ubx on w = (q, u) blocks of d from the box lo, hi in z's layout
        (None: none)."""
        if lo is None or hi is None:
            if self._boxed:
                self.lbx[:], self.ubx[:] = -np.inf, np.inf
                self._boxed = False
            return
        self.lbx[:] = np.asarray(lo).reshape(n, 3, d)[:, :2].ravel()
        self.ubx[:] = np.asarray(hi).reshape(n, 3, d)[:, :2].ravel()
        self._boxed = True

    def __call__(self) -> tuple[str, bool, int, float]:
        """Solve: (IPOPT's return status, success, iteration count, wall time [s])."""
        t0 = time.perf_counter()
        self._eval()
        wall = time.perf_counter() - t0
        stats = self.buffer.stats()
        return (str(stats.get("return_status", "unknown")), bool(stats.get("success", False)),
                int(stats.get("iter_count", 0)), wall)


class _HorizonNLP:
    """What the d = 1 and d > 1 IPOPT planners share: the symbolic NLP (unknowns w, cost,
    constraints g = 0, parameters p), its nlpsol solvers (built on first use: the cold
    one, and the one that starts from given multipliers), each called through a
    :class:`_Call`.

    The IPOPT options are :func:`_ipopt_options`.  The iteration callback (``history``)
    is attached only when the ‖∇Φ‖ history is asked for: without it IPOPT never calls
    back into Python during a solve.
    """

    def _setup(self, ca: Any, name: str, nlp: dict[str, Any], nw: int, ng: int, tol: float,
               max_iter: int, history: bool) -> None:
        self._ca, self._name, self._nlp = ca, name, nlp
        self._nw, self._ng, self._np = int(nw), int(ng), int(nlp["p"].numel())
        self._tol, self._max_iter = float(tol), int(max_iter)
        self._history = _History.make(ca, nw, ng, int(max_iter) + 1) if history else None
        self._calls: dict[bool, _Call] = {}
        self._call_for(False)
        # one solve at a time: a solve's inputs, IPOPT's memory and the history table are
        # shared by every caller of this process's solver
        self._lock = threading.Lock()

    def _call_for(self, warm: bool) -> _Call:
        call = self._calls.get(warm)
        if call is None:
            opts = _ipopt_options(self._tol, self._max_iter, warm)
            if self._history is not None:
                opts["iteration_callback"] = self._history
            call = self._calls[warm] = _Call(self._ca, self._name + ("_warm" if warm else ""),
                                             self._nlp, opts, self._nw, self._ng, self._np)
        return call

    def _run(self, call: _Call) -> tuple[str, bool, int, float]:
        """One solve of ``call`` (its inputs written by the caller): (return status,
        success, iterations, wall time [s])."""
        if self._history is not None:
            self._history.count = 0
        return call()

    def _recorded(self) -> np.ndarray | None:
        """The iterates' (w, λ) rows the callback recorded in the last solve (or None)."""
        if self._history is None:
            return None
        rows = min(self._history.count, self._history.table.shape[0])
        return self._history.table[:rows]


class IpoptHorizon(_HorizonNLP):
    """IPOPT built once for horizons of N grid points of one plant function and cost kind.

    derivs : the plant's jitted ``derivs`` (its Python body is traced on CasADi symbols);
    n_theta : number of plant parameters; cost_kind : 0 tamed, 1 power; tol, max_iter :
    IPOPT's ``tol`` and ``max_iter``; history : record every iterate (an iteration
    callback; off for timing).
    """

    def __init__(self, derivs: Any, n_theta: int, N: int, cost_kind: float, tol: float,
                 max_iter: int, history: bool = True) -> None:
        ca = require_casadi()
        n = N - 2
        self.n = n
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", n)
        x1, x2, dt = ca.SX.sym("x1"), ca.SX.sym("x2"), ca.SX.sym("dt")
        xn = ca.SX.sym("xn", n)
        th = ca.SX.sym("theta", n_theta)
        cp = ca.SX.sym("cost", len(_CASADI_COST))  # the engine's cost slots _CASADI_COST
        A_x, al_x, B_x, A_u, al_u, B_u, M, B_T = (cp[i] for i in range(len(_CASADI_COST)))
        f = _traced_plant(ca, derivs, n_theta)
        f_cost = 0
        grid = [x1, x2] + [x[j] for j in range(n)]
        g = []
        for i in range(n):
            xa, xb, xc = grid[i], grid[i + 1], grid[i + 2]
            g.append(dt * dt * f(xa, (xb - xa) / dt, u[i], th) - (xc - 2 * xb + xa))
            wq = B_x + (B_T if i == n - 1 else 0)
            f_cost += wq * _h(ca, xn[i] - x[i], cost_kind, A_x, al_x, M)
            f_cost += B_u * _h(ca, u[i], cost_kind, A_u, al_u, M)
        w = ca.vertcat(*[ca.vertcat(x[j], u[j]) for j in range(n)])
        p = ca.vertcat(x1, x2, dt, xn, th, cp)
        self._setup(ca, "fptmpc_ipopt", {"x": w, "f": f_cost, "g": ca.vertcat(*g), "p": p},
                    2 * n, n, tol, max_iter, history)
        self._n_theta = n_theta

    def solve(self, z0: np.ndarray, x1: float, x2: float, xn: np.ndarray, cp: np.ndarray,
              th: np.ndarray, dt: float, lo: np.ndarray | None = None,
              hi: np.ndarray | None = None, warm: bool = False) -> IpoptResult:
        """Solve from the (x, u) of the interleaved z0 (3n,) (``warm``: and from its λ as
        IPOPT's starting multipliers); cp is the engine's cost vector
        (fptmpc.engine.costs.COST_LAYOUT), th the plant's theta; lo, hi (3n,) the box in
        z's layout (IPOPT's native bounds lbx/ubx; None: none)."""
        with self._lock:
            return self._solve(z0, x1, x2, xn, cp, th, dt, lo, hi, warm)

    def _solve(self, z0: np.ndarray, x1: float, x2: float, xn: np.ndarray, cp: np.ndarray,
               th: np.ndarray, dt: float, lo: np.ndarray | None, hi: np.ndarray | None,
               warm: bool) -> IpoptResult:
        n, nt = self.n, self._n_theta
        call = self._call_for(warm)
        p = call.p
        p[0], p[1], p[2] = x1, x2, dt
        p[3:3 + n] = xn
        p[3 + n:3 + n + nt] = th
        p[3 + n + nt:] = cp[_CASADI_COST_INDEX]
        w0 = call.x0
        w0[0::2] = z0[0::3]
        w0[1::2] = z0[1::3]
        if warm:
            call.lam_g0[:] = z0[2::3]
        call.box(lo, hi, n, 1)
        status, success, iters, wall = self._run(call)
        z = np.empty(3 * n)
        w = call.x
        z[0::3], z[1::3], z[2::3] = w[0::2], w[1::2], call.lam_g
        iterates = None
        tab = self._recorded()
        if tab is not None:
            rows = tab.shape[0]
            iterates = np.empty((rows, 3 * n))
            iterates[:, 0::3] = tab[:, 0:2 * n:2]
            iterates[:, 1::3] = tab[:, 1:2 * n:2]
            iterates[:, 2::3] = tab[:, 2 * n:]
        return IpoptResult(z=z, return_status=status, success=success, iterations=iters,
                           t_wall=wall, iterates=iterates)


_BUILT: dict[tuple, IpoptHorizon] = {}


def ipopt_for(derivs: Any, n_theta: int, N: int, cost_kind: float, tol: float,
              max_iter: int, history: bool = True) -> IpoptHorizon:
    """The process's :class:`IpoptHorizon` for this (plant, N, cost kind, options), built
    on first use and reused after (one per Dask worker process)."""
    key = (derivs, int(n_theta), int(N), float(cost_kind), float(tol), int(max_iter),
           bool(history))
    built = _BUILT.get(key)
    if built is None:
        built = IpoptHorizon(derivs, n_theta, N, cost_kind, tol, max_iter, history)
        _BUILT[key] = built
    return built


# --------------------------------------------------------------------------- d > 1
def casadi_vf(ca: Any, model: Any) -> Any:
    """The vector f(q, v, u, θ) of a plant with d > 1 coordinates as a CasADi Function,
    checked against the jitted ``vf`` at a few points.  A plant written in the expression
    language (``expression_source()``: expression plants, the two-link arm) has its f built
    from its expression trees; any other is traced by calling the Python body of its jitted
    ``vf(q, v, u, theta, F)`` on CasADi SX vectors (F an SX vector it assigns element by
    element).  Traceable bodies use arithmetic, indexing, ``q.shape[0]``, loops and numpy
    functions CasADi knows (np.sin, …); a body CasADi cannot follow (``math.*`` on a
    symbol, array allocation inside, in-place numpy calls) is refused naming the plant."""
    vf = type(model).vf
    py = getattr(vf, "py_func", None)
    name = f"{type(model).__module__}.{type(model).__qualname__}.vf"
    if py is None:
        raise ValueError(f"model: its vf ({name}) is not a numba-jitted function")
    d = int(model.d)
    n_theta = int(model.theta.shape[0])
    sq, sv, su = ca.SX.sym("q", d), ca.SX.sym("v", d), ca.SX.sym("u", d)
    sth = ca.SX.sym("theta", n_theta)
    source = getattr(type(model), "expression_source", lambda: None)()
    why = ""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            if source is not None:
                trees, params = source
                var = {c: sq[j] for j, c in enumerate(model.coords)}
                var.update({f"{c}_dot": sv[j] for j, c in enumerate(model.coords)})
                var.update({c: su[j] for j, c in enumerate(model.inputs)})
                par = {p: sth[i] for i, p in enumerate(params)}
                F = ca.vertcat(*[_casadi_tree(ca, t, var, par) for t in trees])
            else:
                F = ca.SX.zeros(d)
                py(sq, sv, su, sth, F)
            f = ca.Function("fptmpc_vplant", [sq, sv, su, sth], [F])
        rng = np.random.default_rng(7)
        compared = 0
        for _ in range(4):
            q, v, u = rng.uniform(-0.7, 0.7, (3, d))
            want = np.empty(d)
            vf(q, v, u, model.theta, want)
            if not np.all(np.isfinite(want)):
                continue
            compared += 1
            got = np.asarray(f(q, v, u, model.theta)).ravel()
            if not (np.all(np.isfinite(got))
                    and np.all(np.abs(got - want) <= 1e-9 * np.maximum(1.0, np.abs(want)))):
                why = f"the traced f differs from the plant's at q = {q.tolist()}"
                break
        if not why and not compared:
            why = "the plant's f is not finite at any of the check points"
    except Exception as exc:  # noqa: BLE001 - a plant body CasADi cannot trace
        why = f"{type(exc).__name__}: {exc}"
    if why:
        raise ValueError(
            f"generator plant: its vf ({name}) cannot be evaluated on CasADi symbols ({why}); "
            f"method 'ipopt' needs a vf written with arithmetic, indexing and numpy "
            f"functions CasADi knows, assigning F[i] element by element")
    return f


class VectorIpoptHorizon(_HorizonNLP):
    """IPOPT for horizons of N grid points of one plant with d > 1 coordinates.

    The NLP of :class:`IpoptHorizon` with every grid value in R^d: unknowns w = (q_3, u_1,
    q_4, u_2, …) in blocks of d, constraints g_1..g_n ∈ R^d (so IPOPT's ``lam_g`` are the
    engine's λ in block order), the per-coordinate cost of fptmpc.engine.costs.VCOST_FIELDS.
    f comes from :func:`casadi_vf`.  Boundary values, nominal, Δt, θ and the cost vector
    are NLP parameters.
    """

    def __init__(self, model: Any, N: int, cost_kind: float, tol: float, max_iter: int,
                 history: bool = True) -> None:
        from fptmpc.engine.costs import VC_HEAD, VC_M, VCOST_FIELDS

        ca = require_casadi()
        d = int(model.d)
        n = N - 2
        self.n, self.d = n, d
        n_theta = int(model.theta.shape[0])
        ncp = VC_HEAD + len(VCOST_FIELDS) * d
        q = ca.SX.sym("q", n * d)
        u = ca.SX.sym("u", n * d)
        x1, x2, dt = ca.SX.sym("x1", d), ca.SX.sym("x2", d), ca.SX.sym("dt")
        xn = ca.SX.sym("xn", n * d)
        th = ca.SX.sym("theta", n_theta)
        cp = ca.SX.sym("cost", ncp)
        f = casadi_vf(ca, model)

        def field(name: str, c: int) -> Any:
            return cp[VC_HEAD + VCOST_FIELDS.index(name) * d + c]

        M = cp[VC_M]
        grid = [x1, x2] + [q[k * d:(k + 1) * d] for k in range(n)]
        g = []
        cost = 0
        for k in range(n):
            qa, qb, qc = grid[k], grid[k + 1], grid[k + 2]
            uk = u[k * d:(k + 1) * d]
            g.append(dt * dt * f(qa, (qb - qa) / dt, uk, th) - (qc - 2 * qb + qa))
            for c in range(d):
                wq = field("B_x", c) + (field("B_terminal", c) if k == n - 1 else 0)
                cost += wq * _h(ca, xn[k * d + c] - q[k * d + c], cost_kind, field("A_x", c),
                                field("alpha_x", c), M)
                cost += field("B_u", c) * _h(ca, uk[c], cost_kind, field("A_u", c),
                                             field("alpha_u", c), M)
        w = ca.vertcat(*[ca.vertcat(q[k * d:(k + 1) * d], u[k * d:(k + 1) * d])
                         for k in range(n)])
        p = ca.vertcat(x1, x2, dt, xn, th, cp)
        self._setup(ca, "fptmpc_vipopt", {"x": w, "f": cost, "g": ca.vertcat(*g), "p": p},
                    2 * n * d, n * d, tol, max_iter, history)
        self._n_theta = n_theta

    def _interleave(self, w: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """z (3dn,) from w = (q, u) blocks (2dn,) and λ (dn,); rows of 2-D w and λ give
        the rows of a 2-D z."""
        n, d = self.n, self.d
        lead = w.shape[:-1]
        z = np.empty(lead + (n, 3, d))
        wb = w.reshape(lead + (n, 2, d))
        z[..., 0, :], z[..., 1, :] = wb[..., 0, :], wb[..., 1, :]
        z[..., 2, :] = lam.reshape(lead + (n, d))
        return z.reshape(lead + (3 * n * d,))

    def solve(self, z0: np.ndarray, x1: np.ndarray, x2: np.ndarray, xn: np.ndarray,
              cp: np.ndarray, th: np.ndarray, dt: float, lo: np.ndarray | None = None,
              hi: np.ndarray | None = None, warm: bool = False) -> IpoptResult:
        """Solve from the (q, u) of the interleaved z0 (3dn,) (``warm``: and from its λ as
        IPOPT's starting multipliers); x1, x2 (d,), xn (n, d), cp the per-coordinate cost
        vector, th the plant's theta; lo, hi the box (3dn,) (None: none)."""
        with self._lock:
            return self._solve(z0, x1, x2, xn, cp, th, dt, lo, hi, warm)

    def _solve(self, z0: np.ndarray, x1: np.ndarray, x2: np.ndarray, xn: np.ndarray,
               cp: np.ndarray, th: np.ndarray, dt: float, lo: np.ndarray | None,
               hi: np.ndarray | None, warm: bool) -> IpoptResult:
        n, d = self.n, self.d
        call = self._call_for(warm)
        p = call.p
        o = 0
        for part in (x1, x2, [dt], np.ravel(xn), th, cp):
            part = np.asarray(part, dtype=np.float64).ravel()
            p[o:o + part.size] = part
            o += part.size
        blocks = z0.reshape(n, 3, d)
        call.x0.reshape(n, 2, d)[:] = blocks[:, :2]
        if warm:
            call.lam_g0.reshape(n, d)[:] = blocks[:, 2]
        call.box(lo, hi, n, d)
        status, success, iters, wall = self._run(call)
        z = self._interleave(call.x, call.lam_g)
        iterates = None
        tab = self._recorded()
        if tab is not None:
            iterates = self._interleave(tab[:, :2 * n * d], tab[:, 2 * n * d:])
        return IpoptResult(z=z, return_status=status, success=success, iterations=iters,
                           t_wall=wall, iterates=iterates)


def vipopt_for(model: Any, N: int, cost_kind: float, tol: float, max_iter: int,
               history: bool = True) -> VectorIpoptHorizon:
    """The process's :class:`VectorIpoptHorizon` for this (plant functions, d, number of
    parameters, N, cost kind, options), built on first use and reused after."""
    cls = type(model)
    key = ("v", cls.vf, cls.vderivs, int(model.d), int(model.theta.shape[0]), int(N),
           float(cost_kind), float(tol), int(max_iter), bool(history))
    built = _BUILT.get(key)
    if built is None:
        built = VectorIpoptHorizon(model, N, cost_kind, tol, max_iter, history)
        _BUILT[key] = built
    return built
