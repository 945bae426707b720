"""Input shapers: one small pure function per kind, each returning ``(times_s, amplitudes)``.

Positive shapers (amplitudes > 0, Σ A = 1): :func:`zv`, :func:`zvd`, :func:`ei`, :func:`two_hump_ei`.
Unity-magnitude shapers (amplitudes +1, −1, +1, ..., every running sum 0 or 1):
:func:`um_zv`, :func:`um_zvd`, :func:`um_ei`, :func:`um_two_hump_ei`.

All designs are exact for a mode of natural frequency f and damping ratio ζ (0 ≤ ζ < 1). With
the complex frequency p = ω (ζ + j√(1−ζ²)) and τ_i = t_i − t_N, the vibration left after the last
impulse, relative to that of one unit impulse, is (Singer & Seering 1990)

    Z(ω) = Σ_i A_i e^{p τ_i},        V(ω) = |Z(ω)| / |Σ_i A_i|.

The constraint equations of each kind are written in Z and its ω-derivatives
Z_ω = Σ A_i c τ_i e^{p τ_i} (c = ζ + j√(1−ζ²)) and solved with :func:`scipy.optimize.root` and an
analytic Jacobian:

=========  ==================================================================================
zero(ω)    Re Z = Im Z = 0            (ω fixed, or an unknown of the system)
dzero(ω)   Re Z_ω = Im Z_ω = 0        (the ZVD derivative constraint)
level(ω)   |Z| = Vtol                 (the EI hump height)
flat(ω)    Re(Z̄ Z_ω) = 0  ⇔  d|Z|/dω = 0   (the top of a hump)
sum        Σ A = 1                    (positive shapers; UM amplitudes are fixed ±1)
=========  ==================================================================================

EI-type shapers put the design frequency at the top of a hump of height Vtol with exact zeros
either side (Singhose, Seering & Singer 1997; Pao & Singhose 1996 for the UM kinds); the two zero
frequencies are unknowns of the system, so the design stays exact with damping. Time is solved in
periods of the design frequency (the equations are scale-free), then scaled by 1/f.

Initial guesses are undamped designs (closed forms, or the undamped UM solutions tabulated below
in periods), continued in ζ and Vtol when the target is far from them. The answer is always the
root of the exact equations, and :func:`verify_shaper` re-checks it by evaluating V.

Size (≈ 500 lines): eight shaper kinds share one exact design core (constraint systems, analytic
Jacobians, seeds); splitting it would separate each kind from the equations it is solved with.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from shapegen.errors import UserError, as_number

TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- validation

def check_frequency(freq_hz, param: str = "frequency_hz") -> float:
    """A mode frequency in Hz: positive and finite (else a UserError naming ``param``)."""
    f = as_number(param, freq_hz)
    if not math.isfinite(f) or f <= 0.0:
        raise UserError(f"{param}: the frequency must be a positive finite number of Hz, got {freq_hz!r}",
                        param=param)
    return f


def check_damping(damping, param: str = "damping") -> float:
    """A damping ratio ζ in [0, 1) (else a UserError naming ``param``)."""
    z = as_number(param, damping)
    if not (math.isfinite(z) and 0.0 <= z < 1.0):
        raise UserError(f"{param}: the damping ratio must be in [0, 1), got {damping!r}", param=param)
    return z


def check_vtol(vtol, param: str = "vtol") -> float:
    """A tolerable residual vibration, a fraction in (0, 1) (else a UserError naming ``param``)."""
    v = as_number(param, vtol)
    if not (math.isfinite(v) and 0.0 < v < 1.0):
        raise UserError(f"{param}: the tolerable vibration must be in (0, 1) (a fraction, 0.05 = 5 %), "
                        f"got {vtol!r}", param=param)
    return v


# --------------------------------------------------------------------------- phasors

def _phasors(t, a, w, zeta):
    """Z, Z_ω, Z_ωω at ω and their partial derivatives w.r.t. every time and amplitude.

    Time derivatives are w.r.t. the absolute instants t_k (t_N enters every τ_i = t_i − t_N).
    """
    c = complex(zeta, math.sqrt(1.0 - zeta * zeta))
    p = w * c
    tau = t - t[-1]
    e = np.exp(p * tau)
    ae = a * e
    z = ae.sum()
    zw = (c * tau * ae).sum()
    zww = (c * c * tau * tau * ae).sum()
    dz_dtau = p * ae
    dzw_dtau = c * ae * (1.0 + p * tau)
    dz_dt = dz_dtau.copy()
    dzw_dt = dzw_dtau.copy()
    dz_dt[-1] = -dz_dtau[:-1].sum()      # τ_N ≡ 0: t_N moves every other τ_i the other way
    dzw_dt[-1] = -dzw_dtau[:-1].sum()
    return z, zw, zww, dz_dt, dzw_dt, e, c * tau * e


@dataclass(frozen=True)
class _System:
    """The unknowns and constraint list of one shaper kind (normalised: design ω = 2π).

    Unknowns x = [t_1 .. t_{n−1}] (+ [A_0 .. A_{n−1}] if ``amplitudes`` is None) + aux frequencies.
    A constraint is (name, w) with w a float (fixed ω) or an int (index of an aux frequency),
    plus ('sum', None).
    """
    n: int
    amplitudes: tuple | None
    n_aux: int
    constraints: tuple
    vtol: float
    zeta: float
    # Required increasing order of the frequencies: aux indices and "D" (the design frequency),
    # e.g. (0, "D", 1): the zeros lie either side of the hump. Guards against a solver that
    # collapses both zeros onto one.
    order: tuple = ()

    def unpack(self, x):
        t = np.concatenate([[0.0], x[:self.n - 1]])
        k = self.n - 1
        if self.amplitudes is None:
            a = x[k:k + self.n]
            k += self.n
        else:
            a = np.asarray(self.amplitudes, float)
        return t, a, x[k:k + self.n_aux]

    def residual(self, x):
        t, a, aux = self.unpack(x)
        n_t = self.n - 1
        n_x = x.size
        rows, jac = [], []
        a_col = n_t
        aux_col = n_t + (self.n if self.amplitudes is None else 0)
        for name, wspec in self.constraints:
            if name == "sum":
                rows.append(a.sum() - 1.0)
                j = np.zeros(n_x)
                j[a_col:a_col + self.n] = 1.0
                jac.append(j)
                continue
            w = float(aux[wspec]) if isinstance(wspec, int) else float(wspec)
            z, zw, zww, dz_dt, dzw_dt, dz_da, dzw_da = _phasors(t, a, w, self.zeta)

            def grad(dt, da, dw):
                j = np.zeros(n_x, dtype=complex)
                j[:n_t] = dt[1:]
                if self.amplitudes is None:
                    j[a_col:a_col + self.n] = da
                if isinstance(wspec, int):
                    j[aux_col + wspec] = dw
                return j

            if name == "zero":
                g = grad(dz_dt, dz_da, zw)
                rows += [z.real, z.imag]
                jac += [g.real, g.imag]
            elif name == "dzero":
                g = grad(dzw_dt, dzw_da, zww)
                rows += [zw.real, zw.imag]
                jac += [g.real, g.imag]
            elif name == "level":
                mag = abs(z)
                g = grad(dz_dt, dz_da, zw)
                rows.append(mag - self.vtol)
                jac.append((np.conj(z) * g).real / mag)
            elif name == "flat":
                # Re(Z̄ Z_ω) = ½ d|Z|²/dω; divided by Vtol so its scale matches the others.
                g_z = grad(dz_dt, dz_da, zw)
                g_zw = grad(dzw_dt, dzw_da, zww)
                rows.append((np.conj(z) * zw).real / self.vtol)
                jac.append((np.conj(g_z) * zw + np.conj(z) * g_zw).real / self.vtol)
            else:  # pragma: no cover - programming error
                raise ValueError(name)
        return np.array(rows), np.array(jac)


def _solve(system: _System, x0) -> np.ndarray | None:
    # A diverging Newton step can overflow e^{pτ}; that trial simply fails (checked below).
    with np.errstate(all="ignore"):
        from scipy.optimize import root   # on first use (start-up of other commands)
        sol = root(system.residual, np.asarray(x0, float), jac=True, method="hybr",
                   options={"xtol": 1e-13})
        if not sol.success or not np.all(np.isfinite(sol.x)):
            return None
        f, _ = system.residual(sol.x)
    if not np.all(np.isfinite(f)) or np.max(np.abs(f)) > 1e-9:
        return None
    t, a, aux = system.unpack(sol.x)
    if np.any(np.diff(t) <= 0.0):
        return None
    seq = [TWO_PI if k == "D" else aux[k] for k in system.order]
    if np.any(np.diff(seq) <= 1e-6):
        return None
    return sol.x


# --------------------------------------------------------------------------- kinds
#
# Each kind: number of impulses, fixed amplitudes (None = free), the constraint list, and the
# undamped seed (times in periods, amplitudes, aux frequencies as ratios to the design frequency).

def _um(n):
    return tuple((-1.0) ** i for i in range(n))


def _um_zv_system(zeta, vtol=None):
    return _System(3, _um(3), 0, (("zero", TWO_PI),), 1.0, zeta)


def _um_zvd_system(zeta, vtol=None):
    return _System(5, _um(5), 0, (("zero", TWO_PI), ("dzero", TWO_PI)), 1.0, zeta)


_EI_ORDER = (0, "D", 1)
_TWO_HUMP_ORDER = (2, 0, "D", 1, 3)


def _ei_constraints(extra_sum: bool):
    c = (("level", TWO_PI), ("flat", TWO_PI), ("zero", 0), ("zero", 1))
    return (("sum", None),) + c if extra_sum else c


def _um_ei_system(zeta, vtol):
    return _System(5, _um(5), 2, _ei_constraints(False), vtol, zeta, _EI_ORDER)


def _two_hump_constraints(extra_sum: bool):
    c = (("zero", TWO_PI), ("level", 0), ("flat", 0), ("level", 1), ("flat", 1),
         ("zero", 2), ("zero", 3))
    return (("sum", None),) + c if extra_sum else c


def _um_2ei_system(zeta, vtol):
    return _System(7, _um(7), 4, _two_hump_constraints(False), vtol, zeta, _TWO_HUMP_ORDER)


def _ei_system(zeta, vtol):
    return _System(3, None, 2, _ei_constraints(True), vtol, zeta, _EI_ORDER)


def _2ei_system(zeta, vtol):
    return _System(4, None, 4, _two_hump_constraints(True), vtol, zeta, _TWO_HUMP_ORDER)


# Undamped seeds at Vtol = 5 % (times in periods). The UM ones are roots of the undamped,
# time-symmetric reduced equations (e.g. UM-EI: 1 + 2cos ωc − 2cos ωb = −Vtol, d/dω = 0 at ω = 2π);
# aux frequencies are found from the seed's own V curve (see _aux_guess).
_SEED_VTOL = 0.05
# A continuation step that moves any impulse by more than this (periods) has jumped branches.
_MAX_TIME_JUMP = 0.08
_UM_SEEDS = {
    "um-zv": (0.0, 1 / 6, 1 / 3),
    "um-zvd": (0.0, 0.08951, 0.36623, 0.64295, 0.73246),
    "um-ei": (0.0, 0.094076, 0.368366, 0.642656, 0.736732),
    "um-2ei": (0.0, 0.0600, 0.4010, 0.5932, 0.7855, 1.1265, 1.1865),
}


def _positive_ei_seed(vtol):
    """Singhose's undamped EI: [(1+V)/4, (1−V)/2, (1+V)/4] at 0, T/2, T."""
    return np.array([0.0, 0.5, 1.0]), np.array([(1 + vtol) / 4, (1 - vtol) / 2, (1 + vtol) / 4])


