"""Band-guaranteed unity-magnitude commands (beyond the paper).

Given frequency bands B_1..B_m, a tolerance Vtol, a minimum switching interval d and optionally
a cap on the impulses and the damping ζ, find the shortest alternating sequence
+1, −1, ..., +1 (odd count n, Σ = 1, so the command is always 0 or 1) at 0 = t_0 < ... < t_{n−1}:

    minimise  t_{n−1} = Σ g_i      over the gaps g_i = t_{i+1} − t_i ≥ d
    subject   V(f)² ≤ Vtol²        for every f in every band.

The semi-infinite constraint is handled by exchange: SLSQP (analytic gradients of V² w.r.t.
the gaps) enforces it on a node set; the result is checked on a dense grid of every band and
the grid's worst local maxima join the node set until the dense check passes (that local
solve is :mod:`shapegen.shaping.bandsolve`; this module searches over seeds, puts the result
on the tick grid and reports).

Initial guesses are structured first: the convolutions of per-band exact UM shapers (UM-ZV,
UM-ZVD, UM-EI and UM-2EI at several tolerances, at each band's geometric centre) that are
themselves unity magnitude. Each is first spread by a minimax step (minimise max V over the
nodes at the seed's duration), then shortened. Then two palindromic seeds from a generator with
a fixed seed (:func:`_symmetric_seeds`) near the best duration found: they reach optima no
convolution lies near (a narrow f₁ band under a reference cap) and replace the convolutions'
result only when shorter. For the paper's bands at 5 % this turns
UM-ZV(low) ⊛ UM-EI at Vtol 0.2 (high), 15 impulses, into a 15-impulse command of 9.68 s with
V ≤ 5 % everywhere in both bands and no interval below 0.21 s, where the paper's 25-impulse
convolved UM-EI command leaves 15 % at the low band's edge, 9 % in the high band, and has
toggles 70 ms apart.

:func:`design_band_command` is the public entry point (used by ``shapegen design --band`` and
the demo); :func:`pareto_table` tabulates tolerance vs duration vs impulses.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from shapegen.shaping import shapers
from shapegen.shaping.convolution import convolve
from shapegen.errors import UserError, as_number
from shapegen.shaping.sensitivity import residual_vibration, worst_per_band
from shapegen.shaping.document import is_unity_magnitude
from shapegen.shaping.bandsolve import (DENSE_POINTS_PER_BAND, NODES_PER_BAND, band_nodes,
                                        dense_violations, minimax_spread, optimise_seed)
from shapegen.shaping.grid import (check_tick_s, descend_on_grid, min_gap_ticks, nearest_ticks,
                                   open_gaps, quantisation_report, ticks_to_cover)
from shapegen.threads import single_threaded

# Without an explicit cap, look for designs of at most this many impulses first (the paper's
# per-mode convolution needs 25; fewer toggles mean less relay/drive wear), and extend the
# search up to EXTENDED_MAX_IMPULSES only if none is feasible.
DEFAULT_MAX_IMPULSES = 15
EXTENDED_MAX_IMPULSES = 35


# ----------------------------------------------------------------------------- seeds

def _seed_factors(band, vtol, zeta):
    """Exact per-band UM shapers at the band's geometric centre (the convolution factors)."""
    f = math.sqrt(band[0] * band[1])
    out = [("um-zv", shapers.um_zv(f, zeta)), ("um-zvd", shapers.um_zvd(f, zeta))]
    for v in (vtol, 2 * vtol, 4 * vtol):
        for kind, fn in (("um-ei", shapers.um_ei), ("um-2ei", shapers.um_two_hump_ei)):
            if v < 0.5:
                try:
                    out.append((f"{kind}({v:g})", fn(f, zeta, v)))
                except UserError:      # that kind does not exist at this ζ, Vtol: not a seed
                    pass
    return out


