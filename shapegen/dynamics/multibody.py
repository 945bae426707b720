"""Nonlinear planar multibody model of the trolley–spreader–container payload (§2.4).

Topology (the paper's Simscape model): the trolley moves horizontally with a prescribed motion
x(t) → revolute joint O → massless rigid hoisting link ℓ → spreader point mass m_s at A →
revolute joint A → container rigid body (mass m, I_C = m(a² + d²)/12, centre of mass C at R
below A along the body axis). Two degrees of freedom, q = [φ, θ] (link angle, angle of A→C from
the vertical), no small-angle approximation. Positions (y down)::

    r_A = (x − ℓ sin φ, ℓ cos φ),      r_C = r_A + R (−sin θ, cos θ)

The Euler–Lagrange equations of T = ½ m_s |v_A|² + ½ m |v_C|² + ½ I_C θ̇²,
V = −(m + m_s) g ℓ cos φ − m g R cos θ, with M_t = m + m_s and δ = φ − θ::

    M_t ℓ² φ̈ + m ℓ R cos δ θ̈ + m ℓ R sin δ θ̇² + M_t g ℓ sin φ = M_t ℓ cos φ ẍ
    m ℓ R cos δ φ̈ + (m R² + I_C) θ̈ − m ℓ R sin δ φ̇² + m g R sin θ = m R cos θ ẍ

Only the trolley *acceleration* enters (the payload does not feel a constant trolley velocity).

Velocity steps. A bang–off–bang velocity command makes ẋ jump. These jumps are handled
EXACTLY as impulsive events, not as 1 ms ramps: integrating the equations over an impulse of
vanishing duration, the angles are continuous and the generalised momenta
p = M(q) q̇ − b(q) ẋ are continuous, so the rates jump by Δq̇ = M(q)⁻¹ b(q) Δẋ with
b(q) = [M_t ℓ cos φ, m R cos θ]. Between events the trolley acceleration is constant and each
smooth segment is integrated on its own with a tight-tolerance DOP853, so the integrator never
has to resolve a discontinuity.

State vectors are ``[φ, φ̇, θ, θ̇]`` (rad, rad/s) along the last axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError

#: Relative / absolute tolerances of the smooth-segment integrator. Chosen so that the free
#: model conserves energy to < 1e-8 of the oscillation energy over 300 s (tests) while a 56 s
#: shaped maneuver runs in a fraction of a second.
RTOL = 1e-10
ATOL = 1e-12
#: Default output rate of :func:`simulate_trolley` when ``t_eval`` is not given.
DEFAULT_RATE_HZ = 100.0
#: Sampling rate of the hold window in :func:`maneuver_residual`; the peak-to-peak error of a
#: sampled sinusoid of frequency f is ≈ (π f / rate)²/2, i.e. < 1e-5 of the amplitude at 0.6 Hz.
RESIDUAL_RATE_HZ = 400.0


@dataclass(frozen=True)
class _Coefficients:
    """The constant coefficients of the equations of motion."""

    mt_l2: float      # M_t ℓ²
    mlr: float        # m ℓ R
    j_a: float        # m R² + I_C (container inertia about A)
    mt_gl: float      # M_t g ℓ
    mgr: float        # m g R
    mt_l: float       # M_t ℓ
    mr: float         # m R
    length_m: float
    offset_m: float

    @classmethod
    @lru_cache(maxsize=256)   # CraneParameters is frozen (hashable); callers in RK4 loops reuse it
    def of(cls, p: CraneParameters) -> "_Coefficients":
        m, ms, ell, r, g = (p.container_mass_kg, p.spreader_mass_kg, p.hoisting_length_m,
                            p.offset_m, p.g)
        mt = m + ms
        return cls(mt * ell * ell, m * ell * r, m * r * r + p.container_inertia_kgm2,
                   mt * g * ell, m * g * r, mt * ell, m * r, ell, r)

    @classmethod
    def stack(cls, params) -> "_Coefficients":
        """Arrays over a batch of cranes (one per member): each element is exactly the scalar
        of :meth:`of`, so a member integrates bit for bit as it would alone."""
        cs = [cls.of(p) for p in params]
        return cls(*(np.array([getattr(c, f.name) for c in cs]) for f in fields(cls)))


def batch_coefficients(params) -> _Coefficients:
    """The equations' coefficients of a batch of cranes (one per member along the last axis of
    the state arrays), built once: pass the result as ``params`` to :func:`payload_accelerations`
    and :func:`velocity_jump` inside an integration loop instead of the sequence."""
    return _Coefficients.stack(params)


def _coefficients(params) -> _Coefficients:
    """One crane's coefficients, or arrays over a batch (a sequence of cranes, or their
    :func:`batch_coefficients`)."""
    if isinstance(params, CraneParameters):
        return _Coefficients.of(params)
    if isinstance(params, _Coefficients):
        return params
    return _Coefficients.stack(params)


def payload_accelerations(params: CraneParameters, phi, dphi, theta, dtheta, trolley_accel_m_s2):
    """(φ̈, θ̈) of the full nonlinear model, numpy-vectorised (all arguments broadcast).

    Parameters
    ----------
    params : the crane, or a sequence of cranes (one per member of a batch: the last axis).
    phi, dphi, theta, dtheta : angles (rad) and rates (rad/s).
    trolley_accel_m_s2 : prescribed trolley acceleration ẍ.
    """
    c = _coefficients(params)
    return _accelerations(c, np.asarray(phi, float), np.asarray(dphi, float),
                          np.asarray(theta, float), np.asarray(dtheta, float),
                          np.asarray(trolley_accel_m_s2, float), np)


def _accelerations(c: _Coefficients, phi, dphi, theta, dtheta, xdd, lib):
    """Solve the 2×2 mass-matrix system in closed form (``lib`` = numpy or math)."""
    d = phi - theta
    cd, sd = lib.cos(d), lib.sin(d)
    m12 = c.mlr * cd
    r1 = c.mt_l * lib.cos(phi) * xdd - c.mlr * sd * dtheta * dtheta - c.mt_gl * lib.sin(phi)
    r2 = c.mr * lib.cos(theta) * xdd + c.mlr * sd * dphi * dphi - c.mgr * lib.sin(theta)
    det = c.mt_l2 * c.j_a - m12 * m12      # > 0: (m_s ℓ² + m ℓ² sin²δ) j_a + m ℓ² I_C cos²δ
    return (c.j_a * r1 - m12 * r2) / det, (c.mt_l2 * r2 - m12 * r1) / det


class StackedAccelerations:
    """The right-hand side d/dt [φ, φ̇, θ, θ̇] of a batch for fixed-step loops (state ``[4, R]``,
    rows φ, φ̇, θ, θ̇, one column per member), written into a caller's buffer.

    Why: an RK4 loop over a few members pays numpy's per-call overhead, not arithmetic, and
    :func:`payload_accelerations` makes ~35 calls per evaluation. This makes ~20 by stacking the
    two rows of each line of :func:`_accelerations` (the sines and cosines of φ, θ, δ in one call
    each; r₁ and r₂ as one [2, R] expression) and by computing the constant M_t ℓ² j_A once. Every
    element is the same IEEE product, sum or quotient of the same operands in the same order —
    −((m ℓ R sin δ) θ̇) θ̇ is ((−m ℓ R sin δ) θ̇) θ̇, x − y is x + (−y) — so the result is bit for
    bit :func:`payload_accelerations`'s (a test compares them).
    """

    def __init__(self, params, members: int):
        c = _coefficients(params)

        def row(v):
            return np.broadcast_to(np.asarray(v, float), (members,)).copy()
        self._mlr = row(c.mlr)
        self._cos_coef = np.stack([row(c.mt_l), row(c.mr)])        # × cos φ, cos θ, × ẍ
        self._sin_coef = np.stack([row(c.mt_gl), row(c.mgr)])      # × sin φ, sin θ
        self._inertia = np.stack([row(c.j_a), row(c.mt_l2)])       # × r₁, r₂
        self._mass_det = row(c.mt_l2 * c.j_a)
        self._angles = np.empty((3, members))                       # φ, θ, δ
        self._coupling = np.empty((2, members))                     # −m ℓ R sin δ, m ℓ R sin δ

    def __call__(self, s, xdd, out):
        """``out`` ← d/dt ``s`` under the trolley accelerations ``xdd`` [R]; returns ``out``."""
        ang = self._angles
        ang[0] = s[0]
        ang[1] = s[2]
        np.subtract(s[0], s[2], out=ang[2])
        sn, cs = np.sin(ang), np.cos(ang)
        m12 = self._mlr * cs[2]
        cp = self._coupling
        np.multiply(self._mlr, sn[2], out=cp[1])
        np.negative(cp[1], out=cp[0])
        rates = s[3::-2]                                            # θ̇, φ̇
        r = (self._cos_coef * cs[:2]) * xdd + (cp * rates) * rates - self._sin_coef * sn[:2]
        det = self._mass_det - m12 * m12
        out[0] = s[1]
        out[2] = s[3]
        np.divide(self._inertia * r - m12 * r[::-1], det, out=out[1::2])
        return out


def velocity_jump(params: CraneParameters, state, dv_m_s):
    """State just after an impulsive trolley velocity step ``dv_m_s`` (exact, not a ramp).

    The angles are continuous; the rates jump by Δq̇ = M(q)⁻¹ b(q) Δẋ (continuity of the
    generalised momenta through the impulse). ``state`` is ``[φ, φ̇, θ, θ̇]`` along the last
    axis (any leading shape); ``dv_m_s`` broadcasts against the leading shape. ``params`` may
    be a sequence of cranes, one per member along the last leading axis.
    """
    c = _coefficients(params)
    s = np.array(state, dtype=float, copy=True)
    phi, theta = s[..., 0], s[..., 2]
    dv = np.asarray(dv_m_s, dtype=float)
    m12 = c.mlr * np.cos(phi - theta)
    b1, b2 = c.mt_l * np.cos(phi) * dv, c.mr * np.cos(theta) * dv
    det = c.mt_l2 * c.j_a - m12 * m12
    s[..., 1] = s[..., 1] + (c.j_a * b1 - m12 * b2) / det
    s[..., 3] = s[..., 3] + (c.mt_l2 * b2 - m12 * b1) / det
    return s


def mechanical_energy_j(params: CraneParameters, state, trolley_v_m_s=0.0):
    """T + V of the payload (J), V = 0 at the hanging equilibrium; vectorised over ``state``."""
    c = _Coefficients.of(params)
    s = np.asarray(state, dtype=float)
    phi, dphi, theta, dtheta = s[..., 0], s[..., 1], s[..., 2], s[..., 3]
    v = np.asarray(trolley_v_m_s, dtype=float)
    # ½ M_t |v_A|² + ½ m (2 v_A·ω×r_AC + R²θ̇²) + ½ I_C θ̇², expanded in the coordinates.
    mt = c.mt_l / c.length_m
    m = c.mr / c.offset_m
    ell, r = c.length_m, c.offset_m
    kinetic = (0.5 * mt * (v * v - 2 * v * ell * np.cos(phi) * dphi + ell * ell * dphi * dphi)
               + m * (-v * r * np.cos(theta) * dtheta + ell * r * np.cos(phi - theta) * dphi * dtheta)
               + 0.5 * c.j_a * dtheta * dtheta)
    potential = c.mt_gl * (1.0 - np.cos(phi)) + c.mgr * (1.0 - np.cos(theta))
    return kinetic + potential


def container_relative_x_m(params: CraneParameters, phi, theta):
    """Horizontal position of the container's centre of mass relative to the trolley (m)."""
    return -(params.hoisting_length_m * np.sin(phi) + params.offset_m * np.sin(theta))


