"""The crane plant: a speed drive with finite bandwidth and ramp feeding the nonlinear payload.

Drive. The relay contacts select a speed reference v_ref = v_max · u, u ∈ {−1, 0, 1}. The drive's
speed loop follows it as a first-order system of bandwidth f_bw (τ = 1/(2π f_bw)) whose
acceleration is limited to ±a_max (ramp generator / torque limit)::

    v̇ = clip((v_ref − v)/τ, −a_max, a_max)

Between two reference changes this has a closed form: a constant-acceleration phase while the
error exceeds a_max·τ, then an exponential approach. So the trolley acceleration is piecewise
of the form a(t) = A + B·exp(−(t − t₀)/τ) and the trolley position and velocity are analytic.
τ → 0 gives a pure ramp, a_max → ∞ a pure lag, both → the ideal actuator (velocity steps,
applied as exact impulsive events with :func:`shapegen.dynamics.multibody.velocity_jump`).

Payload. The nonlinear spreader–container model of :mod:`shapegen.dynamics.multibody` (its
:func:`~shapegen.dynamics.multibody.payload_accelerations`) is integrated under that acceleration with a
classical 4th-order Runge–Kutta on a grid that contains every piece boundary (the acceleration
is smooth inside each step, so the integrator never straddles a discontinuity) and steps no
longer than ``max_step_s``. The integration is vectorised over a batch of runs: a Monte Carlo
chunk, or an emulated run together with its ideal-actuator reference, advances in one numpy pass
per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError
from shapegen.dynamics.multibody import (StackedAccelerations, _accelerations, _Coefficients,
                                         batch_coefficients, container_relative_x_m, velocity_jump)
from shapegen.dynamics.prescribed import lagged_piece

#: Default RK4 step bound. The payload's fastest mode is ≈ 0.56 Hz (ω h ≈ 0.18 at 50 ms): the
#: RK4 phase error is ~(ωh)⁵/120 per step, ~2e-3 rad over a 40 s maneuver; the residual's
#: peak-to-peak is dominated by the slow pendular mode (≤ 0.15 Hz), which this grid samples
#: to < (π f h)²/2 ≈ 0.03 %. Tests pin the agreement with the dynamics module's tight-tolerance
#: DOP853 simulation.
DEFAULT_MAX_STEP_S = 0.050


@dataclass(frozen=True)
class SpeedDrive:
    """Speed drive: v_max per unit reference, a_max ramp limit, f_bw speed-loop bandwidth.

    ``math.inf`` for either limit means "not limiting"; both infinite is the ideal actuator.
    """

    speed_m_s: float = 2.0
    accel_limit_m_s2: float = math.inf
    bandwidth_hz: float = math.inf

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_m_s) and self.speed_m_s > 0):
            raise UserError(f"speed_m_s: must be a positive finite number, got {self.speed_m_s!r}", param="speed_m_s")
        for name in ("accel_limit_m_s2", "bandwidth_hz"):
            v = getattr(self, name)
            if not (v > 0):
                raise UserError(f"drive.{name}: must be positive (inf = not limiting), got {v!r}")

    @property
    def tau_s(self) -> float:
        return 0.0 if math.isinf(self.bandwidth_hz) else 1.0 / (2.0 * math.pi * self.bandwidth_hz)

    def settle_s(self) -> float:
        """Time after a reference step until the velocity is within 1e-4 of the full step."""
        ramp = 0.0 if math.isinf(self.accel_limit_m_s2) else self.speed_m_s / self.accel_limit_m_s2
        return ramp + 9.2 * self.tau_s          # e^(−9.2) ≈ 1e-4

    def profile(self, ref_times_s, ref_levels, t_end_s: float) -> "AccelProfile":
        """Trolley acceleration pieces for a reference u(t) (edges; u = 0 before the first)."""
        times = np.asarray(ref_times_s, dtype=float)
        levels = np.asarray(ref_levels, dtype=float)
        tau, amax = self.tau_s, self.accel_limit_m_s2
        t0, A, B, dv = [0.0], [0.0], [0.0], [0.0]
        v = 0.0
        bounds = np.append(times, max(t_end_s, times[-1] if times.size else 0.0))
        for i, ts in enumerate(times):
            te = float(bounds[i + 1])
            target = self.speed_m_s * levels[i]
            e = target - v
            if e == 0.0:
                t0.append(ts); A.append(0.0); B.append(0.0); dv.append(0.0)
                continue
            s = math.copysign(1.0, e)
            if tau == 0.0 and math.isinf(amax):                   # ideal: a velocity step
                t0.append(ts); A.append(0.0); B.append(0.0); dv.append(e)
                v = target
                continue
            if tau == 0.0:                                         # pure ramp
                t_sat = abs(e) / amax
                t0.append(ts); A.append(s * amax); B.append(0.0); dv.append(0.0)
                if ts + t_sat < te:
                    t0.append(ts + t_sat); A.append(0.0); B.append(0.0); dv.append(0.0)
                    v = target
                else:
                    v += s * amax * (te - ts)
                continue
            t_sat = 0.0 if math.isinf(amax) else max(0.0, (abs(e) - amax * tau) / amax)
            if t_sat > 0.0:
                t0.append(ts); A.append(s * amax); B.append(0.0); dv.append(0.0)
                if ts + t_sat >= te:
                    v += s * amax * (te - ts)
                    continue
                v += s * amax * t_sat
                e = target - v
            tx = ts + t_sat
            t0.append(tx); A.append(0.0); B.append(e / tau); dv.append(0.0)
            v = target - e * math.exp(-(te - tx) / tau)
        return AccelProfile(np.array(t0), np.array(A), np.array(B), np.array(dv),
                            0.0 if tau == 0 else 1.0 / tau, float(t_end_s))


@dataclass(frozen=True)
class AccelProfile:
    """Piecewise trolley acceleration a(t) = A_i + B_i exp(−(t − t_i)/τ) on [t_i, t_{i+1}),
    with a velocity jump dv_i at t_i; ``inv_tau`` = 1/τ (0 when there is no exponential part)."""

    t0_s: np.ndarray
    A: np.ndarray
    B: np.ndarray
    dv: np.ndarray
    inv_tau: float
    t_end_s: float

    @classmethod
    def velocity_steps(cls, times_s, dv_m_s, t_end_s: float) -> "AccelProfile":
        t = np.concatenate([[0.0], np.asarray(times_s, float)])
        d = np.concatenate([[0.0], np.asarray(dv_m_s, float)])
        z = np.zeros(t.size)
        return cls(t, z, z.copy(), d, 0.0, float(t_end_s))

    def kinematics(self, t_s) -> tuple[np.ndarray, np.ndarray]:
        """Trolley position and velocity (right-continuous) at query times (analytic)."""
        t = np.asarray(t_s, dtype=float)
        span = np.diff(np.append(self.t0_s, self.t_end_s))
        x0 = np.zeros(self.t0_s.size)
        v0 = np.zeros(self.t0_s.size)
        x, v = 0.0, 0.0
        for i in range(self.t0_s.size):           # few pieces: a plain loop is clearest
            v += self.dv[i]
            x0[i], v0[i] = x, v
            dx, dvv = self._advance(i, span[i])
            x += v * span[i] + dx
            v += dvv
        i = np.clip(np.searchsorted(self.t0_s, t, side="right") - 1, 0, None)
        s = t - self.t0_s[i]
        dx, dvv = self._advance(i, s)
        return x0[i] + v0[i] * s + dx, v0[i] + dvv

    def _advance(self, i, s):
        return lagged_piece(self.A[i], self.B[i], self.inv_tau, s)


@dataclass(frozen=True)
class PayloadBatch:
    """Step-end samples of a batch of integrated payloads (shape [runs, steps + 1])."""

    t_s: np.ndarray
    phi_rad: np.ndarray
    theta_rad: np.ndarray
    rel_x_m: np.ndarray
    profiles: tuple

    def residual_pp_m(self, window_start_s) -> np.ndarray:
        """Peak-to-peak of the container's relative horizontal position from each run's
        ``window_start_s`` to the end of its integration."""
        start = np.asarray(window_start_s, float)[:, None]
        inside = (self.t_s >= start - 1e-12)
        hi = np.where(inside, self.rel_x_m, -np.inf).max(axis=1)
        lo = np.where(inside, self.rel_x_m, np.inf).min(axis=1)
        return hi - lo


#: Graded steps inside an exponential piece: the first step is τ/4 and each next one 1.5× the
#: previous (up to ``max_step_s``), so RK4 resolves the drive's lag however short τ is, at a cost
#: that grows only with log(max_step/τ).
GRADED_FIRST_STEP_TAU = 0.25
GRADED_GROWTH = 1.5


def _local_steps(span: float, max_step_s: float, tau: float | None) -> np.ndarray:
    """Step lengths covering one piece (uniform, or graded from τ/4 for an exponential)."""
    if span <= 0.0:
        return np.empty(0)
    # tau 0 (a ramp-only drive has no lag; so does a bandwidth so large that 1/τ overflows):
    # graded steps from τ/4 = 0 would never advance
    if tau is None or not tau > 0.0 or tau * GRADED_FIRST_STEP_TAU >= max_step_s:
        n = int(np.ceil(span / max_step_s - 1e-12))
        return np.full(n, span / n)
    steps, h, s = [], tau * GRADED_FIRST_STEP_TAU, 0.0
    while s < span - 1e-15:
        if s + h >= span - 1e-15:
            steps.append(span - s)
            break
        steps.append(h)
        s += h
        h = min(h * GRADED_GROWTH, max_step_s)
    return np.array(steps)


def _step_grid(profile: AccelProfile, max_step_s: float):
    """Per-step arrays (t_start, h, A, B, t_piece, dv) with every piece boundary on the grid."""
    ends = np.append(profile.t0_s[1:], profile.t_end_s)
    span = np.maximum(ends - profile.t0_s, 0.0)
    tau = 1.0 / profile.inv_tau if 0.0 < profile.inv_tau < math.inf else None
    cols = {k: [] for k in ("t", "h", "A", "B", "tp", "dv")}
    carry = 0.0                       # a zero-length piece hands its jump to the next piece
    for i in range(span.size):
        hs = _local_steps(float(span[i]), max_step_s, tau if profile.B[i] != 0.0 else None)
        if hs.size == 0:
            carry += profile.dv[i]
            continue
        starts = profile.t0_s[i] + np.concatenate([[0.0], np.cumsum(hs[:-1])])
        dv = np.zeros(hs.size)
        dv[0] = profile.dv[i] + carry
        carry = 0.0
        cols["t"].append(starts); cols["h"].append(hs); cols["dv"].append(dv)
        cols["A"].append(np.full(hs.size, profile.A[i])); cols["B"].append(np.full(hs.size, profile.B[i]))
        cols["tp"].append(np.full(hs.size, profile.t0_s[i]))
    cat = {k: (np.concatenate(v) if v else np.empty(0)) for k, v in cols.items()}
    return cat["t"], cat["h"], cat["A"], cat["B"], cat["tp"], cat["dv"], carry


def integrate_rope_payload(params: CraneParameters, profiles, max_step_s: float, model: str,
                           hoist=None) -> PayloadBatch:
    """The same batch on a rope model of :mod:`shapegen.dynamics.masoud` (constrained core): each drive
    profile becomes the prescribed trolley motion u(t) (same pieces: ramps, lags, steps), the
    rope length is ``hoist`` (None: the crane's constant ℓ); all runs share one step grid that
    holds every run's piece boundaries."""
    from shapegen.dynamics.prescribed import RopeLength, TrolleyMotion
    from shapegen.dynamics.masoud import simulate_maneuvers
    profiles = tuple(profiles)
    motions = [TrolleyMotion(p.t0_s, p.A, p.B, p.dv, p.inv_tau) for p in profiles]
    rope = hoist if hoist is not None else RopeLength.constant(params.hoisting_length_m)
    t_end = max(p.t_end_s for p in profiles)
    sim = simulate_maneuvers(model, [params] * len(profiles), motions, [rope] * len(profiles),
                             t_end, max_step_s)
    # Each run is observed up to its own end, as in the padded double-pendulum batch.
    t = np.broadcast_to(sim.t_s, (len(profiles), sim.t_s.size)).copy()
    for r, p in enumerate(profiles):
        t[r] = np.minimum(t[r], p.t_end_s)
    rel = sim.container_rel_x_m.T.copy()
    for r, p in enumerate(profiles):
        after = sim.t_s > p.t_end_s
        if after.any():
            rel[r, after] = rel[r, np.argmax(after) - 1]
    return PayloadBatch(t, sim.rope_angle_rad.T.copy(), sim.container_angle_rad.T.copy(), rel, profiles)


#: Batches of up to this many runs integrate one run at a time in scalar Python arithmetic:
#: numpy's per-call overhead (≈ 1 µs per operation on arrays of a few elements, ≈ 30 per
#: evaluation) costs more than the arithmetic itself until a batch holds about this many runs.
SCALAR_MEMBERS = 8


def _rk4_member(c, K, any_dv, dv, H, HH, H6, acc0, acc_mid, acc_end):
    """One run of the batch RK4 in Python floats: [K, 2] of (φ, θ) at the steps' ends.

    ``c`` is the run's scalar coefficients (:meth:`~shapegen.dynamics.multibody._Coefficients.of`).
    Every operation is the batch's own, operand for operand and in the same order (the batch's
    :func:`~shapegen.dynamics.multibody._accelerations` with ``math`` for ``numpy``, its
    :func:`~shapegen.dynamics.multibody.velocity_jump`, the same RK4 combination): IEEE
    products, sums and quotients of doubles are the same in Python and numpy, and so are
    ``math.sin``/``math.cos`` and numpy's float64 sin/cos (both the C library's), so the run is bit for
    bit the one the batch computes (``tests/test_emulator_plants.py`` checks it)."""
    def acc(phi, dphi, theta, dtheta, xdd):
        return _accelerations(c, phi, dphi, theta, dtheta, xdd, math)

    dv, H, HH, H6 = dv.tolist(), H.tolist(), HH.tolist(), H6.tolist()
    acc0, acc_mid, acc_end = acc0.tolist(), acc_mid.tolist(), acc_end.tolist()
    jumps = any_dv.tolist()
    p = dp = th = dth = 0.0
    out = [None] * K
    for k in range(K):
        if jumps[k]:        # a few steps of a run: the batch's own function
            p, dp, th, dth = velocity_jump(c, np.array((p, dp, th, dth)), dv[k]).tolist()
        h, hh, am = H[k], HH[k], acc_mid[k]
        a1p, a1t = acc(p, dp, th, dth, acc0[k])
        k1 = (dp, a1p, dth, a1t)
        s = (p + hh * k1[0], dp + hh * k1[1], th + hh * k1[2], dth + hh * k1[3])
        a2p, a2t = acc(*s, am)
        k2 = (s[1], a2p, s[3], a2t)
        s = (p + hh * k2[0], dp + hh * k2[1], th + hh * k2[2], dth + hh * k2[3])
        a3p, a3t = acc(*s, am)
        k3 = (s[1], a3p, s[3], a3t)
        s = (p + h * k3[0], dp + h * k3[1], th + h * k3[2], dth + h * k3[3])
        a4p, a4t = acc(*s, acc_end[k])
        k4 = (s[1], a4p, s[3], a4t)
        h6 = H6[k]
        p = p + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        dp = dp + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        th = th + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        dth = dth + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        out[k] = (p, th)
    return np.array(out, float).reshape(K, 2)


def _rk4_batch(params, R, K, any_dv, DV, H, HH, H6, acc0, acc_mid, acc_end, out):
    """The whole batch in lockstep, one numpy pass per stage, into ``out`` [K+1, 2, R]."""
    deriv = StackedAccelerations(params, R)
    y = np.zeros((4, R))                        # rows: φ, φ̇, θ, θ̇
    k1, k2, k3, k4, ys, tmp = (np.empty((4, R)) for _ in range(6))
    for k in range(K):
        if any_dv[k]:
            y = velocity_jump(params, y.T, DV[:, k]).T
        h, hh = H[:, k], HH[:, k]
        a2 = acc_mid[:, k]
        deriv(y, acc0[:, k], k1)
        deriv(np.add(y, np.multiply(hh, k1, out=tmp), out=ys), a2, k2)
        deriv(np.add(y, np.multiply(hh, k2, out=tmp), out=ys), a2, k3)
        deriv(np.add(y, np.multiply(h, k3, out=tmp), out=ys), acc_end[:, k], k4)
        np.add(k2, k3, out=tmp)                 # k1 + 2 (k2 + k3) + k4, in this order
        np.multiply(2.0, tmp, out=tmp)
        np.add(k1, tmp, out=tmp)
        np.add(tmp, k4, out=tmp)
        y = y + np.multiply(H6[:, k], tmp, out=tmp)
        out[k + 1] = y[0::2]


def integrate_payload(params: CraneParameters, profiles, max_step_s: float = DEFAULT_MAX_STEP_S,
                      model: str = "multibody", hoist=None) -> PayloadBatch:
    """Integrate the nonlinear payload for a batch of acceleration profiles (one per run).

    All runs start at rest. Runs with fewer steps are padded with zero-length steps, which RK4
    leaves unchanged, so the whole batch advances in lockstep. ``params`` is one crane for the
    whole batch or a sequence with one crane per profile (a sweep of configurations in one
    pass): every run keeps its own step grid and coefficients, so it integrates bit for bit as
    it would alone. ``model`` other than ``multibody`` runs the rope models
    (:func:`integrate_rope_payload`, one crane).
    """
    if model != "multibody":
        return integrate_rope_payload(params, profiles, max_step_s, model, hoist)
    profiles = tuple(profiles)
    per_run = not isinstance(params, CraneParameters)
    cranes = params
    if per_run:
        cranes = tuple(params)
        if len(cranes) != len(profiles):
            raise ValueError("one crane per profile, or one crane for the batch")
        params = batch_coefficients(cranes)      # built once, not at every stage
    grids = [_step_grid(p, max_step_s) for p in profiles]
    K = max(g[0].size for g in grids)
    R = len(profiles)
    T0 = np.empty((R, K)); H = np.zeros((R, K)); A = np.zeros((R, K)); B = np.zeros((R, K))
    TP = np.zeros((R, K)); DV = np.zeros((R, K))
    inv_tau = np.array([p.inv_tau for p in profiles])
    for r, (ts, h, a, b, tp, dv, _carry) in enumerate(grids):
        k = ts.size
        T0[r, :k], H[r, :k], A[r, :k], B[r, :k], TP[r, :k], DV[r, :k] = ts, h, a, b, tp, dv
        T0[r, k:] = profiles[r].t_end_s
        TP[r, k:] = profiles[r].t_end_s
    any_dv = np.any(DV != 0.0, axis=0)
    any_exp = bool(np.any(B != 0.0))

    out = np.zeros((K + 1, 2, R))
    t_out = np.zeros((K + 1, R))

    # Trolley acceleration at the RK4 stage times (start, middle, end of each step), all at once.
    def stage(c):
        if not any_exp:
            return A
        return A + B * np.exp(-(T0 + c * H - TP) * inv_tau[:, None])
    acc0, acc_mid, acc_end = stage(0.0), stage(0.5), stage(1.0)

    t_out[1:] = (T0 + H).T
    HH, H6 = 0.5 * H, H / 6.0
    if R <= SCALAR_MEMBERS:
        for r in range(R):
            member = _Coefficients.of(cranes[r] if per_run else cranes)
            out[1:, :, r] = _rk4_member(member, K, any_dv, DV[r], H[r], HH[r], H6[r], acc0[r], acc_mid[r],
                                        acc_end[r])
    else:
        _rk4_batch(params, R, K, any_dv, DV, H, HH, H6, acc0, acc_mid, acc_end, out)
    out_phi, out_th, t_out = out[:, 0].T, out[:, 1].T, t_out.T
    if per_run:
        rel = np.array([container_relative_x_m(p, out_phi[r], out_th[r]) for r, p in enumerate(cranes)])
    else:
        rel = container_relative_x_m(cranes, out_phi, out_th)
    return PayloadBatch(t_out, out_phi, out_th, rel, profiles)
