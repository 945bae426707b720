"""Physical ranges and work budgets: the one table every option, configuration key and emulator
parameter is checked against (docs/reliability.md lists it), and the largest jobs started without
``--force``."""

from __future__ import annotations

import math

from shapegen.errors import UserError, lead


# --------------------------------------------------------------------------------------------
# Physical ranges: one table for every numeric option, configuration key and emulator parameter
# --------------------------------------------------------------------------------------------

#: ``parameter: (min, max, unit, what)``, both ends inclusive, values must be finite. Keyed by
#: parameter: the name of a configuration key or emulator parameter (a key of the schema takes its
#: unit and range from here by name; a command-line option reaches its parameter through
#: ``shapegen.cli.parameters.OPTION_PARAMETERS``). The ends are physical: they admit every crane
#: and lab rig the tool is for (a 0.45 kg pendulum to a 200 t tandem lift) and refuse values no
#: machine has, before a computation overflows. docs/reliability.md lists it.
RANGES: dict[str, tuple[float, float, str, str]] = {
    # payload and crane
    "container_mass_kg": (0.01, 200_000.0, "kg", "container mass m"),
    "spreader_mass_kg": (0.001, 100_000.0, "kg", "spreader mass m_s"),
    "container_height_m": (0.001, 20.0, "m", "container height a"),
    "container_width_m": (0.001, 30.0, "m", "container width d"),
    "container_length_m": (0.001, 30.0, "m", "container length b"),
    "spreader_rope_spacing_m": (0.01, 30.0, "m", "rope spacing at the spreader"),
    "trolley_rope_spacing_m": (0.01, 30.0, "m", "rope spacing at the trolley"),
    "g_m_s2": (0.1, 30.0, "m/s²", "gravitational acceleration"),
    "g": (0.1, 30.0, "m/s²", "gravitational acceleration"),
    "hoisting_length_m": (0.01, 200.0, "m", "hoisting length ℓ"),
    "nominal_hoisting_length_m": (0.01, 200.0, "m", "hoisting length ℓ"),
    "offset_m": (0.0005, 50.0, "m", "offset R"),
    "nominal_offset_m": (0.0005, 50.0, "m", "offset R"),
    "hoisting_length_points": (1, 1000, "", "grid points"),
    "offset_points": (1, 1000, "", "grid points"),
    "swing_amplitude_deg": (0.001, 60.0, "°", "swing amplitude"),
    # maneuver
    "distance_m": (0.001, 5000.0, "m", "trolley travel"),
    "trolley_speed_m_s": (0.001, 20.0, "m/s", "trolley speed"),
    "speed_m_s": (0.001, 20.0, "m/s", "trolley speed"),
    "settle_s": (0.001, 3600.0, "s", "observation time after the stop"),
    "window_s": (0.0, 3600.0, "s", "observation time after the stop"),
    "press_hold_s": (0.0, 3600.0, "s", "joystick hold time"),
    # shaper design
    "frequency_hz": (0.001, 100.0, "Hz", "mode frequency"),
    "design_frequencies_hz": (0.001, 100.0, "Hz", "mode frequency"),
    "bands_hz": (0.001, 100.0, "Hz", "mode frequency"),
    "band_margin_pct": (0.0, 100.0, "%", "band widening"),
    "max_hoist_speed_m_s": (0.0, 10.0, "m/s", "hoisting speed during travel"),
    "vtol": (1e-4, 0.999, "", "residual vibration tolerance (fraction)"),
    "damping": (0.0, 0.99, "", "damping ratio ζ"),
    "min_interval_s": (0.0, 60.0, "s", "shortest toggle interval"),
    "max_impulses": (0, 1001, "", "impulses"),
    "impulse_time_s": (0.0, 3600.0, "s", "impulse time"),
    "impulse_amplitude": (0.0, 100.0, "", "impulse amplitude"),
    # controller and firmware
    "tick_us": (1, 1_000_000, "µs", "timer tick"),
    "dead_time_ms": (0.0, 60_000.0, "ms", "direction-change dead time"),
    "timer_width_bits": (8, 32, "bits", "PSoC timer width (8, 16, 24 or 32)"),
    "timer_clock_hz": (1, 100_000_000, "Hz", "timer input clock"),
    "cpu_clock_hz": (1e6, 1e9, "Hz", "Cortex-M3 core clock"),
    "baud": (300, 4_000_000, "bit/s", "serial wire rate"),
    "modbus_slave_address": (1, 247, "", "Modbus RTU slave address"),
    "modbus_baud": (1200, 4_000_000, "bit/s", "Modbus RTU baud"),
    # the S7-200 hoist input: raw counts of a 16-bit word (±32767; 32767 itself reads overflow)
    "raw_min": (-32767, 32767, "", "raw counts at the live range's start"),
    "raw_max": (-32767, 32766, "", "raw counts at the live range's end"),
    "raw_step": (1, 32767, "", "raw counts per step of the module"),
    "length_at_raw_min_mm": (0, 200_000, "mm", "hoisting length at raw_min"),
    "length_at_raw_max_mm": (0, 200_000, "mm", "hoisting length at raw_max"),
    # the PSoC 5LP's hoist encoder: at least one tick, at most a minute (the staleness test
    # compares u32 tick differences, so the limit must stay far below 2^31 ticks at 1 µs)
    "max_age_ms": (0.001, 60_000.0, "ms", "age of the last hoist reading that still counts"),
    "workers": (1, 256, "", "worker processes"),
    "segments": (1, 50, "", "segments of a hoist schedule"),
    "max_segments": (1, 32, "", "upper bound of a hoist schedule's automatic segment count"),
    "reply_timeout_s": (0.001, 60.0, "s", "wait for a controller reply"),
    "retries": (0, 100, "", "retries of a frame"),
    # drive, relays and disturbances
    "relay_operate_ms": (0.0, 1000.0, "ms", "relay operate time"),
    "relay_release_ms": (0.0, 1000.0, "ms", "relay release time"),
    "relay_operate_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "relay_release_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "operate_ms": (0.0, 1000.0, "ms", "relay operate time"),
    "release_ms": (0.0, 1000.0, "ms", "relay release time"),
    "operate_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "release_spread_ms": (0.0, 1000.0, "ms", "relay time spread"),
    "bounce_count": (0, 100, "", "contact bounces"),
    "bounce_ms": (0.0, 1000.0, "ms", "contact bounce time"),
    "min_on_ms": (0.0, 10_000.0, "ms", "shortest contact interval"),
    "min_off_ms": (0.0, 10_000.0, "ms", "shortest contact interval"),
    "min_switching_interval_ms": (0.0, 10_000.0, "ms", "shortest switching interval"),
    "jitter_us": (0.0, 100_000.0, "µs", "tick interrupt jitter"),
    "latency_us": (0.0, 100_000.0, "µs", "interrupt latency"),
    "latency_tail_us": (0.0, 100_000.0, "µs", "interrupt latency tail"),
    "mask_interval_ms": (0.0, 1_000_000.0, "ms", "time between masked stretches"),
    "mask_duration_us": (0.0, 1_000_000.0, "µs", "masked stretch"),
    "crystal_ppm": (-10_000.0, 10_000.0, "ppm", "crystal frequency error"),
    "scan_ms": (0.1, 1000.0, "ms", "S7-200 scan time"),
    "instruction_us": (0.0, 1000.0, "µs", "time per STL instruction"),
    "monte_carlo_runs": (1, 1_000_000, "", "Monte Carlo runs"),
    "seed": (0, 2**32 - 1, "", "random seed"),
    "drive_accel_limit_m_s2": (0.001, 1000.0, "m/s²", "drive acceleration limit (inf = none)"),
    "drive_bandwidth_hz": (0.001, 1000.0, "Hz", "speed-loop bandwidth (inf = none)"),
    # the lab rig's DC motor, trolley and pendulum
    "supply_v": (0.1, 1000.0, "V", "supply voltage"),
    "armature_resistance_ohm": (1e-4, 1e4, "Ω", "armature resistance"),
    "armature_inductance_h": (1e-7, 10.0, "H", "armature inductance"),
    "back_emf_v_s": (1e-5, 100.0, "V·s", "back-EMF constant"),
    "torque_n_m_a": (1e-5, 100.0, "N·m/A", "torque constant"),
    "rotor_inertia_kg_m2": (1e-10, 100.0, "kg·m²", "rotor inertia"),
    "gear_ratio": (0.01, 10_000.0, "", "gear ratio"),
    "gear_efficiency": (0.01, 1.0, "", "gear efficiency"),
    "pulley_radius_m": (1e-4, 10.0, "m", "pulley radius"),
    "trolley_mass_kg": (1e-3, 1e6, "kg", "trolley mass"),
    "viscous_friction_n_s_m": (0.0, 1e6, "N·s/m", "viscous friction"),
    "coulomb_friction_n": (0.0, 1e6, "N", "Coulomb friction"),
    "friction_smoothing_m_s": (1e-6, 10.0, "m/s", "friction smoothing speed"),
    "pendulum_mass_kg": (1e-4, 1e6, "kg", "pendulum mass"),
    "pendulum_length_m": (0.01, 200.0, "m", "pendulum length"),
    "pendulum_damping_n_m_s": (0.0, 1e6, "N·m·s", "pendulum damping"),
    "max_step_ms": (0.01, 1000.0, "ms", "integration step bound"),
}

