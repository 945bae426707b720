"""The band design's local solve: from one seed to the shortest feasible command near it.

:mod:`shapegen.shaping.banddesign` searches over seeds; each seed goes through
:func:`optimise_seed` here: a minimax spread of its zeros at its own duration
(:func:`minimax_spread`), then the exchange loop of :func:`shortest_feasible` (SLSQP on V²
with analytic gradients, :func:`v2_and_grad`, at a node set) and a dense check of every band
whose worst local maxima join the nodes (:func:`dense_violations`) until the dense check
passes. The tick-grid step of the band design re-spreads with :func:`minimax_spread` too.
"""

from __future__ import annotations

import math

import numpy as np

from shapegen.shaping.sensitivity import residual_vibration

NODES_PER_BAND = 40
DENSE_POINTS_PER_BAND = 4001
# Node constraints are enforced with this relative margin on V so that V between nodes,
# checked on the dense grid, stays below Vtol after a few exchange rounds.
NODE_MARGIN = 2e-3
EXCHANGE_ROUNDS = 6


# ----------------------------------------------------------------------------- V² and gradient

def v2_and_grad(gaps, amps, w, zeta, scale2=None):
    """V(ω_k)² at every node and its gradient w.r.t. the gaps (K × (n−1)); with ``scale2``
    (one factor per node) the weighted (s_k·V_k)² of a frequency-dependent tolerance."""
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    tau = t - t[-1]
    c = complex(zeta, math.sqrt(1.0 - zeta * zeta))
    p = w[:, None] * c
    e = np.exp(p * tau[None, :])
    z = e @ amps
    dz = p * amps * e                         # ∂Z/∂τ_i
    dz[:, -1] = -dz[:, :-1].sum(axis=1)       # t_N enters every τ_i: ∂Z/∂t_N
    g_t = 2.0 * np.real(np.conj(z)[:, None] * dz)
    # t_i = Σ_{j<i} g_j: ∂/∂g_j = Σ_{i>j} ∂/∂t_i (reverse cumulative sum)
    g_gaps = np.cumsum(g_t[:, ::-1], axis=1)[:, ::-1][:, 1:]
    if scale2 is not None:
        return scale2 * np.abs(z) ** 2, scale2[:, None] * g_gaps
    return np.abs(z) ** 2, g_gaps


def band_nodes(bands, per_band):
    return np.concatenate([np.linspace(lo, hi, per_band) for lo, hi in bands])


def dense_violations(times, amps, bands, zeta, vtol, weight=None):
    """Worst (weighted) V on the dense grid and the local maxima above (1 − 2·margin)·Vtol
    (new nodes)."""
    new, worst = [], 0.0
    for lo, hi in bands:
        f = np.linspace(lo, hi, DENSE_POINTS_PER_BAND)
        v = residual_vibration(times, amps, f, zeta)
        if weight is not None:
            v = v * weight(f)
        worst = max(worst, float(v.max()))
        i = np.arange(1, f.size - 1)
        peak = np.concatenate([[v[0] >= v[1]], (v[i] >= v[i - 1]) & (v[i] >= v[i + 1]), [v[-1] >= v[-2]]])
        hot = peak & (v > vtol * (1.0 - 2 * NODE_MARGIN))
        new.extend(f[hot].tolist())
    return worst, np.array(new)


# ----------------------------------------------------------------------------- local solves

class NodeV2:
    """V² at the nodes and its gradient, remembered for the last gaps asked about: SLSQP asks
    for a constraint's value and its Jacobian at the same point, and both come from one
    evaluation (the numbers are the same bits as two separate calls)."""

    def __init__(self, amps, w, zeta, scale2=None):
        self.amps, self.w, self.zeta, self.scale2 = amps, w, zeta, scale2
        self._key = None
        self._value = None

    def __call__(self, gaps):
        key = np.asarray(gaps, float).tobytes()
        if key != self._key:
            self._value = v2_and_grad(gaps, self.amps, self.w, self.zeta, self.scale2)
            self._key = key
        return self._value


def minimax_spread(gaps0, amps, w, zeta, d_min, scale2=None):
    """Minimise max V² over nodes at fixed duration (epigraph form) — spreads a seed's zeros."""
    from scipy.optimize import minimize   # scipy on first use: start-up of other commands
    n = gaps0.size
    total = float(gaps0.sum())
    v2 = NodeV2(amps, w, zeta, scale2)

    def cons(x):
        return x[-1] - v2(x[:-1])[0]

    def cons_jac(x):
        return np.hstack([-v2(x[:-1])[1], np.ones((w.size, 1))])

    x0 = np.concatenate([gaps0, [float(v2(gaps0)[0].max())]])
    res = minimize(lambda x: x[-1], x0, jac=lambda x: np.concatenate([np.zeros(n), [1.0]]),
                   bounds=[(d_min, None)] * n + [(0.0, None)], method="SLSQP",
                   constraints=[{"type": "ineq", "fun": cons, "jac": cons_jac},
                                {"type": "eq", "fun": lambda x: x[:-1].sum() - total,
                                 "jac": lambda x: np.concatenate([np.ones(n), [0.0]])}],
                   options={"maxiter": 200, "ftol": 1e-12})
    return np.maximum(res.x[:-1], d_min)


def shortest_feasible(gaps0, amps, w, zeta, d_min, vtol, scale2=None):
    """Minimise the duration subject to V² ≤ ((1 − margin)·Vtol)² at the nodes."""
    from scipy.optimize import minimize
    cap = (vtol * (1.0 - NODE_MARGIN)) ** 2
    v2 = NodeV2(amps, w, zeta, scale2)
    res = minimize(lambda g: g.sum(), gaps0, jac=lambda g: np.ones_like(g),
                   bounds=[(d_min, None)] * gaps0.size, method="SLSQP",
                   constraints=[{"type": "ineq",
                                 "fun": lambda g: cap - v2(g)[0],
                                 "jac": lambda g: -v2(g)[1]}],
                   options={"maxiter": 250, "ftol": 1e-12})
    return np.maximum(res.x, d_min)


def node_scale2(weight, nodes):
    return None if weight is None else weight(nodes) ** 2


def optimise_seed(times0, amps, bands, vtol, d_min, zeta, weight=None, longest_s=None):
    """Seed → (times, worst dense V) of the shortest feasible command near it, or None.
    ``weight(f_hz)``: a frequency-dependent tolerance Vtol / weight(f) (V is weighted).
    ``longest_s``: give up once a round's duration exceeds it — each exchange round adds nodes
    (constraints), so the rounds' durations only grow: a seed past it cannot come back."""
    nodes = band_nodes(bands, NODES_PER_BAND)
    gaps = np.maximum(np.diff(times0), d_min)
    gaps = minimax_spread(gaps, amps, 2 * np.pi * nodes, zeta, d_min, node_scale2(weight, nodes))
    previous = math.inf
    for _ in range(EXCHANGE_ROUNDS):
        gaps = shortest_feasible(gaps, amps, 2 * np.pi * nodes, zeta, d_min, vtol, node_scale2(weight, nodes))
        times = np.concatenate([[0.0], np.cumsum(gaps)])
        if longest_s is not None and times[-1] > longest_s:
            return None
        worst, extra = dense_violations(times, amps, bands, zeta, vtol, weight)
        if worst <= vtol:
            return times, worst
        if extra.size == 0 or (worst > 1.5 * vtol and worst > 0.9 * previous):
            break        # stalled far from feasibility: this seed's basin is a poor one
        previous = worst
        nodes = np.unique(np.concatenate([nodes, extra]))
    return None
