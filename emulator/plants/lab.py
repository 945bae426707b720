"""The laboratory rig (paper §4.3): a relay-switched DC motor moving a trolley with a pendulum.

Power stage. The run relay's changeover contact puts the supply V across the armature (polarity
from the direction relays) or, released, shorts it: the motor then brakes dynamically instead of
coasting, which is what makes a relay-switched velocity command bang–off–bang at all. So the
armature sees u·V with u ∈ {−1, 0, 1} from :func:`emulator.relay.drive_level`.

Motor, gear and pulley (armature resistance R_a, inductance L_a, back-EMF constant K_e, torque
constant K_t, gear ratio N with efficiency η, pulley radius r; the rotor speed is ω = N v / r)::

    L_a di/dt = u V − R_a i − K_e N v / r
    F = η N K_t i / r                                    (belt force on the trolley)

Trolley and pendulum (trolley mass M_t plus the rotor inertia reflected through gear and pulley,
M = M_t + J_m (N/r)², i.e. J_eq = J_m + M_t (r/N)² on the motor side; pendulum point mass m on a
rigid rod ℓ, angle φ from the vertical, payload at x + ℓ sin φ; viscous + smoothed Coulomb
friction F_f = c_v v + F_c tanh(v/v_s); joint damping c_φ)::

    (M + m) ẍ + m ℓ (φ̈ cos φ − φ̇² sin φ) = F − F_f
    m ℓ² φ̈ + m ℓ ẍ cos φ + m g ℓ sin φ + c_φ φ̇ = 0

Eliminating φ̈ gives ẍ (M + m sin²φ) = F − F_f + m g sin φ cos φ + m ℓ φ̇² sin φ + c_φ φ̇ cos φ / ℓ.
The electrical time constant (~1 ms) is stiff next to the pendulum, so each constant-voltage
segment between contact edges is integrated with LSODA; the segments are few.

The ideal-actuator reference moves the trolley at exactly v_ss·command (v_ss the motor's steady
speed), with the velocity steps applied as exact impulsive events: ℓ Δφ̇ = −Δv cos φ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shapegen.errors import UserError
from shapegen.settings.schema import EMULATOR_SCHEMA

RTOL = 1e-8
ATOL = 1e-10


#: The ``[lab]`` section of the emulator parameters (shapegen/settings/schema.py): the defaults, once.
_LAB = {k.name: k.value() for k in EMULATOR_SCHEMA if k.section == "lab"}


@dataclass(frozen=True)
class LabRig:
    """Parameters of the laboratory rig (SI). Defaults: the schema's ``[lab]`` emulator parameters."""

    supply_v: float = _LAB["supply_v"]
    armature_resistance_ohm: float = _LAB["armature_resistance_ohm"]
    armature_inductance_h: float = _LAB["armature_inductance_h"]
    back_emf_v_s: float = _LAB["back_emf_v_s"]
    torque_n_m_a: float = _LAB["torque_n_m_a"]
    rotor_inertia_kg_m2: float = _LAB["rotor_inertia_kg_m2"]
    gear_ratio: float = _LAB["gear_ratio"]
    gear_efficiency: float = _LAB["gear_efficiency"]
    pulley_radius_m: float = _LAB["pulley_radius_m"]
    trolley_mass_kg: float = _LAB["trolley_mass_kg"]
    viscous_friction_n_s_m: float = _LAB["viscous_friction_n_s_m"]
    coulomb_friction_n: float = _LAB["coulomb_friction_n"]
    friction_smoothing_m_s: float = _LAB["friction_smoothing_m_s"]
    pendulum_mass_kg: float = _LAB["pendulum_mass_kg"]
    pendulum_length_m: float = _LAB["pendulum_length_m"]
    pendulum_damping_n_m_s: float = _LAB["pendulum_damping_n_m_s"]
    g: float = _LAB["g"]

    def __post_init__(self) -> None:
        for name, v in self.__dict__.items():
            ok = math.isfinite(v) and (v >= 0 if name in ("viscous_friction_n_s_m", "coulomb_friction_n",
                                                           "pendulum_damping_n_m_s") else v > 0)
            if not ok:
                raise UserError(f"lab.{name}: must be a {'non-negative' if v == 0 else 'positive'} "
                                f"finite number, got {v!r}")
        if self.gear_efficiency > 1:
            raise UserError(f"lab.gear_efficiency: must be ≤ 1, got {self.gear_efficiency!r}")

    @property
    def reflected_mass_kg(self) -> float:
        """M = M_t + J_m (N/r)²: trolley plus rotor inertia seen at the trolley."""
        k = self.gear_ratio / self.pulley_radius_m
        return self.trolley_mass_kg + self.rotor_inertia_kg_m2 * k * k

    @property
    def pendulum_frequency_hz(self) -> float:
        return math.sqrt(self.g / self.pendulum_length_m) / (2 * math.pi)

    @property
    def mechanical_time_constant_s(self) -> float:
        """τ_m = M_eq R_a / (η K_t K_e (N/r)²) (+ viscous friction): the speed lag of the motor."""
        k = self.gear_ratio / self.pulley_radius_m
        return self.reflected_mass_kg / (self.gear_efficiency * self.torque_n_m_a * self.back_emf_v_s
                                         * k * k / self.armature_resistance_ohm
                                         + self.viscous_friction_n_s_m)

    def steady_speed_m_s(self) -> float:
        """Trolley speed at full voltage once the transients died out (force balance)."""
        k = self.gear_ratio / self.pulley_radius_m

        def balance(v):
            i = (self.supply_v - self.back_emf_v_s * k * v) / self.armature_resistance_ohm
            return (self.gear_efficiency * self.torque_n_m_a * k * i - self.viscous_friction_n_s_m * v
                    - self.coulomb_friction_n * math.tanh(v / self.friction_smoothing_m_s))
        v_max = self.supply_v / (self.back_emf_v_s * k)
        if balance(1e-9) <= 0:
            raise UserError("lab: the motor cannot overcome the Coulomb friction at full voltage")
        from scipy.optimize import brentq   # on first use (start-up of the crane plant)
        return brentq(balance, 1e-9, v_max)

    def rhs(self, u: float):
        V = u * self.supply_v
        k = self.gear_ratio / self.pulley_radius_m
        M, m, ell, g = self.reflected_mass_kg, self.pendulum_mass_kg, self.pendulum_length_m, self.g
        Ra, La, Ke = self.armature_resistance_ohm, self.armature_inductance_h, self.back_emf_v_s
        kf = self.gear_efficiency * self.torque_n_m_a * k
        cv, Fc, vs, cp = (self.viscous_friction_n_s_m, self.coulomb_friction_n,
                          self.friction_smoothing_m_s, self.pendulum_damping_n_m_s)

        def f(_t, y):
            i, _x, v, phi, dphi = y
            s, c = math.sin(phi), math.cos(phi)
            force = kf * i - cv * v - Fc * math.tanh(v / vs)
            xdd = (force + m * g * s * c + m * ell * dphi * dphi * s + cp * dphi * c / ell) / (M + m * s * s)
            phidd = -(xdd * c + g * s) / ell - cp * dphi / (m * ell * ell)
            return [(V - Ra * i - Ke * k * v) / La, v, xdd, dphi, phidd]
        return f


