"""The constrained-multibody core and the rope models (§2.4, eq. 14–16) against independent
references: the pendulum formula, the double-pendulum model of shapegen.dynamics.multibody, a
constraint-eliminated 1-DOF Lagrangian written here, energy conservation and the constraints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shapegen.dynamics import fixedstep
from shapegen.dynamics import identify as ident
from shapegen.dynamics import masoud as M
from shapegen.dynamics import multibody as MB
from shapegen.dynamics.constrained import integrate
from shapegen.dynamics.prescribed import RopeLength, TrolleyMotion
from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError

# The Table A1 grid (ρ, μ at ℓ = 30 m): R = ℓ/ρ for ρ = 10…23.08, four spreader/container ratios.
A1_OFFSETS_M = (3.0, 2.5, 2.1429, 1.875, 1.6667, 1.5, 1.3636, 1.3)
A1_MU = (0.2896, 0.33158, 0.36966, 0.4432)


def _fit_frequency(t, y):
    return ident.fit_sinusoids(t, y, ident.spectrum_peaks(t, y, count=2))[0]


# --- (a) parallel ropes: the single body translates, at the pendulum frequency -------------------
@pytest.mark.parametrize("offset, spreader_mass, height", [(1.295, 6000.0, 2.591), (3.295, 15000.0, 5.0)])
def test_parallel_ropes_single_body_is_a_pure_translation_at_the_pendulum_frequency(
        offset, spreader_mass, height):
    p = CraneParameters(18.0, offset, spreader_mass_kg=spreader_mass, container_height_m=height,
                        spreader_rope_spacing_m=2.0, trolley_rope_spacing_m=2.0)
    # A trolley maneuver from rest: θ stays zero (the parallelogram cannot turn the body).
    t_jump, dv = MB.maneuver_events(None, None, 16.0, 2.0)
    sim = M.simulate_maneuvers("masoud", [p], [TrolleyMotion.velocity_steps(t_jump, dv)],
                               [RopeLength.constant(18.0)], 30.0)
    assert np.max(np.abs(sim.container_angle_rad)) < 1e-12
    assert np.ptp(sim.container_rel_x_m) > 1.0                   # it did swing
    # Free decay at 0.5° (amplitude shift φ²/16 = 5e-6): f = √(g/L)/2π for any R and inertia.
    t, y = M.free_decay_batch("masoud", [p], [1], 0.5, duration_s=60.0)
    f_pendulum = math.sqrt(p.g / 18.0) / (2 * math.pi)
    assert _fit_frequency(t, y[:, 0]) == pytest.approx(f_pendulum, rel=1e-3)
    assert M.linear_frequencies_hz("masoud", [p])[0, 0] == pytest.approx(f_pendulum, rel=1e-9)


# --- (b) articulated with w = d is the double pendulum ----------------------------------------------
def test_articulated_parallel_ropes_reproduce_the_double_pendulum_frequencies_on_table_a1():
    cranes = [CraneParameters(30.0, r, spreader_mass_kg=mu * 22000.0) for mu in A1_MU for r in A1_OFFSETS_M]
    assert len(cranes) == 32
    # Same record for both models (4 sway periods at 20 Hz, 2° release), same estimator: the
    # two-sinusoid fit of a noise-free record does not need the 30 periods of the sweep.
    dur = 4 / (math.sqrt(9.81 / 30.0) / (2 * math.pi))
    modes = [m for _ in cranes for m in (1, 2)]
    t, sig = M.free_decay_batch("masoud-articulated", [c for c in cranes for _ in (1, 2)], modes,
                                2.0, duration_s=dur)
    # The references: the double pendulum's free decays (ident.free_decay's records) in one
    # batched RK4 (fixedstep: within ~1e-7 of its DOP853 solves in frequency, held to 3e-7 by
    # test_dynamics_fixedstep; here 6e-8), not 64 DOP853 solves of ~4 s.
    tr = np.arange(int(round(float(t[-1]) * ident.SAMPLE_RATE_HZ))) / ident.SAMPLE_RATE_HZ
    a = math.radians(2.0)
    members = [c for c in cranes for _ in (1, 2)]
    ref = fixedstep.integrate(members, [[a, 0.0, 0.0, 0.0] if m == 1 else [0.0, 0.0, a, 0.0] for m in modes], tr)
    worst = [0.0, 0.0]
    for k, (c, mode) in enumerate(zip(members, modes)):
        yr = MB.container_relative_x_m(c, ref[k, :, 0], ref[k, :, 2]) if mode == 1 else ref[k, :, 2]
        f_ref = _fit_frequency(tr, yr)
        f_new = _fit_frequency(t, sig[:, k])
        worst[mode - 1] = max(worst[mode - 1], abs(f_new / f_ref - 1))
    assert worst[0] < 1e-3 and worst[1] < 1e-3, worst
    # The linearisation on the constraint tangent space is the closed form of shapegen.dynamics.linear.
    from shapegen.dynamics.linear import crane_frequencies_hz
    f_lin = M.linear_frequencies_hz("masoud-articulated", cranes)
    ref = np.array([crane_frequencies_hz(c) for c in cranes])
    assert np.max(np.abs(f_lin / ref - 1)) < 1e-6


def test_articulated_parallel_ropes_reproduce_the_double_pendulum_maneuver_residuals():
    from shapegen.shaping.convolution import convolve
    from shapegen.shaping.shapers import um_zv
    times, amps = convolve(um_zv(0.116), um_zv(0.507))
    cranes = [CraneParameters(ell, r) for ell in (10.0, 30.0) for r in (1.295, 3.295)]
    for shaper in ((None, None), (times, amps)):
        got = M.maneuver_residuals("masoud-articulated", cranes, *shaper)
        ref = np.array([MB.maneuver_residual(c, *shaper) for c in cranes])
        assert np.max(np.abs(got / ref - 1)) < 1e-2, (got, ref)


# --- (c) splayed single body vs a constraint-eliminated 1-DOF Lagrangian ----------------------------
def _four_bar_frequency_hz(p: CraneParameters) -> float:
    """Independent small-oscillation frequency of the single rigid body on two ropes.

    One coordinate, the left rope's angle α from the vertical. Rope 1 ends at
    E1 = (−d/2 + L sin α, L cos α); E2 is where a circle of radius L about the right trolley
    point meets a circle of radius w about E1 (the rigid bar); the body angle is the bar's
    direction and G sits R_G = m R/(m + m_s) below the bar's midpoint along the body axis.
    V(α) = −(m + m_s) g y_G, T = ½ [(m + m_s)|dG/dα|² + I_G (dθ/dα)²] α̇²; ω² = V''/m_eff at the
    minimum of V, all derivatives by central differences.
    """
    m, ms, R, g = p.container_mass_kg, p.spreader_mass_kg, p.offset_m, p.g
    L, w, d = p.hoisting_length_m, p.spreader_rope_spacing_m, p.trolley_rope_spacing_m
    mt = m + ms
    rg = m * R / mt
    ig = p.container_inertia_kgm2 + m * (R - rg) ** 2 + p.spreader_inertia_kgm2 + ms * rg ** 2

    def pose(alpha):
        e1 = np.array([-d / 2 + L * math.sin(alpha), L * math.cos(alpha)])
        c2 = np.array([d / 2, 0.0])
        # Intersection of |x − e1| = w and |x − c2| = L, the branch to the right of E1.
        dv = c2 - e1
        dist = np.hypot(*dv)
        a = (w * w - L * L + dist * dist) / (2 * dist)
        hgt = math.sqrt(w * w - a * a)
        base = e1 + a * dv / dist
        perp = np.array([-dv[1], dv[0]]) / dist
        e2 = base - hgt * perp if (base - hgt * perp)[1] > (base + hgt * perp)[1] else base + hgt * perp
        th = math.atan2(e2[1] - e1[1], e2[0] - e1[0])
        mid = 0.5 * (e1 + e2)
        gpos = mid + rg * np.array([-math.sin(th), math.cos(th)])
        return gpos, th

    def potential(alpha):
        return -mt * g * pose(alpha)[0][1]

    from scipy.optimize import minimize_scalar
    a0 = math.asin((d - w) / (2 * L))
    a_eq = minimize_scalar(potential, bracket=(a0 - 0.01, a0, a0 + 0.01), tol=1e-12).x
    h = 1e-4
    v2 = (potential(a_eq + h) - 2 * potential(a_eq) + potential(a_eq - h)) / (h * h)
    (gp, thp), (gm, thm) = pose(a_eq + h), pose(a_eq - h)
    dg, dth = (gp - gm) / (2 * h), (thp - thm) / (2 * h)
    m_eff = mt * float(dg @ dg) + ig * dth * dth
    return math.sqrt(v2 / m_eff) / (2 * math.pi)


@pytest.mark.parametrize("w, d, ell, offset", [(2.438, 4.0, 20.0, 1.5), (2.438, 1.2, 12.0, 2.5),
                                               (1.5, 6.0, 30.0, 3.295)])
def test_splayed_single_body_frequency_matches_the_eliminated_one_dof_lagrangian(w, d, ell, offset):
    p = CraneParameters(ell, offset, spreader_rope_spacing_m=w, trolley_rope_spacing_m=d)
    f_ref = _four_bar_frequency_hz(p)
    f_pend = math.sqrt(p.g / ell) / (2 * math.pi)
    assert abs(f_ref / f_pend - 1) > 1e-3        # the splay does change the frequency
    t, y = M.free_decay_batch("masoud", [p], [1], 0.5, duration_s=6 / f_ref)
    assert _fit_frequency(t, y[:, 0]) == pytest.approx(f_ref, rel=1e-3)
    assert M.linear_frequencies_hz("masoud", [p])[0, 0] == pytest.approx(f_ref, rel=1e-6)


# --- drift control and energy over 300 s of free sway ------------------------------------------------
def _released(model, p, phi_deg, theta_deg):
    rm = M.build(model, [p])
    L = p.hoisting_length_m
    q = rm.equilibrium([L])
    q[:, 0::3] -= L * math.sin(math.radians(phi_deg))
    if model == "masoud-articulated":
        th = math.radians(theta_deg)
        q[:, 3] = q[:, 0] - p.offset_m * math.sin(th)
        q[:, 4] = q[:, 1] + p.offset_m * math.cos(th)
        q[:, 5] = th
    return rm, q


@pytest.mark.parametrize("model, method, step", [("masoud", "rk8", 0.2),
                                                 ("masoud-articulated", "rk8", 0.1)])
def test_free_sway_keeps_the_constraints_and_the_energy_for_300_s(model, method, step):
    p = CraneParameters(20.0, 2.0, spreader_rope_spacing_m=2.438, trolley_rope_spacing_m=4.0)
    rm, q0 = _released(model, p, 12.0, -25.0)
    tr = integrate(rm.system, q0, np.zeros_like(q0), [TrolleyMotion.at_rest()],
                   [RopeLength.constant(20.0)], 300.0, step, method=method)
    flat_q = tr.q.reshape(-1, rm.system.n)
    rope, gaps = rm.system.rope_length_error_m(flat_q, np.zeros(flat_q.shape[0]),
                                               np.full(flat_q.shape[0], 20.0))
    assert np.max(np.abs(rope)) <= 1e-9 and (gaps.size == 0 or np.max(gaps) <= 1e-9)
    energy = rm.system.energy_j(tr.q, tr.v)[:, 0]
    at_rest = rm.system.energy_j(rm.equilibrium([20.0])[None], np.zeros((1, 1, rm.system.n)))[0, 0]
    swing = energy[0] - at_rest                         # the oscillation's energy
    assert swing > 1e3
    assert np.max(np.abs(energy - energy[0])) / swing <= 1e-6
    if model == "masoud-articulated":                   # both modes really are in the record
        th = rm.container_angle(tr.q)[:, 0]
        assert np.ptp(th) > math.radians(40)


def test_hoisting_follows_the_rope_length_and_keeps_the_constraints():
    """Hoisting at rest from 30 m to 15 m in 10 s: the payload rises with the ropes without
    swinging, the constraints hold while L changes, and the hoist's kinks are clean events."""
    p = CraneParameters(30.0, 1.5, trolley_rope_spacing_m=4.0)
    hoist = RopeLength([0.0, 10.0], [30.0, 15.0])
    sim = M.simulate_maneuvers("masoud-articulated", [p], [TrolleyMotion.at_rest()], [hoist], 14.0)
    assert np.max(np.abs(sim.container_rel_x_m)) < 1e-9
    assert sim.rope_length_m[-1, 0] == pytest.approx(15.0)
    rm = M.build("masoud-articulated", [p])
    q_end = rm.equilibrium([15.0])
    x, y = rm.container_xy(q_end)
    # Re-run with the samples kept to check the constraints along the whole hoist.
    tr = integrate(rm.system, rm.equilibrium([30.0]), np.zeros((1, 6)), [TrolleyMotion.at_rest()],
                   [hoist], 14.0, 0.04)
    flat = tr.q.reshape(-1, 6)
    rope, gaps = rm.system.rope_length_error_m(flat, tr.u_m.ravel(), tr.L_m.ravel())
    assert np.max(np.abs(rope)) <= 1e-9 and np.max(gaps) <= 1e-9
    assert tr.q[-1, 0, 4] == pytest.approx(float(y[0]), abs=1e-9)
    assert np.max(np.abs(tr.v[-1])) < 1e-9             # the hoist stopped: at rest again


