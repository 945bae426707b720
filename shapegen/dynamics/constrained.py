"""A small planar constrained-multibody core (§2.4, eqs. 14–16), batched over configurations.

Bodies are rigid, each with mass m_i and inertia I_i about its centre of mass, and three
generalized coordinates (x_i, y_i, θ_i): the centre of mass in the inertial frame (x along the
trolley travel, y DOWN, as in :mod:`shapegen.dynamics.multibody`) and the rotation from the vertical.
A body-fixed point s = (s_x, s_y) sits at r_i + A(θ_i) s, A the rotation matrix; s_y > 0 is
below the centre of mass when θ = 0.

Two constraint kinds, enough for every rope-and-hinge suspension of the paper:

* **rope** k — body i's point s_k is a prescribed distance L(t) from the trolley point
  (u(t) + c_k, 0) (eq. 14):  Φ_k = |d_k|² − L², d_k = r_i + A s_k − (u + c_k, 0).
  The row is divided by 2L (the same zero set; the Jacobian rows become unit rope directions,
  which keeps the KKT matrix well scaled against masses of 10⁴ kg and Φ in metres of rope).
* **revolute** j — body i's point s_i coincides with body k's point s_k (two rows).

For every constraint the code gives Φ(q, t), its Jacobian D = ∂Φ/∂q, the explicit time
derivative Φ_t (the trolley speed u̇ and the hoisting speed L̇ enter here) and
γ = −(Ḋ q̇ + 2 Φ_qt q̇ + Φ_tt) (for time-independent constraints the paper's −Ḋ q̇), so that
Φ̈ = D q̈ − γ. The accelerations come from the augmented system of eq. (16)::

    [ M  −Dᵀ ] [ q̈ ]   [ hᵉ ]
    [ D   0  ] [ λ  ] = [ γ  ]        hᵉ = gravity, M = diag(m, m, I) per body

solved by an LU factorisation of the KKT matrix at every evaluation (``numpy.linalg.solve``
on the stacked batch; LAPACK gesv), never by forming M⁻¹ or a general inverse. The KKT matrix
stays regular when a body has no rotational inertia (a point-mass spreader), which the
Schur-complement form D M⁻¹ Dᵀ would not.

Drift control: **projection**, not Baumgarte. After every step the coordinates are projected
onto Φ(q, t) = 0 (one Newton step of the M-metric minimum-norm correction
[M Dᵀ; D 0][Δq; μ] = [0; −Φ], which converges quadratically from the ~1e-9 m RK4 error to
round-off) and the velocities onto Φ̇ = D q̇ + Φ_t = 0 (the same KKT matrix, exactly linear).
Why: Baumgarte's γ − 2αΦ̇ − β²Φ adds artificial constraint dynamics whose gains must be tuned
to the step and still leaves a residual of the order of the integration error; the projection
leaves round-off (the tests ask for |Φ| ≤ 1e-9 m over 300 s) and, being M-orthogonal, does not
feed energy into the motion (energy drift ≤ 1e-6 over 300 s is a test).

Events: the velocity projection IS the impulsive event. When the trolley speed u̇ (a velocity
step of the ON/OFF command) or the hoisting speed L̇ (a kink of the hoist profile) jumps, the
constraint impulse Λ changes the velocities by M Δq̇ = Dᵀ Λ such that D q̇⁺ + Φ_t⁺ = 0: the
minimum-kinetic-energy (momentum-continuous) jump, the same exact treatment the double
pendulum of :mod:`shapegen.dynamics.multibody` applies with its Δq̇ = M⁻¹ b Δẋ. The step grid holds every
event instant, so no step straddles a discontinuity.

Integration: a fixed-step explicit Runge–Kutta between projections — classical RK4 (the rope
models use 50 ms for maneuvers: the fastest mode, ≤ 0.7 Hz, sees a phase error of (ωh)⁴/120 ≤ 2e-5
per radian) or Dormand–Prince's 8th-order tableau for long free-sway records (``method="rk8"``);
the whole batch advances in lockstep in one numpy pass per stage.

The prescribed inputs u(t) and L(t) (pieces, events) are :mod:`shapegen.dynamics.prescribed`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shapegen.dynamics.prescribed import RopeLength, TrolleyMotion


#: Batches of up to this many members evaluate the constraint terms member by member in Python
#: floats (:meth:`PlanarSystem._scalar_terms`); larger ones in one numpy pass over the batch.
SCALAR_MEMBERS = 8


# ---------------------------------------------------------------------------------------------
# The system: topology fixed, parameters batched
# ---------------------------------------------------------------------------------------------
class PlanarSystem:
    """Rigid bodies, ropes to the trolley and revolute joints, for a batch of B configurations
    that share one topology (parameters are arrays with a leading batch axis).

    Parameters
    ----------
    masses_kg, inertias_kgm2 : [B, nb].
    ropes : per rope (body index, body-fixed point [B, 2] or [2], trolley anchor [B] or scalar).
    joints : per joint (body i, point on i, body k, point on k).
    g : [B] gravitational acceleration (along +y, down).

    Every evaluation handles all constraint points at once (rope points, then both points of
    each joint) and writes the Jacobian's variable entries straight into a copy of the KKT
    template (M and the constant ±1 entries of the joints are preset): the per-evaluation cost
    is a dozen numpy operations and one batched LU solve, whatever the topology.
    """

    def __init__(self, masses_kg, inertias_kgm2, ropes, joints, g):
        self.mass = np.atleast_2d(np.asarray(masses_kg, float))
        self.inertia = np.atleast_2d(np.asarray(inertias_kgm2, float))
        self.B, self.nb = self.mass.shape
        if self.inertia.shape != self.mass.shape:
            raise ValueError("masses and inertias must have the same [batch, body] shape")
        B, n = self.B, 3 * self.nb
        self.n = n
        self.nr, self.nj = len(ropes), len(joints)
        self.nc = self.nr + 2 * self.nj
        if self.nc >= n:
            raise ValueError("the constraints leave no degree of freedom")
        self.g = np.broadcast_to(np.asarray(g, float), (B,)).copy()
        bodies = [int(r[0]) for r in ropes]
        pts = [np.broadcast_to(np.asarray(r[1], float), (B, 2)) for r in ropes]
        for j in joints:
            bodies += [int(j[0]), int(j[2])]
            pts += [np.broadcast_to(np.asarray(j[1], float), (B, 2)),
                    np.broadcast_to(np.asarray(j[3], float), (B, 2))]
        self.point_body = np.array(bodies, dtype=int)
        P = np.stack(pts, axis=1) if pts else np.zeros((B, 0, 2))
        self.sx, self.sy = P[..., 0].copy(), P[..., 1].copy()
        self.rope_anchor = (np.stack([np.broadcast_to(np.asarray(r[2], float), (B,)) for r in ropes], 1)
                            if ropes else np.zeros((B, 0)))
        self._ix, self._iy, self._it = 3 * self.point_body, 3 * self.point_body + 1, 3 * self.point_body + 2
        self.rope_body = bodies[:self.nr]
        m_diag = np.empty((B, n))
        m_diag[:, 0::3] = self.mass
        m_diag[:, 1::3] = self.mass
        m_diag[:, 2::3] = self.inertia
        self.m_diag = m_diag
        self.h_ext = np.zeros((B, n))
        self.h_ext[:, 1::3] = self.mass * self.g[:, None]
        # KKT template [M −Dᵀ; D 0] with the constant joint entries; (row, col) of the variable
        # Jacobian entries in the order _jacobian_values produces them.
        N = n + self.nc
        K = np.zeros((B, N, N))
        K[:, np.arange(n), np.arange(n)] = m_diag
        rows, cols = [], []
        for k in range(self.nr):
            b = bodies[k]
            rows += [k, k, k]
            cols += [3 * b, 3 * b + 1, 3 * b + 2]
        for j in range(self.nj):
            r = self.nr + 2 * j
            bi, bk = bodies[self.nr + 2 * j], bodies[self.nr + 2 * j + 1]
            for c, sign in ((3 * bi, 1.0), (3 * bk, -1.0)):
                K[:, n + r, c] = sign
                K[:, n + r + 1, c + 1] = sign
                K[:, c, n + r] = -sign
                K[:, c + 1, n + r + 1] = -sign
            rows += [r, r + 1, r, r + 1]
            cols += [3 * bi + 2, 3 * bi + 2, 3 * bk + 2, 3 * bk + 2]
        self._kkt = K
        self._D_const = K[:, n:, :n].copy()
        rows, cols = np.array(rows, int), np.array(cols, int)
        self._flat_D = (n + rows) * N + cols                  # D block
        self._flat_DT = cols * N + (n + rows)                 # −Dᵀ block
        self._jrows, self._jcols = rows, cols
        self._work, self._rhs = {}, {}           # per batch size: KKT and right-hand side buffers
        # Per member, per constraint point: (x, y, θ index, s_x, s_y), and the rope anchors, as
        # Python floats for the scalar kernel (_scalar_terms).
        self._member_points = [[(int(i), int(j), int(k), float(x), float(y))
                                for i, j, k, x, y in zip(self._ix, self._iy, self._it, sx, sy)]
                               for sx, sy in zip(self.sx, self.sy)]
        self._member_anchors = self.rope_anchor.tolist()

    # -- kinematics ---------------------------------------------------------------------------
    def _points(self, q):
        """World positions and A s of every constraint point ([B, P] each)."""
        th = q[:, self._it]
        c, sn = np.cos(th), np.sin(th)
        ax = c * self.sx - sn * self.sy
        ay = sn * self.sx + c * self.sy
        return q[:, self._ix] + ax, q[:, self._iy] + ay, ax, ay

    def world_point(self, q, body: int, s):
        """r_i + A(θ_i) s and A(θ_i) s ([B, 2] each) for one body-fixed point s [B, 2]."""
        th = q[:, 3 * body + 2]
        c, sn = np.cos(th), np.sin(th)
        a = np.stack([c * s[:, 0] - sn * s[:, 1], sn * s[:, 0] + c * s[:, 1]], axis=1)
        return q[:, 3 * body:3 * body + 2] + a, a

    def constraints(self, q, u, L):
        """Φ(q, t) [B, nc]: rope rows (|d|² − L²)/(2L) (m), joint rows (m)."""
        if q.shape[0] <= SCALAR_MEMBERS:
            return self._scalar_terms(q, q, u, u, u, L, L, L, constraints=True)
        px, py, _, _ = self._points(q)
        nr = self.nr
        dx = px[:, :nr] - (u[:, None] + self.rope_anchor)
        dy = py[:, :nr]
        out = np.empty((q.shape[0], self.nc))
        out[:, :nr] = (dx * dx + dy * dy - L[:, None] ** 2) / (2.0 * L[:, None])
        out[:, nr::2] = px[:, nr::2] - px[:, nr + 1::2]
        out[:, nr + 1::2] = py[:, nr::2] - py[:, nr + 1::2]
        return out

    def rope_length_error_m(self, q, u, L):
        """|d_k| − L per rope ([B, nr]) and the gap of each joint ([B, nj]): the physical residual."""
        px, py, _, _ = self._points(q)
        nr = self.nr
        rope = np.hypot(px[:, :nr] - (u[:, None] + self.rope_anchor), py[:, :nr]) - L[:, None]
        gaps = np.hypot(px[:, nr::2] - px[:, nr + 1::2], py[:, nr::2] - py[:, nr + 1::2])
        return rope, gaps

    def _jacobian_values(self, q, v, u, ud, udd, L, Ld, Ldd, need_gamma=True, need_phit=True):
        """Variable Jacobian entries [B, E] (order of ``_flat_D``), Φ_t [B, nc] (None unless
        ``need_phit``), γ [B, nc] (None unless ``need_gamma``)."""
        if q.shape[0] <= SCALAR_MEMBERS:
            return self._scalar_terms(q, v, u, ud, udd, L, Ld, Ldd, need_gamma=need_gamma,
                                      need_phit=need_phit)
        px, py, ax, ay = self._points(q)
        nr = self.nr
        dx = px[:, :nr] - (u[:, None] + self.rope_anchor)
        dy = py[:, :nr]
        rax, ray = ax[:, :nr], ay[:, :nr]
        inv = 1.0 / L[:, None]
        Bq = q.shape[0]
        E = self._flat_D.size
        vals = np.empty((Bq, E))
        vals[:, 0:3 * nr:3] = dx * inv
        vals[:, 1:3 * nr:3] = dy * inv
        vals[:, 2:3 * nr:3] = (dy * rax - dx * ray) * inv        # d·(B s), B s = (−a_y, a_x)
        jx, jy = ax[:, nr:], ay[:, nr:]
        o = 3 * nr
        vals[:, o + 0::4] = -jy[:, 0::2]
        vals[:, o + 1::4] = jx[:, 0::2]
        vals[:, o + 2::4] = jy[:, 1::2]
        vals[:, o + 3::4] = -jx[:, 1::2]
        phit = None
        if need_phit:
            phit = np.zeros((Bq, self.nc))
            phit[:, :nr] = -dx * ud[:, None] * inv - Ld[:, None]
        if not need_gamma:
            return vals, phit, None
        w = v[:, self._it]
        rw = w[:, :nr]
        ddx = v[:, self._ix[:nr]] - ray * rw - ud[:, None]
        ddy = v[:, self._iy[:nr]] + rax * rw
        gamma = np.empty((Bq, self.nc))
        # Φ̈·L = ḋ·ḋ + d·d̈ − L̇² − L L̈ with d̈ = r̈ + B s θ̈ − A s θ̇² − (ü, 0); D q̈ is the q̈ part.
        gamma[:, :nr] = (-(ddx * ddx + ddy * ddy) + rw * rw * (dx * rax + dy * ray)
                         + dx * udd[:, None] + Ld[:, None] ** 2 + L[:, None] * Ldd[:, None]) * inv
        jw2 = w[:, nr:] ** 2
        gamma[:, nr::2] = jx[:, 0::2] * jw2[:, 0::2] - jx[:, 1::2] * jw2[:, 1::2]
        gamma[:, nr + 1::2] = jy[:, 0::2] * jw2[:, 0::2] - jy[:, 1::2] * jw2[:, 1::2]
        return vals, phit, gamma

    def _scalar_terms(self, q, v, u, ud, udd, L, Ld, Ldd, need_gamma=True, need_phit=True,
                      constraints=False):
        """:meth:`_jacobian_values` (or, with ``constraints``, :meth:`constraints`) member by
        member in Python floats, for a batch of a few members.

        Why: these systems have a handful of points, so the numpy form spends ~1 µs of call
        overhead per operation on arrays of a few elements, ~50 operations per evaluation; the
        same arithmetic on floats costs a tenth. Every value is the numpy form's expression,
        operand for operand and in the same order (``x ** 2`` as ``x * x``, which is what numpy
        computes for it), and ``math.sin``/``math.cos`` are the C library's, as numpy's float64
        ones, so the bits are the same (``tests/test_dynamics_masoud.py`` compares the two)."""
        cos, sin = math.cos, math.sin
        nr = self.nr
        Q, V = q.tolist(), v.tolist()
        U, UD, UDD, LL, LD, LDD = u.tolist(), ud.tolist(), udd.tolist(), L.tolist(), Ld.tolist(), Ldd.tolist()
        many = self.B > 1
        rope_idx = self._member_points[0][:nr]
        joint_pairs = range(nr, len(rope_idx) + 2 * self.nj, 2)
        vals_rows, phit_rows, gamma_rows = [], [], []
        for b, (qb, vb) in enumerate(zip(Q, V)):
            pts = []
            for ix, iy, it, sx, sy in self._member_points[b if many else 0]:
                th = qb[it]
                c, sn = cos(th), sin(th)
                ax = c * sx - sn * sy
                ay = sn * sx + c * sy
                pts.append((qb[ix] + ax, qb[iy] + ay, ax, ay))
            anchors = self._member_anchors[b if many else 0]
            ub, Lb = U[b], LL[b]
            if constraints:
                row = []
                for k in range(nr):
                    dx = pts[k][0] - (ub + anchors[k])
                    py = pts[k][1]
                    row.append((dx * dx + py * py - Lb * Lb) / (2.0 * Lb))
                for k in joint_pairs:
                    row += (pts[k][0] - pts[k + 1][0], pts[k][1] - pts[k + 1][1])
                vals_rows.append(row)
                continue
            inv = 1.0 / Lb
            vals, phit, gamma = [], [], []
            udb, uddb, Ldb, Lddb = UD[b], UDD[b], LD[b], LDD[b]
            hoist = Ldb * Ldb
            for k, (ix, iy, it, _, _) in enumerate(rope_idx):
                px, py, ax, ay = pts[k]
                dx = px - (ub + anchors[k])
                vals += (dx * inv, py * inv, (py * ax - dx * ay) * inv)
                if need_phit:
                    phit.append(-dx * udb * inv - Ldb)
                if need_gamma:
                    w = vb[it]
                    ddx = vb[ix] - ay * w - udb
                    ddy = vb[iy] + ax * w
                    gamma.append((-(ddx * ddx + ddy * ddy) + w * w * (dx * ax + py * ay) + dx * uddb
                                  + hoist + Lb * Lddb) * inv)
            for k in joint_pairs:
                _, _, xa, ya = pts[k]
                _, _, xb, yb = pts[k + 1]
                vals += (-ya, xa, yb, -xb)
                if need_phit:
                    phit += (0.0, 0.0)
                if need_gamma:
                    wa, wb = vb[self._member_points[0][k][2]], vb[self._member_points[0][k + 1][2]]
                    wa2, wb2 = wa * wa, wb * wb
                    gamma += (xa * wa2 - xb * wb2, ya * wa2 - yb * wb2)
            vals_rows.append(vals)
            phit_rows.append(phit)
            gamma_rows.append(gamma)
        n_members = len(Q)
        if constraints:
            return np.array(vals_rows, float).reshape(n_members, self.nc)
        return (np.array(vals_rows, float).reshape(n_members, self._flat_D.size),
                np.array(phit_rows, float).reshape(n_members, self.nc) if need_phit else None,
                np.array(gamma_rows, float).reshape(n_members, self.nc) if need_gamma else None)

    def jacobian(self, q, u, L):
        """D = ∂Φ/∂q [B, nc, n]."""
        z = np.zeros(q.shape[0])
        vals, _, _ = self._jacobian_values(q, q, u, z, z, L, z, z, need_gamma=False, need_phit=False)
        D = self._D_const[:q.shape[0]].copy()
        D[:, self._jrows, self._jcols] = vals
        return D

    def _kkt_with(self, vals):
        """The KKT matrix [M −Dᵀ; D 0] with D's entries ``vals``, in a work buffer kept per batch
        size: only the variable entries are written (the rest is the template's and no solve
        writes into its input), which saves a copy of the template at every evaluation."""
        Bq = vals.shape[0]
        K = self._work.get(Bq)
        if K is None:
            K = self._work[Bq] = self._kkt[:Bq].copy()
        Kf = K.reshape(Bq, -1)
        Kf[:, self._flat_D] = vals
        Kf[:, self._flat_DT] = -vals
        return K

    def _solve(self, vals, rhs):
        """One batched LU solve of the KKT matrix [M −Dᵀ; D 0] with D's entries ``vals``."""
        return np.linalg.solve(self._kkt_with(vals), rhs[..., None])[..., 0]

    def accelerations(self, q, v, u, ud, udd, L, Ld, Ldd):
        """q̈ [B, n] and λ [B, nc] from eq. (16)."""
        vals, _, gamma = self._jacobian_values(q, v, u, ud, udd, L, Ld, Ldd, need_phit=False)
        rhs = self._rhs.get(q.shape[0])          # [hᵉ; γ]: hᵉ written once per batch size
        if rhs is None:
            rhs = self._rhs[q.shape[0]] = np.empty((q.shape[0], self.n + self.nc))
            rhs[:, :self.n] = self.h_ext[:q.shape[0]]
        rhs[:, self.n:] = gamma
        sol = self._solve(vals, rhs)
        return sol[:, :self.n], sol[:, self.n:]

    def project_positions(self, q, u, L, newton: int = 1):
        """q onto Φ(q, t) = 0: Newton steps of the M-metric minimum-norm correction."""
        z = np.zeros(q.shape[0])
        rhs = np.zeros((q.shape[0], self.n + self.nc))
        for _ in range(newton):
            vals, _, _ = self._jacobian_values(q, q, u, z, z, L, z, z, need_gamma=False, need_phit=False)
            rhs[:, self.n:] = -self.constraints(q, u, L)
            q = q + self._solve(vals, rhs)[:, :self.n]
        return q

    def project_velocities(self, q, v, u, ud, L, Ld):
        """v onto D v + Φ_t = 0 (M-metric): drift control, and the impulsive event when u̇ or
        L̇ has just jumped."""
        z = np.zeros(q.shape[0])
        vals, phit, _ = self._jacobian_values(q, v, u, ud, z, L, Ld, z, need_gamma=False)
        D = self._D_const[:q.shape[0]].copy()
        D[:, self._jrows, self._jcols] = vals
        rhs = np.zeros((q.shape[0], self.n + self.nc))
        rhs[:, self.n:] = -(np.einsum("bij,bj->bi", D, v) + phit)
        return v + self._solve(vals, rhs)[:, :self.n]

    def project_step(self, q, v, u, ud, L, Ld):
        """One Newton step of q onto Φ = 0 and v onto D v + Φ_t = 0 with one KKT factorisation
        (two right-hand sides). The D of the velocity correction is the one before the ~1e-9 m
        position correction; the velocity constraint error this leaves is ~1e-9·|q̇|/L."""
        z = np.zeros(q.shape[0])
        vals, phit, _ = self._jacobian_values(q, v, u, ud, z, L, Ld, z, need_gamma=False)
        D = self._D_const[:q.shape[0]].copy()
        D[:, self._jrows, self._jcols] = vals
        rhs = np.zeros((q.shape[0], self.n + self.nc, 2))
        rhs[:, self.n:, 0] = -self.constraints(q, u, L)
        rhs[:, self.n:, 1] = -(np.einsum("bij,bj->bi", D, v) + phit)
        sol = np.linalg.solve(self._kkt_with(vals), rhs)
        return q + sol[:, :self.n, 0], v + sol[:, :self.n, 1]

    def project(self, q, v, u, ud, L, Ld, newton: int = 1):
        q = self.project_positions(q, u, L, newton)
        return q, self.project_velocities(q, v, u, ud, L, Ld)

    def energy_j(self, q, v):
        """T + V with V = −Σ m g y (y down); [..., B]."""
        m = self.mass
        T = 0.5 * (m * (v[..., 0::3] ** 2 + v[..., 1::3] ** 2) + self.inertia * v[..., 2::3] ** 2)
        V = -m * self.g[:, None] * q[..., 1::3]
        return (T + V).sum(axis=-1)


