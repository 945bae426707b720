"""The paper's rope-pair suspension after Masoud (§2.4, eq. 14) on the constrained core.

Two models, both on :mod:`shapegen.dynamics.constrained`, both with the rope geometry of eq. (14): two
ropes from the trolley points (u ∓ d/2, 0) to the spreader bar points ∓ w/2, each of the
prescribed length L(t) (the hoisting length ℓ IS the rope length here: what the hoist drum pays
out and its encoder measures; for parallel ropes it is the double pendulum's link length).

``masoud`` — eq. (14) as written: spreader and container are ONE rigid body of mass m + m_s.
Its centre of mass G lies R_G = m R/(m + m_s) below the spreader bar (the spreader's own mass
sits at the bar), its inertia about G is I_G = I_C + m (R − R_G)² + I_s + m_s R_G²
(I_s = m_s d_c²/12, d_c the container width). Body-fixed rope points (∓ w/2, −R_G). One degree
of freedom (a four-bar linkage): parallel ropes (w = d) make it a pure translation with the
pendulum frequency √(g/L)/2π; splayed ropes (w ≠ d) couple rotation into the swing.

``masoud-articulated`` — the same ropes on a spreader body (m_s, I_s, centre of mass at the
bar's midpoint) with the container (m, I_C) hinged at that midpoint, centre of mass R below it
(the paper's Simscape topology). Two degrees of freedom: sway and ringing. With w = d the
spreader only translates (on a circle of radius L) and the model is the double pendulum of
:mod:`shapegen.dynamics.multibody` exactly.

Coordinates as in :mod:`shapegen.dynamics.multibody`: y down, positive angles swing the payload to −x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shapegen.dynamics.constrained import PlanarSystem, integrate
from shapegen.dynamics.prescribed import RopeLength, TrolleyMotion
from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError, lead

MODELS = ("multibody", "masoud", "masoud-articulated")
ROPE_MODELS = ("masoud", "masoud-articulated")
#: Fixed RK4 step of maneuvers (s): the fastest mode (≤ 0.7 Hz over the envelope) sees ωh ≤ 0.22,
#: a phase error of (ωh)⁴/120 ≤ 2e-5 per radian; measured, the residuals of the grid corners
#: agree with the tight-tolerance DOP853 double pendulum to 3e-6 (2e-7 at 0.02 s, 3× the cost).
MANEUVER_STEP_S = 0.05
#: Residual window resampling (Hz): cubic Hermite between the step ends, as the double
#: pendulum's dense 400 Hz output.
RESIDUAL_RATE_HZ = 400.0


def check_model(model: str, option: str = "model") -> str:
    if model not in MODELS:
        raise UserError(f"{option}: must be one of {', '.join(MODELS)}, got {model!r}", param=option)
    return model


def check_geometry(p: CraneParameters, lengths_m) -> None:
    """Every rope must be longer than the horizontal splay (d − w)/2, else it cannot hang."""
    splay = abs(p.rope_splay_m)
    lo = float(np.min(lengths_m))
    if lo <= splay * 1.0001:
        raise UserError(f"hoisting_length_m: a rope of {lo:g} m cannot span the splay |d − w|/2 = {splay:g} m "
                        f"(trolley_rope_spacing_m / spreader_rope_spacing_m)",
                        param=("hoisting_length_m", "trolley_rope_spacing_m", "spreader_rope_spacing_m"))


@dataclass(frozen=True)
class RopeModel:
    """One model over a batch of cranes: the core system and the model's own geometry."""

    model: str
    cranes: tuple[CraneParameters, ...]
    system: PlanarSystem
    container_point: np.ndarray      # container COM in the frame of the body that carries it [B, 2]
    container_body: int
    bar_body: int
    bar_offset_m: np.ndarray         # spreader bar midpoint in the bar body's frame [B, 2]

    @property
    def B(self) -> int:
        return self.system.B

    def equilibrium(self, lengths_m) -> np.ndarray:
        """q at rest under the trolley (u = 0) for rope lengths ``lengths_m`` [B]."""
        L = np.broadcast_to(np.asarray(lengths_m, float), (self.B,))
        splay = np.array([c.rope_splay_m for c in self.cranes])
        ybar = np.sqrt(L * L - splay * splay)
        q = np.zeros((self.B, self.system.n))
        q[:, 1] = ybar - self.bar_offset_m[:, 1]
        if self.model == "masoud-articulated":
            q[:, 4] = ybar + np.array([c.offset_m for c in self.cranes])
        return q

    def container_xy(self, q):
        """Container COM (x, y) [..., B] from coordinates [..., B, n]."""
        b = self.container_body
        th = q[..., 3 * b + 2]
        s = self.container_point
        c, sn = np.cos(th), np.sin(th)
        return (q[..., 3 * b] + c * s[:, 0] - sn * s[:, 1], q[..., 3 * b + 1] + sn * s[:, 0] + c * s[:, 1])

    def container_vx(self, q, v):
        b = self.container_body
        th, w = q[..., 3 * b + 2], v[..., 3 * b + 2]
        s = self.container_point
        return v[..., 3 * b] + w * (-np.sin(th) * s[:, 0] - np.cos(th) * s[:, 1])

    def container_angle(self, q):
        return q[..., 3 * self.container_body + 2]

    def bar_xy(self, q):
        b = self.bar_body
        th = q[..., 3 * b + 2]
        s = self.bar_offset_m
        c, sn = np.cos(th), np.sin(th)
        return (q[..., 3 * b] + c * s[:, 0] - sn * s[:, 1], q[..., 3 * b + 1] + sn * s[:, 0] + c * s[:, 1])