def test_geometry_and_model_errors_name_the_option():
    with pytest.raises(UserError, match="^model"):
        M.check_model("rigid")
    p = CraneParameters(1.0, 1.5, spreader_rope_spacing_m=1.0, trolley_rope_spacing_m=5.0)
    with pytest.raises(UserError, match="^hoisting_length_m"):
        M.maneuver_residuals("masoud", [p])
    with pytest.raises(UserError, match="^spreader_rope_spacing_m"):
        CraneParameters(30.0, 1.5, spreader_rope_spacing_m=-1.0)


def test_emulated_crane_plant_on_the_rope_model_matches_the_double_pendulum_plant():
    """The emulator's crane plant with a real speed drive (ramp + first-order lag: exponential
    trolley pieces, no velocity steps) on masoud-articulated with parallel ropes follows the
    double-pendulum plant; the residual windows agree to 1 %."""
    from emulator.plants.crane import SpeedDrive, integrate_payload
    from shapegen.shaping.convolution import convolve
    from shapegen.shaping.grid import maneuver_toggles
    from shapegen.shaping.shapers import um_zv
    times, amps = convolve(um_zv(0.116), um_zv(0.507))
    t_ref, lv = maneuver_toggles(times, amps, 8.0)
    drive = SpeedDrive(speed_m_s=2.0, accel_limit_m_s2=10.0, bandwidth_hz=5.0)
    prof = drive.profile(t_ref, np.cumsum(lv), 32.0)
    crane = CraneParameters(20.0, 2.0)
    ref = integrate_payload(crane, [prof], 0.05)
    new = integrate_payload(crane, [prof], 0.05, "masoud-articulated")
    start = float(t_ref[-1]) + drive.settle_s()
    pp_ref, pp_new = ref.residual_pp_m([start])[0], new.residual_pp_m([start])[0]
    assert pp_new == pytest.approx(pp_ref, rel=1e-2)
    assert pp_ref > 0.01