def _seeds(bands, vtol, zeta, max_impulses):
    """UM convolutions of per-band factors with at most ``max_impulses`` impulses."""
    per_band = [_seed_factors(b, vtol, zeta) for b in sorted(bands)]
    seeds = []
    for combo in itertools.product(*per_band):
        t, a = convolve(*[s for _, s in combo])
        if t.size <= max_impulses and is_unity_magnitude(a):
            seeds.append((" ⊛ ".join(name for name, _ in combo), t, a))
    if len(bands) > 1:   # one factor for the whole span, when the bands are close together
        span = (min(b[0] for b in bands), max(b[1] for b in bands))
        for name, (t, a) in _seed_factors(span, vtol, zeta):
            if t.size <= max_impulses:
                seeds.append((f"{name} (whole span)", t, a))
    return seeds


# ----------------------------------------------------------------------------- public API

def _validate(bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s):
    try:
        bands = [(float(lo), float(hi)) for lo, hi in bands_hz]
    except (TypeError, ValueError):
        raise UserError("bands_hz: each band must be a pair LO:HI of numbers", param="bands_hz") from None
    if not bands:
        raise UserError("bands_hz: at least one band is needed", param="bands_hz")
    for lo, hi in bands:
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0:
            raise UserError(f"bands_hz: {lo:g}:{hi:g}: frequencies must be positive finite numbers", param="bands_hz")
        if hi <= lo:
            raise UserError(f"bands_hz: {lo:g}:{hi:g} is {'empty' if hi == lo else 'inverted'} (need LO < HI)", param="bands_hz")
    vtol = shapers.check_vtol(vtol)
    zeta = shapers.check_damping(damping)
    d_min = as_number("min_interval_s", min_interval_s)
    if not math.isfinite(d_min) or d_min < 0:
        raise UserError(f"min_interval_s: must be a non-negative number of seconds, got {min_interval_s!r}", param="min_interval_s")
    if max_impulses is not None:
        if int(max_impulses) == max_impulses and max_impulses > 0 and max_impulses % 2 == 0:
            # The level alternates 0, 1, 0, ... and must end at 1: the count is odd.
            raise UserError(f"max_impulses: a unity-magnitude command has an odd number of "
                            f"impulses, got {int(max_impulses)}", param="max_impulses")
        if int(max_impulses) != max_impulses or max_impulses < 3:
            raise UserError(f"max_impulses: need a whole number ≥ 3 (a UM command has an odd "
                            f"count ≥ 3), got {max_impulses!r}", param="max_impulses")
        max_impulses = int(max_impulses)
    if tick_s is not None:
        check_tick_s(tick_s)
    # There is no cheap general infeasibility bound for d_min; an impossible minimum interval
    # is reported when the search finds nothing (design_band_command).
    return sorted(bands), vtol, d_min, max_impulses, zeta


SEEDS_AGREEING = 2
# The search budget is a count of seeds optimised (each a bounded number of SLSQP iterations),
# never a time: the same inputs give the same design on a loaded or a quiet machine. The most
# promising seeds come first; the paper's bands need 11 of them, the longest search seen 17.
MAX_SEEDS_PER_SEARCH = 24
# Wall-clock safety stop: a design that needs longer than this has hit a pathological case
# or a machine too loaded to be useful; it fails (DesignSafetyStop) rather than returning
# whatever was found so far, which would make the result depend on the load.
SAFETY_STOP_S = 600.0
# After the convolution seeds: palindromic seeds (times symmetric about the midpoint, as the
# time-optimal commands of undamped modes are). They reach optima no convolution of per-band
# shapers lies near: on the default crane's hoist-schedule segments the convolutions' best is
# 0.6–1.4 % longer (7.546 vs 7.496 s at ℓ 24.9–27.1 m, 5.691 vs 5.613 s at ℓ 10–12 m).
# A fixed generator seed: the same inputs give the same design.
SYMMETRIC_IMPULSES = (11, 9)     # one seed each: the winners on those segments
SYMMETRIC_RNG_SEED = 20261215
# A symmetric result replaces the convolution seeds' best only when shorter by more than this
# (an equal optimum reached both ways keeps the convolution's name and bits).
SYMMETRIC_GAIN_S = 1e-4