def build(model: str, cranes) -> RopeModel:
    """The core system of ``model`` for a batch of cranes (any mix of geometries and masses)."""
    if model not in ROPE_MODELS:
        raise UserError(f"model: {model!r} is not a rope model ({', '.join(ROPE_MODELS)})", param="model")
    cranes = tuple(cranes)
    m = np.array([c.container_mass_kg for c in cranes])
    ms = np.array([c.spreader_mass_kg for c in cranes])
    R = np.array([c.offset_m for c in cranes])
    ic = np.array([c.container_inertia_kgm2 for c in cranes])
    i_s = np.array([c.spreader_inertia_kgm2 for c in cranes])
    w = np.array([c.spreader_rope_spacing_m for c in cranes])
    d = np.array([c.trolley_rope_spacing_m for c in cranes])
    g = np.array([c.g for c in cranes])
    zero = np.zeros(len(cranes))
    if model == "masoud":
        mt = m + ms
        rg = m * R / mt
        ig = ic + m * (R - rg) ** 2 + i_s + ms * rg ** 2
        ropes = [(0, np.stack([-0.5 * w, -rg], 1), -0.5 * d), (0, np.stack([0.5 * w, -rg], 1), 0.5 * d)]
        system = PlanarSystem(mt[:, None], ig[:, None], ropes, [], g)
        return RopeModel(model, cranes, system, np.stack([zero, R - rg], 1), 0, 0,
                         np.stack([zero, -rg], 1))
    ropes = [(0, np.stack([-0.5 * w, zero], 1), -0.5 * d), (0, np.stack([0.5 * w, zero], 1), 0.5 * d)]
    joints = [(0, np.zeros((len(cranes), 2)), 1, np.stack([zero, -R], 1))]
    system = PlanarSystem(np.stack([ms, m], 1), np.stack([i_s, ic], 1), ropes, joints, g)
    return RopeModel(model, cranes, system, np.zeros((len(cranes), 2)), 1, 0,
                     np.zeros((len(cranes), 2)))


# ---------------------------------------------------------------------------------------------
# Small oscillations: numerical linearisation on the tangent space of the constraints
# ---------------------------------------------------------------------------------------------
def linear_frequencies_hz(model: str, cranes, lengths_m=None) -> np.ndarray:
    """Small-oscillation frequencies [B, dof] (ascending) of the rope model at rest.

    ξ = Nᵀ (q − q*) with N an orthonormal basis of the tangent space (null space of D at the
    equilibrium q*); ξ̈ = Nᵀ q̈ from eq. (16) at q = P(q* + N ξ), q̇ = 0, differentiated by central
    differences: ξ̈ = A ξ, ω² = eig(−A).
    """
    rm = build(model, cranes)
    L = np.array([c.hoisting_length_m for c in rm.cranes]) if lengths_m is None \
        else np.broadcast_to(np.asarray(lengths_m, float), (rm.B,))
    sy = rm.system
    zero = np.zeros(rm.B)
    q0 = rm.equilibrium(L)
    D = sy.jacobian(q0, zero, L)
    _, _, vt = np.linalg.svd(D)
    N = np.transpose(vt[:, sy.nc:, :], (0, 2, 1))               # [B, n, dof]
    dof = N.shape[2]
    step = 1e-5
    A = np.empty((rm.B, dof, dof))
    for j in range(dof):
        xi = []
        for sgn in (1.0, -1.0):
            q = q0 + sgn * step * N[:, :, j]
            q = sy.project_positions(q, zero, L, newton=6)
            acc, _ = sy.accelerations(q, np.zeros_like(q), zero, zero, zero, L, zero, zero)
            xi.append(np.einsum("bnd,bn->bd", N, acc))
        A[:, :, j] = (xi[0] - xi[1]) / (2 * step)
    w2 = np.sort(np.linalg.eigvals(-A).real, axis=1)
    return np.sqrt(np.maximum(w2, 0.0)) / (2 * math.pi)