# ---------------------------------------------------------------------------------------------
# Integration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """Step-end samples: t [K+1], q and v [K+1, B, n], trolley u, u̇ [K+1, B], L [K+1, B]."""

    t_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u_m: np.ndarray
    ud_m_s: np.ndarray
    L_m: np.ndarray
    kkt_solves: int


def step_grid(t_end_s: float, max_step_s: float, events_s=()) -> np.ndarray:
    """Instants 0 … t_end holding every event in (0, t_end), steps ≤ ``max_step_s``."""
    ev = np.asarray(events_s, float).ravel()
    ev = np.unique(np.concatenate([[0.0, float(t_end_s)], ev[(ev > 0) & (ev < t_end_s)]]))
    pieces = []
    for a, b in zip(ev[:-1], ev[1:]):
        n = max(1, int(math.ceil((b - a) / max_step_s - 1e-9)))
        pieces.append(np.linspace(a, b, n + 1)[:-1])
    pieces.append([ev[-1]])
    return np.concatenate(pieces)


#: Explicit Runge–Kutta tableaux (A, b, c). ``rk4``: the classical method, energy error per unit
#: time ∝ ω⁶h⁵. ``rk8``: Dormand–Prince's 8th-order weights (the DOP853 tableau, used here at a
#: fixed step), energy error ∝ h⁹ — for long free-sway records where RK4's slow numerical
#: damping of the ringing mode would exceed 1e-6 of the energy.
def _tableau(method: str):
    if method == "rk4":
        A = np.array([[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0]])
        return A, np.array([1, 2, 2, 1]) / 6.0, np.array([0, 0.5, 0.5, 1.0])
    if method == "rk8":
        from scipy.integrate._ivp import dop853_coefficients as dp
        S = dp.N_STAGES
        return np.array(dp.A[:S, :S], float), np.array(dp.B, float), np.array(dp.C[:S], float)
    raise ValueError(f"method: rk4 or rk8, got {method!r}")



