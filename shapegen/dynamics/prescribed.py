"""Prescribed motions of the constrained core (:mod:`shapegen.dynamics.constrained`): the
trolley position u(t) and the rope length L(t), piecewise and analytic, with the instants at
which they are not smooth (the integrator's step grid holds them).

The trolley's pieces are the emulator's drive profile (velocity steps for the ideal command,
ramps and first-order lags for a speed drive): :func:`lagged_piece` is the one closed form of
such a piece, shared with :class:`emulator.plants.crane.AccelProfile`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shapegen.errors import UserError


def lagged_piece(accel, lag_accel, inv_tau: float, s):
    """Position and velocity gained over ``s`` seconds of a piece whose acceleration is
    A + B e^{−s/τ} (``inv_tau`` = 1/τ; 0: no lag, constant A)."""
    if inv_tau == 0.0:
        return 0.5 * accel * s * s, accel * s
    tau = 1.0 / inv_tau
    decay = 1.0 - np.exp(-s * inv_tau)
    return 0.5 * accel * s * s + lag_accel * tau * (s - tau * decay), accel * s + lag_accel * tau * decay


@dataclass(frozen=True)
class TrolleyMotion:
    """Trolley position u(t), piecewise: on [t0_i, t0_{i+1}) the acceleration is
    A_i + B_i exp(−(t − t0_i)/τ); at t0_i the velocity first jumps by dv_i. u(0) = u̇(0) = 0.

    The same pieces as the emulator's drive profile (velocity steps only for the ideal
    command, ramps and first-order lags for a speed drive); ``inv_tau`` = 1/τ (0: no lag).
    """

    t0_s: np.ndarray
    accel_m_s2: np.ndarray
    lag_accel_m_s2: np.ndarray
    dv_m_s: np.ndarray
    inv_tau: float = 0.0
    x0: np.ndarray = field(init=False, repr=False)
    v0: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t0_s, float)
        if t.size == 0 or np.any(np.diff(t) < 0) or t[0] < 0:
            raise UserError("trolley motion: piece starts must be non-decreasing and ≥ 0")
        object.__setattr__(self, "t0_s", t)
        for name in ("accel_m_s2", "lag_accel_m_s2", "dv_m_s"):
            object.__setattr__(self, name, np.broadcast_to(np.asarray(getattr(self, name), float),
                                                           t.shape).copy())
        x0, v0 = np.zeros(t.size), np.zeros(t.size)
        x, v = 0.0, 0.0
        t_prev = 0.0
        for i in range(t.size):
            if i:
                dx, dvv = self._advance(i - 1, t[i] - t_prev)
                x += v * (t[i] - t_prev) + dx
                v += dvv
            v += self.dv_m_s[i]
            x0[i], v0[i] = x, v
            t_prev = t[i]
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "v0", v0)

    @classmethod
    def velocity_steps(cls, times_s, dv_m_s) -> "TrolleyMotion":
        """The ideal actuator: only velocity jumps (bang–off–bang command)."""
        t = np.concatenate([[0.0], np.asarray(times_s, float)])
        d = np.concatenate([[0.0], np.asarray(dv_m_s, float)])
        return cls(t, np.zeros(t.size), np.zeros(t.size), d)

    @classmethod
    def at_rest(cls) -> "TrolleyMotion":
        return cls(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))

    def _advance(self, i, s):
        return lagged_piece(self.accel_m_s2[i], self.lag_accel_m_s2[i], self.inv_tau, s)

    def piece(self, t_s) -> np.ndarray:
        """Index of the piece in force just after ``t_s`` (right-continuous)."""
        return np.clip(np.searchsorted(self.t0_s, t_s, side="right") - 1, 0, None)

    def evaluate(self, t_s, piece):
        """(u, u̇, ü) at ``t_s`` on piece ``piece`` (the left limit at the piece's end)."""
        s = np.asarray(t_s, float) - self.t0_s[piece]
        dx, dvv = self._advance(piece, s)
        acc = self.accel_m_s2[piece] + (self.lag_accel_m_s2[piece] * np.exp(-s * self.inv_tau)
                                        if self.inv_tau else 0.0)
        return self.x0[piece] + self.v0[piece] * s + dx, self.v0[piece] + dvv, acc

    @property
    def events_s(self) -> np.ndarray:
        return self.t0_s


@dataclass(frozen=True)
class RopeLength:
    """Rope length L(t): linear between knots (t_k, L_k), held before the first and after the
    last (every rope of the hoist pays out the same length)."""

    t_s: np.ndarray
    length_m: np.ndarray

    def __post_init__(self) -> None:
        t = np.atleast_1d(np.asarray(self.t_s, float))
        L = np.atleast_1d(np.asarray(self.length_m, float))
        if t.size == 0 or t.size != L.size or np.any(np.diff(t) <= 0):
            raise UserError("rope length: knots must be strictly increasing, one length per time")
        if not (np.all(np.isfinite(L)) and np.all(L > 0)):
            raise UserError("rope length: lengths must be positive and finite")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "length_m", L)

    @classmethod
    def constant(cls, length_m: float) -> "RopeLength":
        return cls(np.zeros(1), np.array([float(length_m)]))

    def piece(self, t_s) -> np.ndarray:
        """−1 before the first knot, k on [t_k, t_{k+1}), last index after the last knot."""
        return np.searchsorted(self.t_s, t_s, side="right") - 1

    def evaluate(self, t_s, piece):
        """(L, L̇, L̈) at ``t_s`` on ``piece`` (L̈ = 0: linear pieces)."""
        t = np.asarray(t_s, float)
        n = self.t_s.size
        k = np.clip(piece, 0, n - 1)
        inside = (piece >= 0) & (piece < n - 1)
        kn = np.clip(k + 1, 0, n - 1)
        span = np.where(inside, self.t_s[kn] - self.t_s[k], 1.0)
        slope = np.where(inside, (self.length_m[kn] - self.length_m[k]) / span, 0.0)
        held = np.where(piece < 0, self.length_m[0], self.length_m[k])
        L = np.where(inside, self.length_m[k] + slope * (t - self.t_s[k]), held)
        return L, slope, np.zeros_like(L)

    @property
    def events_s(self) -> np.ndarray:
        return self.t_s

    def range_m(self, t_from: float, t_to: float) -> tuple[float, float]:
        """Smallest and largest L on [t_from, t_to] (linear pieces: knots and ends suffice)."""
        pts = np.concatenate([[t_from, t_to], self.t_s[(self.t_s > t_from) & (self.t_s < t_to)]])
        L, _, _ = self.evaluate(pts, self.piece(pts))
        return float(L.min()), float(L.max())