def model_frequencies_hz(model: str, params: CraneParameters, lengths_m) -> np.ndarray:
    """Frozen-length small-oscillation frequencies of any payload model over hoisting lengths.

    Parameters
    ----------
    model : ``"multibody"`` (closed form of the double pendulum), ``"masoud"`` or
        ``"masoud-articulated"`` (numerical linearisation on the constraint tangent space).
    params : the crane (its offset, masses and rope spacings are used; ℓ is replaced).
    lengths_m : hoisting (rope) lengths ℓ.

    Returns
    -------
    numpy.ndarray
        [len(lengths), 2]: f₁, f₂ in Hz; f₂ is NaN for the single-body ``masoud`` (one mode).
    """
    lengths = np.atleast_1d(np.asarray(lengths_m, float))
    if model == "multibody":
        from shapegen.dynamics.linear import crane_frequencies_hz
        return np.array([crane_frequencies_hz(params.with_geometry(float(L), params.offset_m))
                         for L in lengths])
    f = linear_frequencies_hz(model, [params.with_geometry(float(L), params.offset_m) for L in lengths])
    return f if f.shape[1] == 2 else np.column_stack([f[:, 0], np.full(lengths.size, np.nan)])


# ---------------------------------------------------------------------------------------------
# Free decay and identification (the sweep's method, as for the double pendulum)
# ---------------------------------------------------------------------------------------------
def free_decay_batch(model: str, cranes, modes, amplitude_deg: float = 2.0,
                     duration_s: float = 100.0, rate_hz: float = 20.0):
    """(t [N], signals [N, B]) of free decays released at rest, one per (crane, mode).

    Mode 1: the whole payload displaced as if the ropes were turned by the amplitude (the
    spreader bar at −L sin φ₀, then projected onto the constraints), signal = container COM
    horizontal position. Mode 2 (articulated only): the container turned by the amplitude about
    the hinge, signal = container angle. The step is the sample interval.
    """
    rm = build(model, cranes)
    modes = np.broadcast_to(np.asarray(modes, int), (rm.B,))
    if model == "masoud" and np.any(modes != 1):
        raise UserError("mode: the single-body masoud model has one mode (its sway)")
    a = math.radians(amplitude_deg)
    L = np.array([c.hoisting_length_m for c in rm.cranes])
    q = rm.equilibrium(L)
    one = modes == 1
    shift = -L * math.sin(a)
    ydrop = L * (1 - math.cos(a))
    for b in range(rm.system.nb):
        q[one, 3 * b] += shift[one]
        q[one, 3 * b + 1] -= ydrop[one]
    if model == "masoud-articulated":
        two = ~one
        R = np.array([c.offset_m for c in rm.cranes])
        q[two, 3] = q[two, 0] - R[two] * math.sin(a)
        q[two, 4] = q[two, 1] + R[two] * math.cos(a)
        q[two, 5] = a
    n = int(round(duration_s * rate_hz))
    t_end = (n - 1) / rate_hz
    traj = integrate(rm.system, q, np.zeros_like(q), [TrolleyMotion.at_rest()] * rm.B,
                     [RopeLength.constant(x) for x in L], t_end, 1.0 / rate_hz)
    x, _ = rm.container_xy(traj.q)
    sig = np.where(one[None, :], x, rm.container_angle(traj.q))
    return traj.t_s, sig


