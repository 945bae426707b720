"""Plants: the crane drive's closed-form kinematics against a numerical integration of its ODE,
the batched RK4 payload against the dynamics module's DOP853 simulation (two independent
integrators of the same model), and the lab rig's motor against its force balance and its
first-order speed lag."""

import math

import numpy as np
import pytest

from emulator.plants.crane import AccelProfile, SpeedDrive, integrate_payload
from emulator.plants.lab import LabRig, simulate_ideal, simulate_rig
from shapegen.dynamics.crane import CraneParameters
from shapegen.dynamics.multibody import simulate_trolley
from shapegen.shaping.grid import maneuver_toggles

CRANE = CraneParameters(hoisting_length_m=20.0, offset_m=2.5)


def _ref_edges(table4, hold=8.0):
    t, a = maneuver_toggles(*table4, hold)
    return t, np.cumsum(a)


def test_drive_kinematics_match_its_differential_equation(table4):
    drive = SpeedDrive(speed_m_s=2.0, accel_limit_m_s2=1.5, bandwidth_hz=1.0)
    t_ref, lv = _ref_edges(table4)
    prof = drive.profile(t_ref, lv, 30.0)
    tau = drive.tau_s

    # independent reference: the drive ODE stepped by forward Euler at 0.1 ms
    dt = 1e-4
    n = 300000
    ref_idx = np.searchsorted(t_ref, np.arange(n) * dt, side="right") - 1
    r_of = [2.0 * lv[i] if i >= 0 else 0.0 for i in ref_idx]
    xs, vs = np.empty(n + 1), np.empty(n + 1)
    x = v = 0.0
    xs[0] = vs[0] = 0.0
    for k in range(n):
        acc = min(1.5, max(-1.5, (r_of[k] - v) / tau))
        x += v * dt + 0.5 * acc * dt * dt
        v += acc * dt
        xs[k + 1], vs[k + 1] = x, v
    ts = np.arange(0, n + 1, 100) * dt
    sol_x, sol_v = xs[::100], vs[::100]
    x, v = prof.kinematics(ts)
    np.testing.assert_allclose(v, sol_v, atol=3e-3)
    np.testing.assert_allclose(x, sol_x, atol=5e-3)


def test_rk4_payload_matches_dop853_for_velocity_steps(table4):
    t, a = maneuver_toggles(*table4, 8.0)
    t_end = t[-1] + 20.0
    batch = integrate_payload(CRANE, [AccelProfile.velocity_steps(t, 2.0 * a, t_end)])
    ref = simulate_trolley(CRANE, t, np.zeros(t.size), dv_m_s=2.0 * a, t_end_s=t_end,
                           t_eval=batch.t_s[0][batch.t_s[0] <= t_end])
    np.testing.assert_allclose(batch.rel_x_m[0][:ref.t_s.size], ref.container_rel_x_m, atol=2e-4)
    pp_ref = np.ptp(simulate_trolley(CRANE, t, np.zeros(t.size), dv_m_s=2.0 * a, t_end_s=t_end,
                                     t_eval=np.linspace(t[-1], t_end, 20001)).container_rel_x_m)
    assert batch.residual_pp_m([t[-1]])[0] == pytest.approx(pp_ref, rel=2e-3)


def test_rk4_payload_matches_dop853_for_a_ramp_drive(table4):
    drive = SpeedDrive(speed_m_s=2.0, accel_limit_m_s2=3.0)          # pure ramp: constant pieces
    t_ref, lv = _ref_edges(table4)
    prof = drive.profile(t_ref, lv, 36.0)
    batch = integrate_payload(CRANE, [prof, prof])                    # a batch of two agrees too
    ts = batch.t_s[0]
    ref = simulate_trolley(CRANE, prof.t0_s[1:], prof.A[1:], dv_m_s=prof.dv[1:], t_end_s=36.0, t_eval=ts)
    np.testing.assert_allclose(batch.rel_x_m[0], ref.container_rel_x_m, atol=2e-4)
    np.testing.assert_array_equal(batch.rel_x_m[0], batch.rel_x_m[1])
    x, _ = prof.kinematics(ts)
    np.testing.assert_allclose(x, ref.trolley_x_m, atol=1e-9)