@dataclass(frozen=True)
class TrolleySimulation:
    """Time histories of a prescribed trolley maneuver (all arrays share ``t_s``).

    Values at an event instant are those just after the event (right-continuous).
    """

    t_s: np.ndarray
    trolley_x_m: np.ndarray
    trolley_v_m_s: np.ndarray
    phi_rad: np.ndarray
    dphi_rad_s: np.ndarray
    theta_rad: np.ndarray
    dtheta_rad_s: np.ndarray
    container_rel_x_m: np.ndarray    # container COM horizontal displacement relative to the trolley
    final_state: np.ndarray          # [φ, φ̇, θ, θ̇] at t_end
    nfev: int                        # right-hand-side evaluations (cost figure)

    @property
    def state(self) -> np.ndarray:
        """[N, 4] array of [φ, φ̇, θ, θ̇]."""
        return np.column_stack([self.phi_rad, self.dphi_rad_s, self.theta_rad, self.dtheta_rad_s])


def _as_1d(name: str, values, n: int | None = None) -> np.ndarray:
    a = np.atleast_1d(np.asarray(values, dtype=float))
    if a.ndim != 1:
        raise UserError(f"{name}: must be a 1-D sequence")
    if n is not None and a.size != n:
        raise UserError(f"{name}: expected {n} values (one per knot), got {a.size}")
    if not np.all(np.isfinite(a)):
        raise UserError(f"{name}: values must be finite")
    return a