def _positive_2ei_seed(vtol):
    """Singhose's undamped two-hump EI at 0, T/2, T, 3T/2."""
    x = (vtol * vtol * (math.sqrt(1 - vtol * vtol) + 1)) ** (1 / 3)
    a1 = (3 * x * x + 2 * x + 3 * vtol * vtol) / (16 * x)
    a2 = 0.5 - a1
    return np.array([0.0, 0.5, 1.0, 1.5]), np.array([a1, a2, a2, a1])


_HUMP_KINDS = ("2ei", "um-2ei")


def _v_normalised(t, a, ratios, zeta):
    w = TWO_PI * np.asarray(ratios)[:, None]
    c = complex(zeta, math.sqrt(1 - zeta * zeta))
    return np.abs((a * np.exp(w * c * (t - t[-1]))).sum(axis=1)) / abs(a.sum())


def _aux_guess(kind, t, a, zeta):
    """Aux frequencies (normalised ω) read off the seed's own V curve.

    EI kinds: the local minima of V nearest below and above the design frequency. Two-hump
    kinds: the local maxima nearest either side of it (the humps), then the minima just
    outside those (the outer zeros).
    """
    if kind not in _VTOL_SYSTEM_KINDS:
        return []
    r = np.linspace(0.15, 3.0, 8001)
    v = _v_normalised(t, a, r, zeta)
    i = np.arange(1, r.size - 1)
    maxima = r[i[(v[i] >= v[i - 1]) & (v[i] > v[i + 1])]]
    minima = r[i[(v[i] <= v[i - 1]) & (v[i] < v[i + 1])]]

    def below(xs, x):
        xs = xs[xs < x - 1e-3]
        return xs[-1] if xs.size else 0.5 * x

    def above(xs, x):
        xs = xs[xs > x + 1e-3]
        return xs[0] if xs.size else 1.5 * x

    if kind in _HUMP_KINDS:
        lo_hump, hi_hump = below(maxima, 1.0), above(maxima, 1.0)
        out = [lo_hump, hi_hump, below(minima, lo_hump), above(minima, hi_hump)]
    else:
        out = [below(minima, 1.0), above(minima, 1.0)]
    return [TWO_PI * x for x in out]