@dataclass(frozen=True)
class LabResponse:
    t_s: np.ndarray
    trolley_x_m: np.ndarray
    trolley_v_m_s: np.ndarray
    phi_rad: np.ndarray
    current_a: np.ndarray
    rel_x_m: np.ndarray          # payload horizontal position relative to the trolley, ℓ sin φ

    def residual_pp_m(self, window_start_s: float) -> float:
        sel = self.t_s >= window_start_s - 1e-12
        return float(np.ptp(self.rel_x_m[sel])) if sel.any() else 0.0


def _grid(t_end_s: float, rate_hz: float) -> np.ndarray:
    return np.linspace(0.0, t_end_s, int(round(t_end_s * rate_hz)) + 1)


def simulate_rig(rig: LabRig, level_times_s, levels, t_end_s: float, rate_hz: float = 200.0) -> LabResponse:
    """Response of the rig to the armature command u(t) (edges; u = 0 before the first)."""
    times = np.asarray(level_times_s, float)
    lv = np.asarray(levels, float)
    bounds = np.concatenate([[0.0], times[(times > 0) & (times < t_end_s)], [t_end_s]])
    u_of = np.concatenate([[0.0], lv])
    t_out = _grid(t_end_s, rate_hz)
    y_out = np.zeros((t_out.size, 5))
    y = np.zeros(5)
    for j in range(bounds.size - 1):
        ta, tb = bounds[j], bounds[j + 1]
        u = u_of[np.searchsorted(times, ta, side="right")]
        last = j == bounds.size - 2
        lo = np.searchsorted(t_out, ta, side="left")
        hi = np.searchsorted(t_out, tb, side="right" if last else "left")
        if tb <= ta:
            continue
        from scipy.integrate import solve_ivp
        sol = solve_ivp(rig.rhs(u), (ta, tb), y, method="LSODA", rtol=RTOL, atol=ATOL,
                        dense_output=hi > lo)
        if hi > lo:
            y_out[lo:hi] = sol.sol(t_out[lo:hi]).T
        y = sol.y[:, -1]
    rel = rig.pendulum_length_m * np.sin(y_out[:, 3])
    return LabResponse(t_out, y_out[:, 1], y_out[:, 2], y_out[:, 3], y_out[:, 0], rel)


def simulate_ideal(rig: LabRig, toggle_times_s, toggle_amplitudes, t_end_s: float,
                   rate_hz: float = 200.0) -> LabResponse:
    """The ideal actuator: trolley velocity v_ss × command, steps as exact impulsive events."""
    v_ss = rig.steady_speed_m_s()
    ell, g = rig.pendulum_length_m, rig.g
    cp = rig.pendulum_damping_n_m_s / (rig.pendulum_mass_kg * ell * ell)
    times = np.asarray(toggle_times_s, float)
    dv = v_ss * np.asarray(toggle_amplitudes, float)
    t_out = _grid(t_end_s, rate_hz)
    phi_out = np.zeros(t_out.size)
    y = np.zeros(2)
    bounds = np.concatenate([[0.0], times, [t_end_s]])
    jumps = np.concatenate([[0.0], dv])

    def f(_t, s):
        return [s[1], -g * math.sin(s[0]) / ell - cp * s[1]]
    for j in range(bounds.size - 1):
        ta, tb = bounds[j], bounds[j + 1]
        y = np.array([y[0], y[1] - jumps[j] * math.cos(y[0]) / ell])
        last = j == bounds.size - 2
        lo = np.searchsorted(t_out, ta, side="left")
        hi = np.searchsorted(t_out, tb, side="right" if last else "left")
        if tb <= ta:
            continue
        from scipy.integrate import solve_ivp
        sol = solve_ivp(f, (ta, tb), y, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=hi > lo)
        if hi > lo:
            phi_out[lo:hi] = sol.sol(t_out[lo:hi])[0]
        y = sol.y[:, -1]
    since = np.maximum(t_out[:, None] - times[None, :], 0.0)
    v = (dv[None, :] * (since > 0)).sum(axis=1)
    x = (dv[None, :] * since).sum(axis=1)
    return LabResponse(t_out, x, v, phi_out, np.zeros(t_out.size), ell * np.sin(phi_out))
