"""Batched fixed-step RK4 for the multibody model: many records in one integration.

The sweeps integrate dozens of independent free decays or maneuvers. Solved one by one with
DOP853 and a scalar right-hand side, each costs ~40 k Python calls; here one classical RK4
steps every record at once (numpy over the batch), so a step costs the same for 1 or 100
records. The records may differ in their crane parameters and initial states; they share the
output instants and the velocity-jump instants (the trolley acceleration is zero between
jumps, which covers the free decays and the bang–off–bang maneuvers of the sweeps).

Accuracy. RK4's phase error on an oscillation of angular frequency ω stepped at h is
≈ (ωh)⁴/120 of a cycle per cycle, so frequencies come out within that relative error.
:data:`MAX_OMEGA_H` = 0.06 bounds it by 1.1e-7 (measured on the paper grid: identified
frequencies within 1.05e-7 of DOP853 at rtol 1e-10, maneuver residuals within 2e-8 m; the
tests hold them to 3e-7 and 1e-6 m). Outputs between step ends are cubic Hermite
interpolants (error O(h⁴) too), so a 400 Hz residual window costs no more steps than the
integration needs. The step is a function of the inputs only (the fastest linear mode),
never of timing.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.dynamics.linear import frequencies_hz
from shapegen.dynamics.multibody import _Coefficients

#: Largest ω·h of the fastest linear mode of any record (see the module docstring).
MAX_OMEGA_H = 0.06


class _Batch:
    """The equations' constant coefficients as arrays over the records."""

    def __init__(self, params: Sequence[CraneParameters]):
        cs = [_Coefficients.of(p) for p in params]
        for name in ("mt_l2", "mlr", "j_a", "mt_gl", "mgr", "mt_l", "mr"):
            setattr(self, name, np.array([getattr(c, name) for c in cs]))
        self.det0 = self.mt_l2 * self.j_a

    def rhs(self, y):
        """dy/dt of states y (4 × N) with the trolley not accelerating."""
        phi, dphi, theta, dtheta = y
        d = phi - theta
        mlr_sd = self.mlr * np.sin(d)
        m12 = self.mlr * np.cos(d)
        r1 = -(mlr_sd * dtheta * dtheta + self.mt_gl * np.sin(phi))
        r2 = mlr_sd * dphi * dphi - self.mgr * np.sin(theta)
        inv = 1.0 / (self.det0 - m12 * m12)
        out = np.empty_like(y)           # written in place: cheaper than stacking four rows
        out[0] = dphi
        out[2] = dtheta
        np.multiply(self.j_a * r1 - m12 * r2, inv, out=out[1])
        np.multiply(self.mt_l2 * r2 - m12 * r1, inv, out=out[3])
        return out

    def jump(self, y, dv):
        """Exact impulsive trolley velocity step (as :func:`multibody.velocity_jump`)."""
        phi, theta = y[0], y[2]
        m12 = self.mlr * np.cos(phi - theta)
        b1, b2 = self.mt_l * np.cos(phi) * dv, self.mr * np.cos(theta) * dv
        inv = 1.0 / (self.det0 - m12 * m12)
        y = y.copy()
        y[1] += (self.j_a * b1 - m12 * b2) * inv
        y[3] += (self.mt_l2 * b2 - m12 * b1) * inv
        return y


def max_step_s(params: Sequence[CraneParameters]) -> float:
    """The step that keeps ω·h ≤ MAX_OMEGA_H for the fastest linear mode of every record,
    rounded down to a quarter-octave grid (2^(k/4) s): nearby grids then share the step, so a
    configuration's figures do not move with the other configurations in its batch."""
    f_max = max(float(np.max(frequencies_hz(p.hoisting_length_m, p.offset_m, p.mu,
                                            p.container_height_m, p.container_width_m, p.g)))
                for p in params)
    bound = MAX_OMEGA_H / (2.0 * math.pi * f_max)
    return 2.0 ** (math.floor(4.0 * math.log2(bound)) / 4.0)


