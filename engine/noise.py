"""Measurement noise and disturbance force of one scenario, drawn before the loop runs.

The loop kernels are deterministic: every random number of a scenario is drawn here, in
NumPy, and handed to the kernel as one array (:func:`loop_signals`), so a scenario's
result depends on its config only, never on the worker, the order, the batch or the lane
it runs in.

Randomness: one :class:`numpy.random.Generator` per scenario, seeded by
``SeedSequence([noise.seed, E])`` where E (:func:`config_entropy`) is an integer derived
from the scenario's world (the exact plant, start, reference, time grid and disturbance
shape): scenarios that differ in their world draw independent sequences; scenarios that
differ only in what a study compares (controller kind, planner, solver, noise level) see
the same realization; the same scenario draws the same ones on any machine.  The draws,
in this order: S standard normals for the position noise, S for the velocity noise, S for the white
disturbance (S = n_steps; all three are drawn whenever the scenario needs any, so one
sequence never shifts because another one is switched on).

The array (:data:`N_SIGNALS`, S), one column per controller step n (time t_n = n·Δt):

* row :data:`SIG_X_NOISE`: n_x[n] [x], added to the position the controller and the
  re-planning measure at step n;
* row :data:`SIG_V_NOISE`: n_v[n] [x/s], added to the measured velocity;
* row :data:`SIG_FORCE`: d[n] [u], the disturbance force on the exact plant over step n
  (zero before the onset):

  - step: d = a;
  - sine: d = a·sin(2π f (t_n − t_0));
  - white: d[n] = ρ d[n−1] + sqrt(1 − ρ²)·a·w[n], ρ = exp(−2π B Δt), started from
    d = a·w at the onset: Gaussian with standard deviation a and the first-order
    spectrum of −3 dB bandwidth B [Hz] (the exact discretisation of an
    Ornstein–Uhlenbeck process).

A scenario without noise and disturbance gets a (N_SIGNALS, 0) array and the kernel never
reads it.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from fptmpc.engine.config import ScenarioConfig, config_to_flat

__all__ = ["SIG_X_NOISE", "SIG_V_NOISE", "SIG_FORCE", "N_SIGNALS", "config_entropy",
           "scenario_rng", "loop_signals", "disturbance_force", "needs_signals"]

SIG_X_NOISE, SIG_V_NOISE, SIG_FORCE = 0, 1, 2
N_SIGNALS = 3


#: the fields that make a scenario's *world*: the exact plant, the start, the reference,
#: the time grid and the disturbance's shape.  E hashes only these, so scenarios that differ
#: in what a study compares (controller, planner, cost, solver, models, bounds, noise and
#: disturbance amplitudes: the draws are standard normals, scaled afterwards) see the same
#: noise and disturbance realization (common random numbers).
WORLD_KEYS = ("T", "dt", "q0", "v0", "disturbance.kind", "disturbance.onset",
              "disturbance.frequency", "disturbance.bandwidth")
WORLD_PREFIXES = ("exact.", "nominal.")


def config_entropy(cfg: ScenarioConfig) -> int:
    """E: a 128-bit integer from the scenario's world fields (:data:`WORLD_KEYS`, every
    ``exact.*`` and ``nominal.*`` field) as sorted JSON: equal for scenarios that differ
    only in their label, controller, planner or noise/disturbance amplitudes."""
    flat = config_to_flat(cfg)
    world = {k: v for k, v in flat.items() if k in WORLD_KEYS or k.startswith(WORLD_PREFIXES)}
    # a field at its default is absent from the flat dict (ids stay); fill the world keys
    # the loop reads so that "absent" and "set to the default" hash alike
    world.setdefault("disturbance.kind", cfg.disturbance.kind)
    world.setdefault("disturbance.onset", cfg.disturbance.onset)
    world.setdefault("disturbance.frequency", cfg.disturbance.frequency)
    world.setdefault("disturbance.bandwidth", cfg.disturbance.bandwidth)
    text = json.dumps(world, sort_keys=True)
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:16], "little")


def scenario_rng(cfg: ScenarioConfig) -> np.random.Generator:
    """The scenario's Generator, seeded by SeedSequence([noise.seed, E])."""
    return np.random.default_rng(np.random.SeedSequence([int(cfg.noise.seed),
                                                         config_entropy(cfg)]))


def needs_signals(cfg: ScenarioConfig) -> bool:
    """True when the loop measures with noise, filters the observed acceleration or has a
    disturbance force (the kernel's branches that the default path never enters)."""
    return cfg.noise.active or cfg.disturbance.kind != "none"


def disturbance_force(cfg: ScenarioConfig, white: np.ndarray | None = None) -> np.ndarray:
    """d[n] [u] at the controller steps n = 0..S−1 (held over each step); ``white`` (S,)
    standard normals for kind "white" (default: the scenario's own draws)."""
    dc = cfg.disturbance
    S, dt = cfg.n_steps, cfg.dt
    t = np.arange(S) * dt
    on = t >= dc.onset
    d = np.zeros(S)
    if dc.kind == "step":
        d[on] = dc.amplitude
    elif dc.kind == "sine":
        d[on] = dc.amplitude * np.sin(2.0 * np.pi * dc.frequency * (t[on] - dc.onset))
    elif dc.kind == "white":
        if white is None:
            return loop_signals(cfg)[SIG_FORCE]
        w = np.asarray(white, dtype=np.float64)
        rho = float(np.exp(-2.0 * np.pi * dc.bandwidth * dt))
        c = float(np.sqrt(1.0 - rho * rho))
        a = float(dc.amplitude)
        idx = np.flatnonzero(on)
        if idx.size:  # d[k] = ρ d[k−1] + c·a·w[k] from d = a·w at the onset
            from scipy.signal import lfilter

            d0 = a * float(w[idx[0]])
            d[idx[0]] = d0
            if idx.size > 1:
                d[idx[1:]] = lfilter([c * a], [1.0, -rho], w[idx[1:]], zi=[rho * d0])[0]
    return d


def loop_signals(cfg: ScenarioConfig) -> np.ndarray:
    """The (N_SIGNALS, S) array of the scenario's noise and disturbance (module
    docstring), or a (N_SIGNALS, 0) array when it has neither.  A plant with d > 1
    coordinates (measurement noise only) gets (N_SIGNALS, S, d) (or (N_SIGNALS, 0, d)):
    its S·d normals per row drawn in step-major order."""
    S, d = cfg.n_steps, cfg.d
    if d > 1:
        if not needs_signals(cfg):
            return np.zeros((N_SIGNALS, 0, d))
        rng = scenario_rng(cfg)
        out = np.zeros((N_SIGNALS, S, d))
        out[SIG_X_NOISE] = cfg.noise.x_std * rng.standard_normal((S, d))
        out[SIG_V_NOISE] = cfg.noise.v_std * rng.standard_normal((S, d))
        return out
    if not needs_signals(cfg):
        return np.zeros((N_SIGNALS, 0))
    rng = scenario_rng(cfg)
    out = np.empty((N_SIGNALS, S))
    out[SIG_X_NOISE] = cfg.noise.x_std * rng.standard_normal(S)
    out[SIG_V_NOISE] = cfg.noise.v_std * rng.standard_normal(S)
    white = rng.standard_normal(S)
    out[SIG_FORCE] = disturbance_force(cfg, white)
    return out