def _stage_sum(weights, stages):
    """Σ_j weights[j]·stages[j] over the leading axis: ``np.tensordot(weights, stages, 1)``'s own
    product (the same reshape and the same ``np.dot``, so the same bits) without its generic
    axis bookkeeping, which cost more than the product on these small arrays."""
    return np.dot(weights.reshape(1, -1), stages.reshape(stages.shape[0], -1)).reshape(stages.shape[1:])

def integrate(system: PlanarSystem, q0, v0, trolley: list[TrolleyMotion], rope: list[RopeLength],
              t_end_s: float, max_step_s: float = 0.02, extra_events_s=(),
              method: str = "rk4") -> Trajectory:
    """Integrate the batch from (q0, v0) at t = 0 to ``t_end_s`` (fixed-step explicit RK with
    projection after every step; events exact).

    ``trolley`` and ``rope`` hold one motion per batch member. ``q0``/``v0`` are projected
    onto the constraints at t = 0 first (so a release from a hand-made pose is consistent).
    """
    B = system.B
    if len(trolley) != B or len(rope) != B:
        raise ValueError("one trolley motion and one rope length per batch member")
    A, bw, cs = _tableau(method)
    S = cs.size
    events = [extra_events_s] + [m.events_s for m in trolley] + [r.events_s for r in rope]
    grid = step_grid(t_end_s, max_step_s, np.concatenate([np.ravel(e) for e in events]))
    K = grid.size - 1
    starts, h = grid[:-1], np.diff(grid)
    # Prescribed motion at the stage instants and the step's end, on the piece in force at the
    # step's start: the end value is the left limit, as the step needs.
    cols = np.append(cs, 1.0)
    stage_t = starts[:, None] + h[:, None] * cols[None, :]                 # [K, S+1]
    U = np.empty((3, K, S + 1, B))         # (u, u̇, ü) × step × stage × member
    Lm = np.empty((3, K, S + 1, B))
    for b in range(B):
        pc = trolley[b].piece(starts)[:, None]
        U[:, :, :, b] = trolley[b].evaluate(stage_t, np.broadcast_to(pc, stage_t.shape))
        pr = rope[b].piece(starts)[:, None]
        Lm[:, :, :, b] = rope[b].evaluate(stage_t, np.broadcast_to(pr, stage_t.shape))
    q = np.array(q0, float).reshape(B, system.n)
    v = np.array(v0, float).reshape(B, system.n)
    q, v = system.project(q, v, U[0, 0, 0], U[1, 0, 0], Lm[0, 0, 0], Lm[1, 0, 0], newton=8)
    Q = np.empty((K + 1, B, system.n))
    Vout = np.empty((K + 1, B, system.n))
    Q[0], Vout[0] = q, v
    solves = 9
    acc = system.accelerations
    kq = np.empty((S, B, system.n))
    kv = np.empty((S, B, system.n))
    # Instants where u̇ or L̇ may jump: there the velocities are re-projected with the motion's
    # right limit (the impulsive event); elsewhere the step-end projection already holds.
    ev_all = np.concatenate([np.ravel(m.events_s) for m in trolley] + [np.ravel(r.events_s) for r in rope])
    is_event = np.isin(starts, ev_all)
    n_events = 0
    for k in range(K):
        if k and is_event[k]:
            v = system.project_velocities(q, v, U[0, k, 0], U[1, k, 0], Lm[0, k, 0], Lm[1, k, 0])
            Vout[k] = v
            n_events += 1
        hk = h[k]
        for i in range(S):
            if i:
                qi = q + hk * _stage_sum(A[i, :i], kq[:i])
                vi = v + hk * _stage_sum(A[i, :i], kv[:i])
            else:
                qi, vi = q, v
            kq[i] = vi
            kv[i], _ = acc(qi, vi, U[0, k, i], U[1, k, i], U[2, k, i], Lm[0, k, i], Lm[1, k, i],
                           Lm[2, k, i])
        q = q + hk * _stage_sum(bw, kq)
        v = v + hk * _stage_sum(bw, kv)
        # Drift control at the step's end: one Newton step onto Φ = 0 and the velocities onto
        # Φ̇ = 0, both from ONE factorisation (u and L are continuous here: no side to choose).
        q, v = system.project_step(q, v, U[0, k, S], U[1, k, S], Lm[0, k, S], Lm[1, k, S])
        Q[k + 1] = q
        Vout[k + 1] = v
    solves += K * (S + 1) + n_events
    # The last sample's velocity projected with the left limit of the motion.
    v = system.project_velocities(q, v, U[0, K - 1, S], U[1, K - 1, S], Lm[0, K - 1, S], Lm[1, K - 1, S])
    Vout[K] = v
    # Trolley and rope at the samples (right limits at interior grid points, as Vout).
    u_s = np.empty((K + 1, B)); ud_s = np.empty((K + 1, B)); L_s = np.empty((K + 1, B))
    u_s[:K], ud_s[:K], L_s[:K] = U[0, :, 0], U[1, :, 0], Lm[0, :, 0]
    u_s[K], ud_s[K], L_s[K] = U[0, K - 1, S], U[1, K - 1, S], Lm[0, K - 1, S]
    return Trajectory(grid, Q, Vout, u_s, ud_s, L_s, solves)