def identify_batch(model: str, cranes, amplitude_deg: float = 2.0, method: str = "fit"):
    """Identified (f₁, f₂) per crane [B, 2] (f₂ NaN for ``masoud``), from free decays of 30
    single-pendulum periods sampled at 20 Hz — the double pendulum's identification recipe.

    All decays advance in ONE lockstep batch as long as the longest record; each member's
    signal is then cut to its own record length (the same record as the double pendulum's).
    """
    from shapegen.dynamics.identify import RECORD_PERIODS, SAMPLE_RATE_HZ, fit_sinusoids, spectrum_peaks
    from shapegen.dynamics.linear import single_pendulum_frequency_hz
    if method not in ("fit", "fft"):
        raise UserError(f"method: must be fit or fft, got {method!r}")
    cranes = list(cranes)
    nmodes = 1 if model == "masoud" else 2
    members = [c for c in cranes for _ in range(nmodes)]
    modes = [mode for _ in cranes for mode in range(1, nmodes + 1)]
    n_of = [int(round(RECORD_PERIODS / float(single_pendulum_frequency_hz(c.hoisting_length_m, c.g))
                      * SAMPLE_RATE_HZ)) for c in members]
    t, sig = free_decay_batch(model, members, modes, amplitude_deg, max(n_of) / SAMPLE_RATE_HZ,
                              SAMPLE_RATE_HZ)
    out = np.full((len(cranes), 2), np.nan)
    for k, (mode, n) in enumerate(zip(modes, n_of)):
        tk, yk = t[:n], sig[:n, k]
        peaks = spectrum_peaks(tk, yk, count=2)
        out[k // nmodes, mode - 1] = peaks[0] if method == "fft" else fit_sinusoids(tk, yk, peaks)[0]
    return out


# ---------------------------------------------------------------------------------------------
# Maneuvers
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RopeManeuver:
    """Samples of a batch of maneuvers (step ends; velocities are right limits)."""

    t_s: np.ndarray
    container_rel_x_m: np.ndarray    # [N, B] container COM relative to the trolley
    container_rel_vx_m_s: np.ndarray
    container_angle_rad: np.ndarray
    rope_angle_rad: np.ndarray       # spreader bar midpoint's angle from the trolley's vertical
    trolley_x_m: np.ndarray
    trolley_v_m_s: np.ndarray
    rope_length_m: np.ndarray
    kkt_solves: int

    def residual_pp_m(self, window_start_s) -> np.ndarray:
        """Peak-to-peak of the container's relative position from each member's window start
        to the end (cubic Hermite between samples at 400 Hz)."""
        start = np.broadcast_to(np.asarray(window_start_s, float), (self.container_rel_x_m.shape[1],))
        t, x, v = self.t_s, self.container_rel_x_m, self.container_rel_vx_m_s
        out = np.empty(x.shape[1])
        for b in range(x.shape[1]):
            i0 = max(0, int(np.searchsorted(t, start[b] - 1e-9)))
            tt = t[i0:]
            if tt.size < 2:
                out[b] = 0.0
                continue
            h = np.diff(tt)
            m = max(1, int(math.ceil(h.max() * RESIDUAL_RATE_HZ)))
            s = (np.arange(m) / m)[None, :]
            h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
            h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
            xa, xb = x[i0:-1, b][:, None], x[i0 + 1:, b][:, None]
            va, vb = v[i0:-1, b][:, None], v[i0 + 1:, b][:, None]
            hh = h[:, None]
            y = h00 * xa + h10 * hh * va + h01 * xb + h11 * hh * vb
            out[b] = max(float(y.max()), float(x[-1, b])) - min(float(y.min()), float(x[-1, b]))
        return out


def simulate_maneuvers(model: str, cranes, trolleys, ropes, t_end_s: float,
                       max_step_s: float | None = None) -> RopeManeuver:
    """A batch of maneuvers from rest at the equilibrium of each member's L(0)."""
    rm = build(model, cranes)
    L0 = np.array([r.evaluate(np.zeros(1), r.piece(np.zeros(1)))[0][0] for r in ropes])
    for c, r in zip(rm.cranes, ropes):
        check_geometry(c, r.length_m)
    q0 = rm.equilibrium(L0)
    traj = integrate(rm.system, q0, np.zeros_like(q0), list(trolleys), list(ropes), t_end_s,
                     MANEUVER_STEP_S if max_step_s is None else max_step_s)
    x, _ = rm.container_xy(traj.q)
    vx = rm.container_vx(traj.q, traj.v)
    bx, by = rm.bar_xy(traj.q)
    return RopeManeuver(traj.t_s, x - traj.u_m, vx - traj.ud_m_s, rm.container_angle(traj.q),
                        np.arctan2(-(bx - traj.u_m), by), traj.u_m, traj.ud_m_s, traj.L_m,
                        traj.kkt_solves)


def maneuver_residuals(model: str, cranes, shaper_times=None, shaper_amps=None,
                       distance_m: float = 16.0, speed_m_s: float = 2.0, hold_s: float = 20.0,
                       hoist: RopeLength | None = None) -> np.ndarray:
    """The ``simulate`` figure on a rope model for a batch of cranes, optionally hoisting.

    Parameters
    ----------
    model : ``"masoud"`` or ``"masoud-articulated"``.
    cranes : CraneParameters, one per configuration (integrated in one lockstep batch).
    shaper_times, shaper_amps : the shaper's impulses (s, —); None = unshaped.
    distance_m, speed_m_s : the press: ``speed`` held for distance/speed seconds.
    hold_s : observation window after the trolley's stop.
    hoist : rope length L(t) (e.g. :func:`load_hoist_profile`); None = each crane's constant ℓ.

    Returns
    -------
    numpy.ndarray
        Peak-to-peak horizontal sway of the container's centre of mass relative to the trolley
        over the hold window (m), one per crane.
    """
    from shapegen.dynamics.multibody import maneuver_events
    t_jump, dv = maneuver_events(shaper_times, shaper_amps, distance_m, speed_m_s)
    t_stop = float(t_jump[-1])
    cranes = list(cranes)
    trolley = TrolleyMotion.velocity_steps(t_jump, dv)
    ropes = [hoist if hoist is not None else RopeLength.constant(c.hoisting_length_m) for c in cranes]
    sim = simulate_maneuvers(model, cranes, [trolley] * len(cranes), ropes, t_stop + hold_s)
    return sim.residual_pp_m(np.full(len(cranes), t_stop))


# ---------------------------------------------------------------------------------------------
# Hoist profiles
# ---------------------------------------------------------------------------------------------
def parse_hoist_profile(text: str, where: str) -> RopeLength:
    """A hoist profile from CSV text with columns ``time_s,hoisting_length_m`` (others ignored):
    time from the joystick press, ℓ linear between rows, the first row held before it and the
    last row held after it. Errors name ``where`` (the option or key and the file)."""
    import csv
    import io
    rows = list(csv.DictReader(io.StringIO(text)))
    header = rows[0].keys() if rows else next(csv.reader(io.StringIO(text)), [])
    missing = [c for c in ("time_s", "hoisting_length_m") if c not in header]
    if missing:
        raise UserError(f"{where}: needs the columns time_s,hoisting_length_m (missing {', '.join(missing)})", param=lead(where))
    if not rows:
        raise UserError(f"{where}: no rows", param=lead(where))
    t, L = [], []
    for i, r in enumerate(rows, start=2):
        try:
            t.append(float(r["time_s"]))
            L.append(float(r["hoisting_length_m"]))
        except (TypeError, ValueError):
            raise UserError(f"{where}: line {i}: time_s and hoisting_length_m must be numbers", param=lead(where)) from None
        if not (math.isfinite(t[-1]) and math.isfinite(L[-1])):
            raise UserError(f"{where}: line {i}: values must be finite", param=lead(where))
        if t[-1] < 0:
            raise UserError(f"{where}: line {i}: time_s {t[-1]:g} is before the press (t < 0)", param=lead(where))
        if L[-1] <= 0:
            raise UserError(f"{where}: line {i}: hoisting_length_m must be positive, got {L[-1]:g}", param=lead(where))
        if len(t) > 1 and t[-1] <= t[-2]:
            raise UserError(f"{where}: line {i}: time_s must increase strictly ({t[-1]:g} after {t[-2]:g})", param=lead(where))
    return RopeLength(np.array(t), np.array(L))


def load_hoist_profile(path, option: str = "hoist_profile", press_s: float | None = None) -> RopeLength:
    """A hoist profile: rope length over time from the joystick press.

    Parameters
    ----------
    path : a CSV file with columns ``time_s,hoisting_length_m`` (linear between rows, the first
        row held before it and the last after it), or — when ``press_s`` is given and no such file
        exists — ``"FROM:TO"``: ℓ from FROM to TO metres at constant speed while the joystick is
        held, then held.
    option : the option or key named in errors.
    press_s : how long the joystick is held (s), for the ``FROM:TO`` shorthand.

    Returns
    -------
    RopeLength
        The profile, for :func:`maneuver_residuals` (``hoist=``).
    """
    import os
    import re
    from shapegen.fileio import read_user_text
    m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*:\s*([-+0-9.eE]+)\s*", str(path))
    if press_s is not None and m and not os.path.exists(str(path)):
        try:
            a, b = float(m.group(1)), float(m.group(2))
        except ValueError:
            raise UserError(f"{option}: {path!r} is neither a CSV file nor FROM:TO metres", param=option) from None
        if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
            raise UserError(f"{option}: FROM:TO must be positive lengths in metres, got {path!r}", param=option)
        if a == b:
            return RopeLength.constant(a)
        return RopeLength(np.array([0.0, float(press_s)]), np.array([a, b]))
    return parse_hoist_profile(read_user_text(path, option), f"{option} {path}")


def frequency_range_hz(model: str, params: CraneParameters, hoist: RopeLength,
                       t_from_s: float, t_to_s: float, points: int = 9) -> dict:
    """Frozen-length f₁ (and f₂) over the ℓ the hoist profile passes through on [t_from, t_to]:
    {"f1_hz": [min, max], "f2_hz": [min, max] | None, "hoisting_length_m": [min, max]}."""
    lo, hi = hoist.range_m(t_from_s, t_to_s)
    lengths = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
    f = model_frequencies_hz(model, params, lengths)
    out = {"hoisting_length_m": [lo, hi], "f1_hz": [float(f[:, 0].min()), float(f[:, 0].max())],
           "f2_hz": None}
    if np.all(np.isfinite(f[:, 1])):
        out["f2_hz"] = [float(f[:, 1].min()), float(f[:, 1].max())]
    return out


def hoisting_study(model: str, cranes, commands: dict, hoist: RopeLength, distance_m: float,
                   speed_m_s: float, hold_s: float) -> dict:
    """What hoisting during travel costs each command: for every command (name → (times,
    amplitudes), ``None`` times = unshaped) and crane (one per R), the residual with the hoist
    profile and with the rope held at the profile's first and last length.

    Returns {"rows": [{"command", "offset_m", "hoisting_pp_m", "constant_start_pp_m",
    "constant_end_pp_m"}], "frequency_trace": {"t_s", "hoisting_length_m", "f1_hz", "f2_hz"}}
    (the frozen-length frequencies along the profile, at the first crane's R)."""
    from shapegen.dynamics.multibody import maneuver_events
    cranes = list(cranes)
    l_start, l_end = float(hoist.length_m[0]), float(hoist.length_m[-1])
    variants = [("hoisting_pp_m", hoist), ("constant_start_pp_m", RopeLength.constant(l_start)),
                ("constant_end_pp_m", RopeLength.constant(l_end))]
    rows = []
    t_stop_max = 0.0
    for name, (times, amps) in commands.items():
        t_jump, dv = maneuver_events(times, amps, distance_m, speed_m_s)
        t_stop = float(t_jump[-1])
        t_stop_max = max(t_stop_max, t_stop)
        trolley = TrolleyMotion.velocity_steps(t_jump, dv)
        members = [(c, key, rope) for key, rope in variants for c in cranes]
        sim = simulate_maneuvers(model, [m[0] for m in members], [trolley] * len(members),
                                 [m[2] for m in members], t_stop + hold_s)
        pp = sim.residual_pp_m(np.full(len(members), t_stop))
        for j, c in enumerate(cranes):
            row = {"command": name, "offset_m": c.offset_m}
            for v, (key, _) in enumerate(variants):
                row[key] = float(pp[v * len(cranes) + j])
            rows.append(row)
    t = np.linspace(0.0, t_stop_max, 41)
    L, _, _ = hoist.evaluate(t, hoist.piece(t))
    f = model_frequencies_hz(model, cranes[0], L)
    trace = {"t_s": t.tolist(), "hoisting_length_m": L.tolist(), "f1_hz": f[:, 0].tolist(),
             "f2_hz": None if not np.all(np.isfinite(f[:, 1])) else f[:, 1].tolist(),
             "offset_m": cranes[0].offset_m}
    return {"rows": rows, "frequency_trace": trace}