def _segment(batch: _Batch, y, ta: float, tb: float, h_max: float, t_out, out, lo: int, hi: int):
    """Step y from ta to tb in equal RK4 steps ≤ h_max; outputs t_out[lo:hi] (inside [ta, tb])
    by cubic Hermite interpolation between step ends (from y and dy/dt there: error O(h⁴),
    below RK4's own at these steps), so dense outputs cost no extra steps. Returns y(tb)."""
    n = max(1, int(math.ceil((tb - ta) / h_max - 1e-9)))
    h = (tb - ta) / n
    k1 = batch.rhs(y)
    for k in range(n):
        t0 = ta + k * h
        k2 = batch.rhs(y + (0.5 * h) * k1)
        k3 = batch.rhs(y + (0.5 * h) * k2)
        k4 = batch.rhs(y + h * k3)
        y1 = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        f1 = batch.rhs(y1)
        # The outputs in [t0, t1) (the last step: all that are left), all at once: the Hermite
        # weights of each instant are the same float operations as one instant at a time, so
        # each output is bit for bit the one the per-instant loop wrote.
        j = hi if k == n - 1 else lo + int(np.searchsorted(t_out[lo:hi], t0 + h, side="left"))
        if j > lo:
            s = (t_out[lo:j] - t0) / h
            s2, s3 = s * s, s * s * s
            w = ((2 * s3 - 3 * s2 + 1), (s3 - 2 * s2 + s) * h, (-2 * s3 + 3 * s2), (s3 - s2) * h)
            block = (w[0][:, None, None] * y + w[1][:, None, None] * k1
                     + w[2][:, None, None] * y1 + w[3][:, None, None] * f1)
            block[s == 0.0] = y                  # the step's ends exactly, not interpolated
            block[s == 1.0] = y1
            out[:, lo:j, :] = block.transpose(2, 0, 1)
        lo = j
        y, k1 = y1, f1
    return y


def integrate(params: Sequence[CraneParameters], y0, t_out, jump_times_s=(), jump_dv_m_s=(),
              max_step: float | None = None) -> np.ndarray:
    """States [N, len(t_out), 4] of N records at the shared output instants ``t_out``.

    Record i starts at t = 0 in state ``y0[i]`` ([φ, φ̇, θ, θ̇]) with the trolley at rest and
    not accelerating; at each ``jump_times_s[k]`` (shared) the trolley velocity jumps by
    ``jump_dv_m_s[k]`` (a scalar, or one value per record). A value at a jump instant is the
    one just after the jump (as :func:`multibody.simulate_trolley`). Between jumps the interval
    is split into equal steps ≤ ``max_step`` (default :func:`max_step_s`); outputs between step
    ends are interpolated (cubic Hermite), so their density costs no steps.
    """
    params = list(params)
    batch = _Batch(params)
    y = np.array(y0, dtype=float).reshape(len(params), 4).T.copy()
    t_out = np.asarray(t_out, dtype=float)
    jt = np.asarray(jump_times_s, dtype=float).ravel()
    dvs = [np.broadcast_to(np.asarray(d, dtype=float), (len(params),)) for d in jump_dv_m_s]
    if np.any(np.diff(t_out) < 0) or np.any(np.diff(jt) < 0) or (t_out.size and t_out[0] < 0):
        raise ValueError("t_out and jump_times_s must be sorted and ≥ 0")
    h_max = max_step_s(params) if max_step is None else float(max_step)
    out = np.empty((len(params), t_out.size, 4))
    t_end = float(max(t_out[-1] if t_out.size else 0.0, jt[-1] if jt.size else 0.0))
    # Segments between jumps; an output at a jump instant is taken after the jump.
    edges = [0.0] + [float(t) for t in jt] + [t_end]
    for k in range(len(edges) - 1):
        ta, tb = edges[k], edges[k + 1]
        if k > 0:
            y = batch.jump(y, dvs[k - 1])
        last = k == len(edges) - 2
        lo = int(np.searchsorted(t_out, ta, side="left"))
        hi = int(np.searchsorted(t_out, tb, side="right" if last else "left"))
        if tb > ta:
            y = _segment(batch, y, ta, tb, h_max, t_out, out, lo, hi)
        elif hi > lo:
            out[:, lo:hi, :] = y.T[:, None, :]
    return out