#: Parameters whose values are a set, not an interval.
CHOICES: dict[str, tuple[int, ...]] = {"timer_width_bits": (8, 16, 24, 32)}


#: Work budgets: the largest job a command starts without ``--force``, in the unit each command
#: counts before any work (docs/reliability.md gives the measured cost per unit). Past these a
#: mistyped grid or an extra factor would run for tens of minutes or exhaust memory.
WORK_BUDGETS: dict[str, tuple[int, str]] = {
    "convolution_impulse_products": (100_000, "impulse products (the factors' impulse counts multiplied)"),
    "band_design_seeds": (5_000, "seed convolutions (about 8 per band, multiplied over the bands)"),
    "sweep_points_linear": (200_000, "grid points"),
    "sweep_points_nonlinear": (2_000, "grid points of a nonlinear model"),
    "simulate_rows": (500, "nonlinear maneuver simulations"),
    "monte_carlo_runs": (20_000, "Monte Carlo runs"),
    "monte_carlo_runs_lab": (1_000, "Monte Carlo runs of the lab rig's motor model"),
    "emulated_ticks": (50_000_000, "controller ticks per run (press, hold, release, observation)"),
}


def check_range(parameter: str, value: float, where: str) -> float:
    """The one range check: ``value`` finite and within ``RANGES[parameter]``, else a UserError
    naming ``where`` (an option, or file:line and key) with the range and its unit."""
    v = float(value)
    shown = value if isinstance(value, str) else f"{v:g}"
    if not math.isfinite(v):
        raise UserError(f"{where}: must be a finite number, got {shown}", param=lead(where))
    if parameter in CHOICES and v not in CHOICES[parameter]:
        raise UserError(f"{where}: must be one of {', '.join(map(str, CHOICES[parameter]))}, got {shown}", param=lead(where))
    lo, hi, unit, what = RANGES[parameter]
    if not lo <= v <= hi:
        raise UserError(f"{where}: {shown} is outside {lo:g} to {hi:g}{' ' + unit if unit else ''} "
                        f"({what})", param=lead(where))
    return v