def simulate_trolley(params: CraneParameters, knots_s, accel_m_s2, dv_m_s=None, t_end_s=None,
                     y0=None, t_eval=None, rtol: float = RTOL, atol: float = ATOL) -> TrolleySimulation:
    """Simulate the payload under a prescribed trolley motion.

    The trolley starts at rest at x = 0 at t = 0. At each knot t_k (sorted, ≥ 0) its velocity
    first jumps by ``dv_m_s[k]`` (an exact impulsive event), then its acceleration is
    ``accel_m_s2[k]`` until the next knot (the last one holds to ``t_end_s``). Before the first
    knot the acceleration is zero. This covers a bang–off–bang velocity command (jumps only)
    and a ramp-limited drive (accelerations only), or a mix.

    Parameters
    ----------
    params : the crane.
    knots_s : event instants (s), non-decreasing, ≥ 0.
    accel_m_s2 : trolley acceleration on [t_k, t_{k+1}) (m/s²), one per knot.
    dv_m_s : trolley velocity jump at t_k (m/s), one per knot; default none.
    t_end_s : end of the simulation; default last knot + 20 s.
    y0 : initial payload state [φ, φ̇, θ, θ̇] at t = 0; default at rest.
    t_eval : output instants in [0, t_end_s]; default a uniform 100 Hz grid including t_end_s.
    rtol, atol : integrator tolerances of every smooth segment.
    """
    knots = _as_1d("knots_s", knots_s)
    if knots.size == 0:
        knots = np.zeros(1)
        accel_m_s2 = [0.0]
    if np.any(np.diff(knots) < 0) or knots[0] < 0:
        raise UserError("knots_s: must be non-decreasing and ≥ 0")
    accel = _as_1d("accel_m_s2", accel_m_s2, knots.size)
    jumps = np.zeros_like(knots) if dv_m_s is None else _as_1d("dv_m_s", dv_m_s, knots.size)
    t_end = float(knots[-1] + 20.0) if t_end_s is None else float(t_end_s)
    if not math.isfinite(t_end) or t_end < knots[-1]:
        raise UserError(f"t_end_s: must be a finite time ≥ the last knot ({knots[-1]:g} s)")
    if t_eval is None:
        t_out = np.arange(0.0, t_end, 1.0 / DEFAULT_RATE_HZ)
        t_out = np.append(t_out, t_end) if t_out[-1] < t_end else t_out
    else:
        t_out = _as_1d("t_eval", t_eval)
        if np.any(np.diff(t_out) < 0) or (t_out.size and (t_out[0] < 0 or t_out[-1] > t_end)):
            raise UserError("t_eval: must be sorted and inside [0, t_end_s]")
    state = np.zeros(4) if y0 is None else _as_1d("y0", y0, 4).copy()

    # Segment boundaries: 0, the knots, t_end. Segment j runs [edges[j], edges[j+1]) with
    # acceleration seg_acc[j]; the jump seg_dv[j] is applied at its start.
    edges = np.concatenate([[0.0], knots, [t_end]])
    seg_acc = np.concatenate([[0.0], accel])
    seg_dv = np.concatenate([[0.0], jumps])

    from scipy.integrate import solve_ivp   # on first use: importing it costs ~0.3 s of start-up
    c = _Coefficients.of(params)
    out = np.empty((t_out.size, 4))
    x_out = np.empty(t_out.size)
    v_out = np.empty(t_out.size)
    x, v = 0.0, 0.0
    nfev = 0
    n_seg = edges.size - 1
    for j in range(n_seg):
        ta, tb, a = float(edges[j]), float(edges[j + 1]), float(seg_acc[j])
        if seg_dv[j] != 0.0:
            state = velocity_jump(params, state, seg_dv[j])
            v += float(seg_dv[j])
        last = j == n_seg - 1
        # Output samples owned by this segment: [ta, tb), and tb itself for the last one.
        lo = np.searchsorted(t_out, ta, side="left")
        hi = np.searchsorted(t_out, tb, side="right" if last else "left")
        if tb > ta:
            pts = t_out[lo:hi]
            rhs = _segment_rhs(c, a)
            sol = solve_ivp(rhs, (ta, tb), state, method="DOP853", rtol=rtol, atol=atol,
                            dense_output=pts.size > 0)
            if sol.status != 0:  # pragma: no cover - DOP853 on a smooth ODE does not fail
                raise RuntimeError(f"integration failed on [{ta}, {tb}]: {sol.message}")
            nfev += sol.nfev
            if pts.size:
                out[lo:hi] = sol.sol(pts).T
            state = sol.y[:, -1].copy()
        elif hi > lo:
            out[lo:hi] = state
        dt = t_out[lo:hi] - ta
        x_out[lo:hi] = x + v * dt + 0.5 * a * dt * dt
        v_out[lo:hi] = v + a * dt
        span = tb - ta
        x += v * span + 0.5 * a * span * span
        v += a * span
    rel = container_relative_x_m(params, out[:, 0], out[:, 2])
    return TrolleySimulation(t_out, x_out, v_out, out[:, 0], out[:, 1], out[:, 2], out[:, 3],
                             rel, state, nfev)