def test_first_order_drive_against_a_fine_piecewise_constant_reference(reference_dir):
    shaper = np.loadtxt(reference_dir / "um_ei_high_0.5070hz.csv", delimiter=",", skiprows=1)
    t_ref, a = maneuver_toggles(shaper[:, 1], shaper[:, 0], 3.0)
    drive = SpeedDrive(speed_m_s=2.0, accel_limit_m_s2=math.inf, bandwidth_hz=2.0)
    t_end = 16.0
    prof = drive.profile(t_ref, np.cumsum(a), t_end)
    batch = integrate_payload(CRANE, [prof])
    # the same acceleration averaged over 2 ms knots while the drive moves, integrated exactly
    # piecewise by the dynamics module's DOP853
    t_quiet = float(t_ref[-1]) + drive.settle_s()
    knots = np.append(np.arange(0.0, t_quiet, 2e-3), t_quiet)
    _, v = prof.kinematics(np.append(knots, t_end))
    acc = np.diff(v) / np.diff(np.append(knots, t_end))
    acc[-1] = 0.0
    ref = simulate_trolley(CRANE, knots, acc, t_end_s=t_end, t_eval=np.linspace(t_quiet, t_end, 8001))
    assert batch.residual_pp_m([t_quiet])[0] == pytest.approx(np.ptp(ref.container_rel_x_m), rel=5e-3)


def test_lab_motor_steady_speed_and_time_constant():
    rig = LabRig(pendulum_mass_kg=1e-6, coulomb_friction_n=0.0, pendulum_damping_n_m_s=0.0)
    k = rig.gear_ratio / rig.pulley_radius_m
    kf = rig.gear_efficiency * rig.torque_n_m_a * k
    # closed form with viscous friction only: kf (V − Ke k v)/R = c v
    v_ss = kf * rig.supply_v / rig.armature_resistance_ohm / (
        rig.viscous_friction_n_s_m + kf * rig.back_emf_v_s * k / rig.armature_resistance_ohm)
    assert rig.steady_speed_m_s() == pytest.approx(v_ss, rel=1e-9)
    resp = simulate_rig(rig, [0.0], [1.0], 1.0, rate_hz=20000)
    assert resp.trolley_v_m_s[-1] == pytest.approx(v_ss, rel=1e-4)
    # the linear two-state system (i, v) solved exactly with the matrix exponential
    from scipy.linalg import expm
    R, L, Ke, M, c = (rig.armature_resistance_ohm, rig.armature_inductance_h, rig.back_emf_v_s,
                      rig.reflected_mass_kg + rig.pendulum_mass_kg, rig.viscous_friction_n_s_m)
    A = np.array([[-R / L, -Ke * k / L], [kf / M, -c / M]])
    b = np.array([rig.supply_v / L, 0.0])
    for t in (0.002, 0.01, 0.03):
        x = np.linalg.solve(A, (expm(A * t) - np.eye(2)) @ b)
        i = int(round(t * 20000))
        assert resp.current_a[i] == pytest.approx(x[0], rel=1e-4)
        assert resp.trolley_v_m_s[i] == pytest.approx(x[1], rel=1e-4)
    # the documented τ_m is the dominant time constant of that system (L/R ≪ τ_m)
    slow = -1.0 / np.max(np.linalg.eigvals(A).real)
    assert rig.mechanical_time_constant_s == pytest.approx(slow, rel=0.15)