DETUNING_POINTS = 17      # samples of f·(1 ± detuning) for ReferenceCap's neighbourhood minimum


@dataclass(frozen=True)
class ReferenceCap:
    """Never leave more residual than a reference command: V(f) ≤ min(Vtol, ratio·V_ref(f) + floor).

    A command designed for a narrower band (a hoist-schedule segment) otherwise spends its whole
    Vtol where the reference (the full-envelope command) happens to sit far below it, and a
    configuration then sways more with the shorter command than with the longer one. ``floor``
    (absolute V) keeps the cap away from zero at the reference's own zeros, where no other
    command could follow it.
    """

    times_s: tuple
    amplitudes: tuple
    ratio: float = 1.0
    floor: float = 0.0
    #: the cap applies inside these (lo, hi) ranges (Hz) only, Vtol elsewhere; None: everywhere
    within_hz: tuple | None = None
    #: relative detuning: the cap at f is the reference's smallest V within f·(1 ± detuning),
    #: so the command stays below the reference even when the two see the mode at slightly
    #: different effective frequencies (the payload's amplitude-dependent softening)
    detuning: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ratio) and self.ratio > 0):
            raise UserError(f"reference ratio: must be positive, got {self.ratio!r}")
        if not (math.isfinite(self.floor) and self.floor > 0):
            raise UserError(f"reference floor: must be positive (the cap at the reference's zeros), "
                            f"got {self.floor!r}")

    def cap(self, f_hz, vtol: float, zeta: float) -> np.ndarray:
        f = np.asarray(f_hz, float)
        t_ref, a_ref = np.asarray(self.times_s, float), np.asarray(self.amplitudes, float)
        v_ref = residual_vibration(t_ref, a_ref, f, zeta)
        if self.detuning > 0:
            for k in np.linspace(-1.0, 1.0, DETUNING_POINTS):
                v_ref = np.minimum(v_ref, residual_vibration(t_ref, a_ref, f * (1.0 + k * self.detuning), zeta))
        cap = np.minimum(vtol, self.ratio * v_ref + self.floor)
        if self.within_hz is None:
            return cap
        inside = np.zeros(f.shape, bool)
        for lo, hi in self.within_hz:
            inside |= (f >= lo) & (f <= hi)
        return np.where(inside, cap, vtol)

    def weight(self, vtol: float, zeta: float):
        """f ↦ Vtol / cap(f) ≥ 1: the weighted V·weight ≤ Vtol is the capped V ≤ cap."""
        return lambda f: vtol / self.cap(f, vtol, zeta)

    def report(self, times_s, amps, bands, vtol: float, zeta: float, points: int = DENSE_POINTS_PER_BAND) -> dict:
        """Per band the worst V / cap (≤ 1 when the command keeps to the cap) and where."""
        out = []
        for lo, hi in bands:
            f = np.linspace(lo, hi, points)
            r = residual_vibration(times_s, amps, f, zeta) / self.cap(f, vtol, zeta)
            k = int(np.argmax(r))
            out.append({"band_hz": [lo, hi], "worst_v_over_cap": float(r[k]), "at_hz": float(f[k])})
        return {"ratio": self.ratio, "floor": self.floor, "per_band": out,
                "meets_cap": bool(max(b["worst_v_over_cap"] for b in out) <= 1.0 + 1e-9)}


class DesignSafetyStop(UserError):
    """The band design hit its wall-clock safety stop; no result is returned."""


class _Clock:
    def __init__(self, safety_stop_s):
        self.start = time.monotonic()
        self.limit = safety_stop_s

    def check(self):
        elapsed = time.monotonic() - self.start
        if self.limit is not None and elapsed > self.limit:
            raise DesignSafetyStop(
                f"bands_hz: the design stopped at its safety limit of {self.limit:g} s of wall clock "
                f"(no result: a partial search would depend on the machine's load); retry on a "
                f"less loaded machine or with fewer bands", param="bands_hz")