_VTOL_SYSTEM_KINDS = ("ei", "2ei", "um-ei", "um-2ei")

_SYSTEMS = {"um-zv": _um_zv_system, "um-zvd": _um_zvd_system, "um-ei": _um_ei_system,
            "um-2ei": _um_2ei_system, "ei": _ei_system, "2ei": _2ei_system}


def _seed_vector(kind, zeta_seed, vtol):
    """x0 for the kind's system from the undamped seed (aux read at ``zeta_seed``)."""
    if kind in _UM_SEEDS:
        t = np.array(_UM_SEEDS[kind])
        a = np.array(_um(t.size))
        x = list(t[1:])
    else:
        t, a = (_positive_ei_seed if kind == "ei" else _positive_2ei_seed)(vtol)
        x = list(t[1:]) + list(a)
    return np.array(x + _aux_guess(kind, t, a, zeta_seed))


def _needs_vtol(kind):
    return kind in ("ei", "2ei", "um-ei", "um-2ei")


@functools.lru_cache(maxsize=256)
def _normalised_design(kind: str, zeta: float, vtol: float) -> tuple[tuple, tuple]:
    """(times in periods, amplitudes) of the exact design, by root finding with continuation."""
    make = _SYSTEMS[kind]
    v0 = vtol if (kind in ("ei", "2ei") or not _needs_vtol(kind)) else _SEED_VTOL
    x = _seed_vector(kind, 0.0, v0)
    # Continue from the seed (ζ = 0, Vtol = v0) to the target in as few steps as converge.
    start = np.array([0.0, v0])
    goal = np.array([zeta, vtol])
    done = 0.0
    step = 1.0
    n_t = make(0.0, v0).n - 1          # the time unknowns lead the vector
    while done < 1.0:
        trial = min(1.0, done + step)
        z_t, v_t = start + trial * (goal - start)
        xs = _solve(make(float(z_t), float(v_t)), x)
        if xs is not None and np.max(np.abs(xs[:n_t] - x[:n_t])) > _MAX_TIME_JUMP:
            xs = None                     # converged onto another branch: take a smaller step
        if xs is None:
            step /= 2.0
            if step < 1.0 / 512:
                raise UserError(f"damping/vtol: no exact {kind} design converged for damping {zeta:g}"
                                + (f", Vtol {vtol:g}" if _needs_vtol(kind) else "")
                                + "; try a smaller damping ratio or a tolerance nearer 0.05",
                                param=("damping", "vtol"))
            continue
        x, done = xs, trial
        step = min(1.0, step * 2.0)
    t, a, aux = make(zeta, vtol).unpack(x)
    if _needs_vtol(kind):
        # The equations only pin V at isolated points; insist that the solution really is the
        # EI shape: V ≤ Vtol everywhere between the outer zeros (no stray hump above Vtol).
        lo, hi = (aux[2], aux[3]) if kind in _HUMP_KINDS else (aux[0], aux[1])
        r = np.linspace(lo, hi, 4001) / TWO_PI
        vr = _v_normalised(t, a, r, zeta)
        # ... and the zeros are the first ones either side: the only interior minima of V
        # between them are the design zero (two-hump kinds), no near-miss dips.
        i = np.arange(1, r.size - 1)
        dips = r[i[(vr[i] <= vr[i - 1]) & (vr[i] < vr[i + 1])]]
        dips = dips[np.abs(dips - 1.0) > 2e-3]
        if np.max(vr) > vtol * (1.0 + 1e-6) or dips.size or not (0.25 < r[0] and r[-1] < 3.0):
            raise UserError(f"damping/vtol: no exact {kind} design with Vtol {vtol:g} and damping {zeta:g} "
                            "(the zero-hump-zero shape does not exist there); "
                            "try a smaller damping ratio or tolerance", param=("damping", "vtol"))
    return tuple(t), tuple(a)