def test_lab_braking_stops_the_trolley_and_the_pendulum_swings_at_its_frequency():
    rig = LabRig()
    resp = simulate_rig(rig, [0.0, 2.0], [1.0, 0.0], 14.0, rate_hz=1000)
    assert abs(resp.trolley_v_m_s[-1]) < 1e-3
    rel = resp.rel_x_m[resp.t_s > 4.0]
    t = resp.t_s[resp.t_s > 4.0]
    up = np.nonzero((rel[:-1] < 0) & (rel[1:] >= 0))[0]
    period = np.mean(np.diff(t[up]))
    # finite amplitude lengthens the period slightly (≈ 1 + θ0²/16)
    theta0 = np.max(np.abs(resp.phi_rad[resp.t_s > 4.0]))
    assert period == pytest.approx(2 * math.pi * math.sqrt(rig.pendulum_length_m / rig.g)
                                   * (1 + theta0 ** 2 / 16), rel=5e-3)


def test_lab_ideal_actuator_small_step_matches_the_linear_pendulum():
    rig = LabRig(supply_v=0.5)                       # tiny speed: linear regime
    v = rig.steady_speed_m_s()
    resp = simulate_ideal(rig, [0.0], [1.0], 10.0, rate_hz=1000)
    w = math.sqrt(rig.g / rig.pendulum_length_m)
    # a velocity step v excites x_rel(t) = −(v/ω) sin ωt (damping negligible)
    np.testing.assert_allclose(resp.rel_x_m, -(v / w) * np.sin(w * resp.t_s), atol=2e-3 * v / w)


@pytest.mark.parametrize("accel, bw", [(1e9, 1e9), (math.inf, 1e6), (1e7, math.inf)])
def test_a_very_fast_drive_tends_to_the_ideal_actuator(table4, accel, bw):
    """Limit where the two models must agree: drive lag τ → 0 and ramp → ∞ give velocity steps."""
    t_ref, lv = _ref_edges(table4)
    t, a = maneuver_toggles(*table4, 8.0)
    fast = SpeedDrive(2.0, accel, bw).profile(t_ref, lv, t[-1] + 20.0)
    ideal = AccelProfile.velocity_steps(t, 2.0 * a, t[-1] + 20.0)
    b = integrate_payload(CRANE, [fast, ideal])
    pp = b.residual_pp_m([t[-1] + 1e-3, t[-1]])
    assert np.all(np.isfinite(pp))
    assert pp[0] == pytest.approx(pp[1], rel=1e-3)


def test_a_run_in_a_batch_gets_the_residual_it_gets_alone(table4):
    # The schedule study integrates every emulation of one configuration in one batch: each
    # run has its own steps, padded runs stand still, so batching must not move a residual.
    t, a = table4
    drive = SpeedDrive(2.0, 10.0, 5.0)
    runs = []
    for hold, shift in ((8.0, 0.0), (9.7, 0.013), (12.0, 0.002)):
        times, impulses = maneuver_toggles(np.asarray(t) + shift, np.asarray(a), hold)
        runs.append(drive.profile(times, np.cumsum(impulses), float(times[-1]) + 20.0))
    starts = np.array([float(p.t_end_s) - 20.0 for p in runs])
    together = integrate_payload(CRANE, runs).residual_pp_m(starts)
    alone = [integrate_payload(CRANE, [p]).residual_pp_m(starts[i:i + 1])[0] for i, p in enumerate(runs)]
    assert together.tolist() == alone


def test_a_batch_with_one_crane_per_run_gets_each_residual_it_gets_alone(table4):
    # The schedule study integrates all its configurations (ℓ, R) in one batch: each run keeps
    # its own crane coefficients and steps, so batching must not move a residual by one bit.
    t_ref, lv = _ref_edges(table4)
    t, a = maneuver_toggles(*table4, 8.0)
    cranes = [CraneParameters(hoisting_length_m=ell, offset_m=r) for ell, r in ((10.0, 1.295), (30.0, 3.295), (20.0, 2.5))]
    runs = [AccelProfile.velocity_steps(t, 2.0 * a, t[-1] + 20.0),
            SpeedDrive(2.0, 10.0).profile(t_ref, lv, t[-1] + 20.0),        # ramp only
            SpeedDrive(2.0, 10.0, 5.0).profile(t_ref, lv, t[-1] + 25.0)]   # ramp and lag
    starts = np.array([t[-1], t[-1] + 0.2, t[-1] + 2.0])
    together = integrate_payload(cranes, runs).residual_pp_m(starts)
    alone = [integrate_payload(c, [p]).residual_pp_m(starts[i:i + 1])[0]
             for i, (c, p) in enumerate(zip(cranes, runs))]
    assert together.tolist() == alone
    with pytest.raises(ValueError):
        integrate_payload(cranes[:2], runs)