def _ranked_seeds(bands, vtol, zeta, cap, weight=None):
    """The seeds of ≤ cap impulses, most promising first: fewest impulses, then smallest seed
    (weighted) V over the band nodes (name breaks ties, so the order never depends on sort
    stability)."""
    nodes = band_nodes(bands, NODES_PER_BAND)
    s_n = np.ones(nodes.size) if weight is None else weight(nodes)
    seeds = _seeds(bands, vtol, zeta, cap)
    seeds.sort(key=lambda s: (s[1].size, float(np.max(s_n * residual_vibration(s[1], s[2], nodes, zeta))),
                              s[0]))
    return seeds


def _symmetric_seeds(duration_s, d_min, cap):
    """Palindromic UM seeds of ≤ cap impulses near ``duration_s``, one per count of
    SYMMETRIC_IMPULSES: random gaps (≥ d_min, mirrored about the midpoint), amplitudes
    +1, −1, …, +1."""
    rng = np.random.default_rng(SYMMETRIC_RNG_SEED)
    seeds = []
    for n in (n for n in SYMMETRIC_IMPULSES if n <= cap):
        total = duration_s * rng.uniform(0.9, 1.05)
        half = rng.dirichlet(np.full((n - 1) // 2, rng.uniform(0.5, 3.0)))
        free = total - d_min * (n - 1)
        if free <= 0:
            continue
        gaps = np.concatenate([half, half[::-1]]) * (free / 2) + d_min
        seeds.append((f"symmetric ({n} impulses)", np.concatenate([[0.0], np.cumsum(gaps)]),
                      np.array([(-1.0) ** i for i in range(n)])))
    return seeds


def _search(bands, vtol, d_min, zeta, cap, clock, max_seeds=MAX_SEEDS_PER_SEARCH, weight=None,
            reference=None):
    """Optimise the seeds of ≤ cap impulses, most promising first; stop once SEEDS_AGREEING of
    them have reached feasible designs (in practice they converge to the same optimum) or
    ``max_seeds`` have been tried."""
    results = []
    seeds = _ranked_seeds(bands, vtol, zeta, cap, weight)[:max_seeds]
    if reference is not None and len(reference.times_s) <= cap:
        # The reference keeps to its own cap: a seed that is feasible from the start, tried
        # last so the structured seeds (usually shorter) are preferred when they succeed.
        seeds.append(("reference", np.asarray(reference.times_s, float),
                      np.asarray(reference.amplitudes, float)))
    for name, t0, a in seeds:
        clock.check()
        out = optimise_seed(t0, a, bands, vtol, d_min, zeta, weight)
        if out is not None:
            results.append({"seed": name, "times": out[0], "amps": a, "worst_v": out[1]})
            if len(results) >= SEEDS_AGREEING:
                break
    if results:
        best = min(float(r["times"][-1]) for r in results)
        for name, t0, a in _symmetric_seeds(best, d_min, cap):
            clock.check()
            out = optimise_seed(t0, a, bands, vtol, d_min, zeta, weight,
                                longest_s=best - SYMMETRIC_GAIN_S)
            if out is not None and float(out[0][-1]) < best - SYMMETRIC_GAIN_S:
                results.append({"seed": name, "times": out[0], "amps": a, "worst_v": out[1]})
    return results


#: The modules a band design's result depends on (with numpy's and scipy's versions): the
#: stored results of :func:`design_band_command` ``(cache=True)`` are keyed by their source.
DESIGN_CODE = ("shapegen.shaping.banddesign", "shapegen.shaping.bandsolve", "shapegen.shaping.shapers",
               "shapegen.shaping.convolution", "shapegen.shaping.sensitivity", "shapegen.shaping.document", "shapegen.shaping.grid",
               "shapegen.threads", "shapegen.errors")


def design_band_command(bands_hz, vtol, min_interval_s, max_impulses=None, damping=0.0,
                        tick_s=None, max_seeds: int = MAX_SEEDS_PER_SEARCH,
                        safety_stop_s: float | None = SAFETY_STOP_S,
                        reference: ReferenceCap | None = None, cache: bool = False):
    """The shortest UM command with V ≤ Vtol in every band; returns (times_s, amplitudes, report).

    Parameters
    ----------
    bands_hz : sequence of (lo, hi)
        Frequency bands (Hz) in which V ≤ vtol must hold at every frequency.
    vtol : float
        Tolerable residual vibration, a fraction in (0, 1).
    min_interval_s : float
        No two impulses closer than this (relay / drive switching limit).
    max_impulses : int, optional
        Cap on the number of impulses. None: at most DEFAULT_MAX_IMPULSES, extended up to
        EXTENDED_MAX_IMPULSES only if nothing shorter in impulses is feasible.
    damping : float
        Damping ratio ζ of the modes, 0 ≤ ζ < 1.
    tick_s : float, optional
        Controller tick: the returned times are on this grid, optimised on the grid itself,
        and the report gives V before and after quantisation.
    reference : ReferenceCap, optional
        Also keep V ≤ ratio·V_ref + floor of a reference command everywhere in the bands (the
        report's ``reference`` gives the worst V / cap per band).
    cache : bool
        Keep the result in the user's cache directory (below).

    Returns
    -------
    times_s, amplitudes, report : the command and a dict with duration_s, impulses,
        min_interval_s, worst_v_per_band (dense grid), the seed used, the comparison with the
        convolution of per-band UM-EI shapers, the design time and (with tick_s) the
        quantisation figures.

    With ``cache=True`` the result is also kept in the user's cache directory
    (:mod:`shapegen.cachedir`), keyed by the validated inputs and the source of
    :data:`DESIGN_CODE`: a later call with the same inputs returns the same bits without the
    search (the report's ``design_time_s`` is then the time of the lookup). A computed result
    is returned as it is stored (plain lists and floats in the report), so a hit and a miss give
    the same data. ``SHAPEGEN_RESULT_CACHE=0`` turns the store off.
    """
    checked = _checked(bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s, max_seeds)
    args = (bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s, max_seeds, safety_stop_s,
            reference)
    if not cache:
        return _design_band_command(*args)
    from shapegen import cachedir
    t0 = time.monotonic()
    key = _stored_key(*checked, tick_s, max_seeds, reference)
    hit = _stored(key, t0)
    if hit is None:
        t, a, report = _design_band_command(*args)
        stored = cachedir.store_result(key, {"times_s": cachedir.plain(t), "amplitudes": cachedir.plain(a),
                                             "report": cachedir.plain(report)})
        hit = (np.asarray(stored["times_s"], dtype=float), np.asarray(stored["amplitudes"], dtype=float),
               stored["report"])
    return hit


def _checked(bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s, max_seeds) -> tuple:
    """The validated inputs (bands, vtol, min interval, impulse cap, damping) of a design;
    UserError for inputs :func:`design_band_command` refuses."""
    checked = _validate(bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s)
    if int(max_seeds) != max_seeds or max_seeds < 1:
        raise UserError(f"max_seeds: need a whole number ≥ 1, got {max_seeds!r}")
    return checked


def _stored_key(bands, v, d_min, max_imp, zeta, tick_s, max_seeds, reference) -> str:
    """The result store's key of a design with these validated inputs."""
    from dataclasses import asdict

    from shapegen import cachedir
    inputs = {"bands_hz": [list(b) for b in bands], "vtol": v, "min_interval_s": d_min,
              "max_impulses": max_imp, "damping": zeta,
              "tick_s": None if tick_s is None else float(tick_s), "max_seeds": int(max_seeds),
              "reference": None if reference is None else cachedir.plain(asdict(reference))}
    return cachedir.result_key("band-design", inputs, cachedir.code_hash(*DESIGN_CODE))


def _stored(key: str, t0: float):
    """The stored design of ``key`` as (times, amplitudes, report), its ``design_time_s`` the
    lookup's time since ``t0``; None when the store does not hold it (or is off)."""
    from shapegen import cachedir
    hit = cachedir.load_result(key)
    if hit is None:
        return None
    hit["report"]["design_time_s"] = time.monotonic() - t0
    return (np.asarray(hit["times_s"], dtype=float), np.asarray(hit["amplitudes"], dtype=float),
            hit["report"])


def band_command_stored(bands_hz, vtol, min_interval_s, max_impulses=None, damping=0.0,
                        tick_s=None, max_seeds: int = MAX_SEEDS_PER_SEARCH,
                        reference: ReferenceCap | None = None) -> bool:
    """Whether :func:`design_band_command` ``(cache=True)`` with these inputs is a lookup (its
    result is in the user's store); False for inputs it refuses, or with the store off."""
    try:
        return load_stored_band_command(bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s,
                                        max_seeds, reference) is not None
    except UserError:
        return False


def load_stored_band_command(bands_hz, vtol, min_interval_s, max_impulses=None, damping=0.0,
                             tick_s=None, max_seeds: int = MAX_SEEDS_PER_SEARCH,
                             reference: ReferenceCap | None = None):
    """What :func:`design_band_command` ``(cache=True)`` would return from the user's store, or
    None when it would have to search (a caller with many designs sends only these to workers)."""
    t0 = time.monotonic()
    checked = _checked(bands_hz, vtol, min_interval_s, max_impulses, damping, tick_s, max_seeds)
    return _stored(_stored_key(*checked, tick_s, max_seeds, reference), t0)


@single_threaded("scipy.optimize")
def _design_band_command(bands_hz, vtol, min_interval_s, max_impulses=None, damping=0.0,
                         tick_s=None, max_seeds: int = MAX_SEEDS_PER_SEARCH,
                         safety_stop_s: float | None = SAFETY_STOP_S,
                         reference: ReferenceCap | None = None):
    """:func:`design_band_command`, computed (no cache)."""
    bands, vtol, d_min, max_imp, zeta = _validate(bands_hz, vtol, min_interval_s, max_impulses,
                                                  damping, tick_s)
    if int(max_seeds) != max_seeds or max_seeds < 1:
        raise UserError(f"max_seeds: need a whole number ≥ 1, got {max_seeds!r}")
    clock = _Clock(safety_stop_s)
    weight = None if reference is None else reference.weight(vtol, zeta)
    caps = [max_imp] if max_imp is not None else [DEFAULT_MAX_IMPULSES, EXTENDED_MAX_IMPULSES]
    results = []
    for cap in caps:
        results = _search(bands, vtol, d_min, zeta, cap, clock, int(max_seeds), weight, reference)
        if results:
            break
    if not results:
        raise UserError(
            f"min_interval_s/vtol/max_impulses: no unity-magnitude command with at most "
            f"{caps[-1]} impulses, no interval below {d_min:g} s and V ≤ {vtol:g} in "
            + ", ".join(f"{lo:g}-{hi:g} Hz" for lo, hi in bands)
            + (" within the reference command's residual" if reference is not None else "")
            + " was found; relax the minimum interval or the tolerance, or allow more impulses",
            param=("min_interval_s", "vtol", "max_impulses"))
    best = min(results, key=lambda r: (round(float(r["times"][-1]), 6), r["times"].size))
    times, amps = best["times"], best["amps"]
    report = {
        "duration_s": float(times[-1]),
        "impulses": int(times.size),
        "min_interval_s": float(np.min(np.diff(times))),
        "worst_v_per_band": worst_per_band(times, amps, bands, zeta),
        "meets_spec": True,
        "seed": best["seed"],
        "candidates": sorted(({"seed": r["seed"], "impulses": int(r["times"].size),
                               "duration_s": float(r["times"][-1])} for r in results),
                             key=lambda r: r["duration_s"]),
    }
    if tick_s is not None:
        ticks, worst = grid_refine(times, amps, bands, vtol, tick_s, d_min, zeta, weight=weight)
        internal = vtol
        # Rounding ate the margin: design continuous commands with a tighter internal tolerance
        # (room for the grid), put each on the grid, keep the shortest that meets Vtol there.
        for k in (0.95, 0.9, 0.85, 0.8):
            if worst <= vtol:
                break
            clock.check()
            base = optimise_seed(times, amps, bands, k * vtol, d_min, zeta, weight)
            if base is None:
                continue
            t_k, w_k = grid_refine(base[0], amps, bands, vtol, tick_s, d_min, zeta, weight=weight)
            if w_k < worst or (w_k <= vtol and t_k[-1] < ticks[-1]):
                ticks, worst, internal = t_k, w_k, k * vtol
        q = quantisation_report(times, amps, tick_s, bands, zeta, grid_ticks=ticks)
        q["meets_spec_on_grid"] = bool(worst <= vtol)
        q["internal_vtol"] = internal
        times = ticks * tick_s
        report["quantisation"] = q
        report["duration_s"] = float(times[-1])
        report["min_interval_s"] = float(np.min(np.diff(times)))
        report["worst_v_per_band"] = worst_per_band(times, amps, bands, zeta)
        report["meets_spec"] = bool(max(w["worst_v"] for w in report["worst_v_per_band"]) <= vtol)
    if reference is not None:
        report["reference"] = reference.report(times, amps, bands, vtol, zeta)
        report["meets_spec"] = bool(report["meets_spec"] and report["reference"]["meets_cap"])
    report["paper_comparison"] = convolved_um_ei_comparison(bands, vtol, zeta)
    # Timing only (not a design result): callers comparing reports for reproducibility drop it.
    report["design_time_s"] = time.monotonic() - clock.start
    return times, amps, report


def _worst_v_on_nodes(amps, w, tick_s, zeta, scale=None):
    """The grid descent's objective: the largest V over the nodes, |Σ A_i e^{p τ_i}| with τ
    from the last toggle (not normalised: Σ A_i = 1 for a UM command); with ``scale`` (one
    factor per node) the weighted V of a frequency-dependent tolerance."""
    c = complex(zeta, math.sqrt(1.0 - zeta * zeta))
    p = w[:, None] * c
    s_n = np.ones(w.size) if scale is None else np.asarray(scale, float)

    def cost(k):
        tau = (k - k[-1]) * tick_s
        return float(np.max(s_n * np.abs(np.exp(p * tau[None, :]) @ amps)))
    return cost


def grid_refine(times, amps, bands, vtol, tick_s, d_min, zeta,
                stretch=(0.0, 0.0025, 0.005, 0.01, 0.02, 0.04, 0.08, 0.16), weight=None):
    """Put a continuous design on the tick grid, optimising on the grid itself.

    For each stretch of the duration (whole ticks): re-spread the continuous design by minimax
    at that duration (margin below Vtol), round to the grid, and descend on the integer ticks
    (:func:`shapegen.shaping.grid.descend_on_grid`, single and pair moves). The first stretch
    whose dense-grid worst V is ≤ Vtol wins; if none is, the best found is returned and
    flagged by the caller. Returns (ticks, worst V); with ``weight`` (a frequency-dependent
    tolerance, :class:`ReferenceCap`) V is weighted.
    """
    amps = np.asarray(amps, float)
    nodes = band_nodes(bands, 3 * NODES_PER_BAND)
    w = 2 * np.pi * nodes
    scale = None if weight is None else weight(nodes)
    min_gap = min_gap_ticks(d_min, tick_s)
    cost = _worst_v_on_nodes(amps, w, tick_s, zeta, scale)
    t_end = float(np.asarray(times)[-1])
    best = None
    for extra in sorted({int(round(x * t_end / tick_s)) for x in stretch}):
        last = ticks_to_cover(t_end, tick_s) + extra
        t = np.asarray(times, float) * (last * tick_s / t_end)
        gaps = minimax_spread(np.diff(t), amps, w, zeta, max(d_min, min_gap * tick_s),
                        None if scale is None else scale ** 2)
        t = np.concatenate([[0.0], np.cumsum(gaps)])
        t *= last * tick_s / t[-1]
        ticks = open_gaps(nearest_ticks(t, tick_s), min_gap)
        ticks, _ = descend_on_grid(ticks, cost, min_gap, pair_moves=True, max_sweeps=40)
        if weight is None:
            worst = max(r["worst_v"] for r in worst_per_band(ticks * tick_s, amps, bands, zeta))
        else:
            worst, _ = dense_violations(ticks * tick_s, amps, bands, zeta, vtol, weight)
        if best is None or worst < best[1] or (best[1] > vtol and worst <= vtol):
            best = (ticks, worst)
        if worst <= vtol:
            break
    return best


def convolved_um_ei_comparison(bands, vtol, zeta=0.0):
    """The paper's recipe for the same bands: one UM-EI (at Vtol) per band, designed at the
    band's mean frequency, convolved. Its figures, to compare with the direct design."""
    factors = [shapers.um_ei(0.5 * (lo + hi), zeta, vtol) for lo, hi in bands]
    t, a = convolve(*factors)
    return {"recipe": "convolution of per-band UM-EI at each band's mean frequency",
            "times_s": t.tolist(), "amplitudes": a.tolist(),
            "unity_magnitude": is_unity_magnitude(a),
            "duration_s": float(t[-1]), "impulses": int(t.size),
            "min_interval_s": float(np.min(np.diff(t))) if t.size > 1 else None,
            "worst_v_per_band": worst_per_band(t, a, bands, zeta)}


@single_threaded("scipy.optimize")
def pareto_table(bands_hz, min_interval_s, damping=0.0, vtols=(0.05, 0.07, 0.10, 0.15, 0.20),
                 max_impulses=25, max_seeds_per_vtol: int = 2 * MAX_SEEDS_PER_SEARCH,
                 safety_stop_s: float | None = SAFETY_STOP_S):
    """Tolerance vs duration vs impulses for the given bands and minimum interval.

    For each Vtol, every impulse count that has convolution seeds (≤ ``max_impulses``) is
    optimised until its first feasible design; rows give the shortest duration found per
    (Vtol, impulses), with ``pareto`` true when no row of the same Vtol is both shorter and
    has no more impulses. Counts with no feasible design are left out. At most
    ``max_seeds_per_vtol`` seeds are optimised per tolerance (a count, not a time: the table
    depends on its arguments only).
    """
    bands = sorted((float(lo), float(hi)) for lo, hi in bands_hz)
    d_min, zeta = float(min_interval_s), float(damping)
    clock = _Clock(safety_stop_s)
    rows = []
    for v in vtols:
        best, tried = {}, 0
        for name, t0, a in _ranked_seeds(bands, v, zeta, max_impulses):
            if t0.size in best:
                continue
            if tried >= max_seeds_per_vtol:
                break
            clock.check()
            tried += 1
            out = optimise_seed(t0, a, bands, v, d_min, zeta)
            if out is not None:
                best[t0.size] = (out[0], out[1])
        group = []
        for n, (t, w) in sorted(best.items()):
            group.append({"vtol": v, "impulses": int(n), "duration_s": float(t[-1]),
                          "min_interval_s": float(np.min(np.diff(t))), "worst_v": float(w),
                          "times_s": t.tolist()})
        for r in group:
            r["pareto"] = not any(o is not r and o["impulses"] <= r["impulses"]
                                  and o["duration_s"] < r["duration_s"] - 1e-9 for o in group)
        rows.extend(group)
    return rows