def _segment_rhs(c: _Coefficients, xdd: float):
    """Scalar right-hand side for one constant-acceleration segment (math, not numpy: the
    integrator calls it with one state at a time and scalar math is ~10× faster there)."""
    def rhs(_t, y):
        phi, dphi, theta, dtheta = y
        ddphi, ddtheta = _accelerations(c, phi, dphi, theta, dtheta, xdd, math)
        return [dphi, ddphi, dtheta, ddtheta]
    return rhs


def maneuver_events(shaper_times, shaper_amps, distance_m: float, speed_m_s: float):
    """Trolley velocity jumps (times, Δv) of the shaped joystick press and release.

    The press transition is the shaper applied to a velocity step of ``speed_m_s``; the release
    is its negative, shifted by the hold time T₀ = distance/speed. Coincident jumps are merged.
    Without a shaper (``shaper_times is None``) the command is a single step each way.
    """
    from shapegen.shaping.grid import maneuver_toggles
    if shaper_times is None:
        times, amps = np.zeros(1), np.ones(1)
    else:
        times = _as_1d("shaper_times", shaper_times)
        amps = _as_1d("shaper_amps", shaper_amps, times.size)
    hold = distance_m / speed_m_s
    t, a = maneuver_toggles(times, amps, hold)
    return t, speed_m_s * a