def _damped_period_factor(zeta):
    return math.sqrt(1.0 - zeta * zeta)


# --------------------------------------------------------------------------- public kinds

def zv(freq_hz: float, damping: float = 0.0):
    """Zero Vibration (Smith's Posicast): A = [1, K]/(1+K) at 0, T_d/2; K = e^{−ζπ/√(1−ζ²)}.

    Closed form, exact for any 0 ≤ ζ < 1.
    """
    f, z = check_frequency(freq_hz), check_damping(damping)
    k = math.exp(-z * math.pi / _damped_period_factor(z))
    td = 1.0 / (f * _damped_period_factor(z))
    return np.array([0.0, td / 2]), np.array([1.0, k]) / (1.0 + k)


def zvd(freq_hz: float, damping: float = 0.0):
    """Zero Vibration and Derivative: A = [1, 2K, K²]/(1+K)² at 0, T_d/2, T_d (closed form)."""
    f, z = check_frequency(freq_hz), check_damping(damping)
    k = math.exp(-z * math.pi / _damped_period_factor(z))
    td = 1.0 / (f * _damped_period_factor(z))
    return np.array([0.0, td / 2, td]), np.array([1.0, 2 * k, k * k]) / (1.0 + k) ** 2


def _scaled(kind, freq_hz, damping, vtol):
    f, z = check_frequency(freq_hz), check_damping(damping)
    v = check_vtol(vtol) if _needs_vtol(kind) else 1.0
    t, a = _normalised_design(kind, z, v)
    return np.asarray(t) / f, np.asarray(a)