def test_energy_balance_with_hoisting_and_trolley_motion():
    """With the rope length and the trolley prescribed, the payload's energy changes only by the
    work of the constraint forces: dE/dt = λ·(D q̇) = −λ·Φ_t. Integrated step by step (trapezoid)
    between the events, that work matches the energy change — a check of Φ_t and of the
    hoisting and trolley terms of γ (L̇², L L̈, ü) that the constraints alone cannot see."""
    p = CraneParameters(30.0, 2.0, trolley_rope_spacing_m=4.0)
    rm = M.build("masoud-articulated", [p])
    sy = rm.system
    trolley = TrolleyMotion(np.array([0.0, 0.5, 4.5, 8.5, 12.5]), np.array([0.0, 0.5, 0.0, -0.5, 0.0]),
                            np.zeros(5), np.zeros(5))                 # ramp up, coast, ramp down
    hoist = RopeLength([1.0, 9.0, 11.0], [30.0, 16.0, 15.0])
    tr = integrate(sy, rm.equilibrium([30.0]), np.zeros((1, 6)), [trolley], [hoist], 20.0, 0.02)
    events = np.concatenate([trolley.events_s, hoist.events_s])
    t = tr.t_s

    def power(k, right):
        tk = np.array([t[k]])
        pc = trolley.piece(tk) if right else trolley.piece(np.array([t[k - 1]]))
        pr = hoist.piece(tk) if right else hoist.piece(np.array([t[k - 1]]))
        u, ud, udd = trolley.evaluate(tk, pc)
        L, Ld, Ldd = hoist.evaluate(tk, pr)
        q, v = tr.q[k], tr.v[k]
        _, lam = sy.accelerations(q, v, u, ud, udd, L, Ld, Ldd)
        _, phit, _ = sy._jacobian_values(q, v, u, ud, udd, L, Ld, Ldd, need_gamma=False)
        return float(-(lam * phit).sum())

    energy = sy.energy_j(tr.q, tr.v)[:, 0]
    d_energy = work = 0.0
    for k in range(t.size - 1):
        if np.any(np.isclose(t[k + 1], events)):
            continue                       # its end sample holds the post-event velocity
        d_energy += energy[k + 1] - energy[k]
        work += 0.5 * (t[k + 1] - t[k]) * (power(k, True) + power(k + 1, False))
    lift = sy.mass[0].sum() * p.g * 15.0       # hoisting 15 m dominates the energy change
    assert d_energy == pytest.approx(lift, rel=0.2)
    assert abs(d_energy - work) <= 1e-5 * abs(d_energy)