def test_a_ramp_only_drive_steps_uniformly_and_matches_dop853():
    # SpeedDrive(2, 10): infinite bandwidth, finite acceleration limit: no lag, so τ = 0 and
    # the graded steps (from τ/4) must not be used; the ramps are constant pieces.
    from emulator.plants.crane import _local_steps
    assert _local_steps(1.0, 0.05, 0.0).tolist() == [0.05] * 20
    drive = SpeedDrive(2.0, 10.0)
    assert drive.tau_s == 0.0
    prof = drive.profile([0.0, 0.1, 5.0, 5.05], [1.0, 0.0, 1.0, 0.0], 30.0)    # pulses the ramp cannot finish
    batch = integrate_payload(CRANE, [prof])
    ref = simulate_trolley(CRANE, prof.t0_s[1:], prof.A[1:], dv_m_s=prof.dv[1:], t_end_s=30.0,
                           t_eval=np.minimum(batch.t_s[0], 30.0))
    np.testing.assert_allclose(batch.rel_x_m[0], ref.container_rel_x_m, atol=2e-4)
    assert np.ptp(ref.container_rel_x_m[ref.t_s >= 6.0]) > 0.05


def test_the_scalar_runs_and_the_lockstep_batch_are_the_same_bits(table4, monkeypatch):
    # A small batch integrates run by run in Python floats, a large one in lockstep in numpy:
    # both are the same operations on the same operands, so the split must not move one bit of
    # any angle or sample time (velocity steps, ramps, and ramps with the drive's lag).
    import emulator.plants.crane as plant
    t_ref, lv = _ref_edges(table4)
    t, a = maneuver_toggles(*table4, 8.0)
    cranes = [CraneParameters(hoisting_length_m=ell, offset_m=r) for ell, r in ((10.0, 1.295), (30.0, 3.295), (20.0, 2.5))]
    runs = [AccelProfile.velocity_steps(t, 2.0 * a, t[-1] + 20.0),
            SpeedDrive(2.0, 10.0).profile(t_ref, lv, t[-1] + 20.0),
            SpeedDrive(2.0, 10.0, 5.0).profile(t_ref, lv, t[-1] + 25.0)]
    scalar = [integrate_payload(cranes, runs), integrate_payload(CRANE, runs)]
    monkeypatch.setattr(plant, "SCALAR_MEMBERS", 0)
    batch = [integrate_payload(cranes, runs), integrate_payload(CRANE, runs)]
    for s, b in zip(scalar, batch):
        for name in ("t_s", "phi_rad", "theta_rad", "rel_x_m"):
            assert np.array_equal(getattr(s, name), getattr(b, name)), name
        assert np.ptp(s.rel_x_m) > 0.1                       # it did swing


def test_stacked_accelerations_are_payload_accelerations_bit_for_bit():
    from shapegen.dynamics.multibody import StackedAccelerations, batch_coefficients, payload_accelerations
    rng = np.random.default_rng(7)
    cranes = [CraneParameters(hoisting_length_m=float(ell), offset_m=float(r))
              for ell, r in zip(rng.uniform(10, 30, 5), rng.uniform(1.3, 3.3, 5))]
    for params in (CRANE, batch_coefficients(cranes)):
        for _ in range(20):
            s = rng.normal(0.0, 0.4, (4, 5))
            xdd = rng.normal(0.0, 2.0, 5)
            got = StackedAccelerations(params, 5)(s, xdd, np.empty((4, 5)))
            want = payload_accelerations(params, s[0], s[1], s[2], s[3], xdd)
            assert np.array_equal(got[1], want[0]) and np.array_equal(got[3], want[1])
            assert np.array_equal(got[0], s[1]) and np.array_equal(got[2], s[3])