def ei(freq_hz: float, damping: float = 0.0, vtol: float = 0.05):
    """Extra Insensitive (3 positive impulses): V = Vtol and dV/dω = 0 at f, V = 0 either side."""
    return _scaled("ei", freq_hz, damping, vtol)


def two_hump_ei(freq_hz: float, damping: float = 0.0, vtol: float = 0.05):
    """Two-hump EI (4 positive impulses): V = 0 at f, two humps of height Vtol, zeros outside."""
    return _scaled("2ei", freq_hz, damping, vtol)


def um_zv(freq_hz: float, damping: float = 0.0):
    """Unity-magnitude ZV: +1, −1, +1 with V(f) = 0; undamped it is 0, T/6, T/3."""
    return _scaled("um-zv", freq_hz, damping, None)


def um_zvd(freq_hz: float, damping: float = 0.0):
    """Unity-magnitude ZVD: five ±1 impulses with V = 0 and dV/dω = 0 at f."""
    return _scaled("um-zvd", freq_hz, damping, None)


def um_ei(freq_hz: float, damping: float = 0.0, vtol: float = 0.05):
    """Unity-magnitude EI (Pao & Singhose 1996): five ±1 impulses, f at the top of a hump of
    height Vtol with exact zeros either side."""
    return _scaled("um-ei", freq_hz, damping, vtol)