def maneuver_residual(params: CraneParameters, shaper_times=None, shaper_amps=None,
                      distance_m: float = 16.0, speed_m_s: float = 2.0, hold_s: float = 20.0) -> float:
    """Peak-to-peak residual sway (m) of a press/release maneuver (interfaces.md ``simulate``).

    The velocity command is ``speed_m_s`` held for distance/speed seconds, shaped at both the
    press and the release transitions; the figure is the peak-to-peak horizontal displacement
    of the container's centre of mass relative to the trolley over the ``hold_s`` seconds that
    follow the trolley's stop (its last velocity jump). ``shaper_times=None`` is unshaped.

    Parameters
    ----------
    params : CraneParameters
        The crane at the geometry to simulate.
    shaper_times, shaper_amps : array_like, optional
        The UM command (s, ±1); None for the unshaped maneuver.
    distance_m, speed_m_s : float
        The move: ``speed_m_s`` held for ``distance_m / speed_m_s`` seconds.
    hold_s : float
        Observation time after the trolley has stopped (s).

    Returns
    -------
    float
        Peak-to-peak residual sway of the container's centre of mass relative to the trolley (m).
    """
    for name, value in (("distance_m", distance_m), ("speed_m_s", speed_m_s), ("hold_s", hold_s)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{name}: must be a positive finite number, got {value!r}")
    t_jump, dv = maneuver_events(shaper_times, shaper_amps, distance_m, speed_m_s)
    t_stop = float(t_jump[-1])
    n = int(math.ceil(hold_s * RESIDUAL_RATE_HZ))
    t_hold = np.linspace(t_stop, t_stop + hold_s, n + 1)
    sim = simulate_trolley(params, t_jump, np.zeros_like(t_jump), dv, t_end_s=t_stop + hold_s,
                           t_eval=t_hold)
    rel = sim.container_rel_x_m
    return float(rel.max() - rel.min())