def test_the_stage_sum_is_tensordots_product_bit_for_bit():
    # The constrained core's Runge-Kutta stage sums skip tensordot's axis bookkeeping; the
    # product itself must stay the same (every rope-model figure depends on it).
    from shapegen.dynamics.constrained import _stage_sum
    rng = np.random.default_rng(3)
    for stages in range(1, 13):
        for batch in (1, 4, 25):
            w = rng.normal(size=(13, 13))[stages, :stages]
            k = rng.normal(size=(13, batch, 6))[:stages]
            assert _stage_sum(w, k).tobytes() == np.tensordot(w, k, 1).tobytes()


@pytest.mark.parametrize("model", ["masoud", "masoud-articulated"])
def test_the_scalar_constraint_terms_are_the_batch_terms_bit_for_bit(model, monkeypatch):
    """A batch of a few members evaluates Φ, its Jacobian, Φ_t and γ member by member in Python
    floats, a larger one in one numpy pass: the same expressions, so the same bits, for one
    crane and for a batch of different cranes, at any pose, speed and hoisting state."""
    from shapegen.dynamics import constrained
    rng = np.random.default_rng(11)
    for cranes in ([CraneParameters(20.0, 2.5)],
                   [CraneParameters(float(ell), float(r), trolley_rope_spacing_m=float(w))
                    for ell, r, w in zip((10.0, 22.0, 30.0), (1.3, 2.2, 3.3), (3.0, 4.0, 5.0))]):
        sy = M.build(model, cranes).system
        B = len(cranes)
        for _ in range(10):
            q = rng.normal(0.0, 1.0, (B, sy.n))
            v = rng.normal(0.0, 0.5, (B, sy.n))
            u, ud, udd, L, Ld, Ldd = (rng.normal(0.0, 1.0, B) for _ in range(6))
            L = 10.0 + np.abs(L) * 10.0
            monkeypatch.setattr(constrained, "SCALAR_MEMBERS", 8)
            scalar = sy._jacobian_values(q, v, u, ud, udd, L, Ld, Ldd), sy.constraints(q, u, L)
            monkeypatch.setattr(constrained, "SCALAR_MEMBERS", 0)
            batch = sy._jacobian_values(q, v, u, ud, udd, L, Ld, Ldd), sy.constraints(q, u, L)
            for a, b in zip([*scalar[0], scalar[1]], [*batch[0], batch[1]]):
                assert a.shape == b.shape and np.array_equal(a, b)
            assert np.abs(batch[0][2]).max() > 0          # γ is not trivially zero