def um_two_hump_ei(freq_hz: float, damping: float = 0.0, vtol: float = 0.05):
    """Unity-magnitude two-hump EI: seven ±1 impulses, V = 0 at f, two humps of height Vtol."""
    return _scaled("um-2ei", freq_hz, damping, vtol)


SHAPERS = {
    "zv": zv, "zvd": zvd, "ei": ei, "2ei": two_hump_ei,
    "um-zv": um_zv, "um-zvd": um_zvd, "um-ei": um_ei, "um-2ei": um_two_hump_ei,
}
UNITY_MAGNITUDE_KINDS = ("um-zv", "um-zvd", "um-ei", "um-2ei")
VTOL_KINDS = ("ei", "2ei", "um-ei", "um-2ei")


def design_shaper(kind: str, freq_hz: float, damping: float = 0.0, vtol: float = 0.05):
    """Dispatch by the CLI name of the kind (``zv``, ``um-ei``, ...).

    Parameters
    ----------
    kind : str
        ``zv``, ``zvd``, ``ei``, ``2ei`` (positive) or ``um-zv``, ``um-zvd``, ``um-ei``, ``um-2ei``.
    freq_hz : float
        The mode's natural frequency (Hz).
    damping : float
        Its damping ratio ζ, 0 ≤ ζ < 1.
    vtol : float
        Tolerable residual vibration of the EI kinds, a fraction in (0, 1).

    Returns
    -------
    times_s, amplitudes : ndarray
        The impulses, sorted by time, the first at 0.
    """
    if kind not in SHAPERS:
        raise UserError(f"shaper_kind: unknown kind {kind!r} (choose from {', '.join(SHAPERS)})",
                        param="shaper_kind")
    fn = SHAPERS[kind]
    return fn(freq_hz, damping, vtol) if kind in VTOL_KINDS else fn(freq_hz, damping)


# --------------------------------------------------------------------------- verification

def constraint_report(kind: str, times_s, amplitudes, freq_hz: float, damping: float = 0.0,
                      vtol: float = 0.05, points: int = 20001) -> dict:
    """Re-check a design by evaluating V itself (not the solver's residuals).

    Returns V and dV/df at the design frequency, Σ A, the local V extrema/zeros found on a
    dense grid 0.2 f .. 2.5 f, and booleans for unity magnitude and increasing times.
    """
    from shapegen.shaping.sensitivity import residual_vibration
    t = np.asarray(times_s, float)
    a = np.asarray(amplitudes, float)
    h = 1e-6 * freq_hz
    v0 = float(residual_vibration(t, a, freq_hz, damping))
    dv = float((residual_vibration(t, a, freq_hz + h, damping)
                - residual_vibration(t, a, freq_hz - h, damping)) / (2 * h))
    f = np.linspace(0.2 * freq_hz, 2.5 * freq_hz, points)
    v = residual_vibration(t, a, f, damping)
    interior = np.arange(1, f.size - 1)
    is_max = (v[interior] >= v[interior - 1]) & (v[interior] > v[interior + 1])
    is_min = (v[interior] <= v[interior - 1]) & (v[interior] < v[interior + 1])
    csum = np.cumsum(a)
    return {
        "v_at_design": v0,
        "dv_df_at_design": dv,
        "sum_amplitudes": float(a.sum()),
        "unity_magnitude": bool(np.all(np.isclose(np.abs(a), 1.0))
                                and np.all(np.isclose(csum, 0.0) | np.isclose(csum, 1.0))),
        "times_increasing": bool(np.all(np.diff(t) > 0)),
        "local_max_hz": f[interior[is_max]].tolist(),
        "local_max_v": v[interior[is_max]].tolist(),
        "local_min_hz": f[interior[is_min]].tolist(),
        "local_min_v": v[interior[is_min]].tolist(),
    }
