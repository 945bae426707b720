"""The controller's tick grid: everything that depends on toggles landing on whole ticks.

Firmware toggles on ticks (1 ms on the PSoC, 10 or 100 ms with S7-200 timers), so the command
that runs is the shaper with impulses at k_i Δ, k_i = round(t_i / Δ). This module is the one
place for

* the tick itself: :func:`parse_tick_us` (a whole number of µs, as the generated C carries it),
  :func:`tick_seconds` and :func:`check_tick_s` (a tick a library caller gives in seconds);
* quantising instants to ticks (:func:`quantise_to_ticks`) and the minimum toggle gap in ticks;
* the operator maneuver on that grid: press transition s(t) plus release transition
  −s(t − T0), T0 the hold time. For a unity-magnitude shaper both are 0/1, but their
  difference leaves {0, 1} (reverse motion) for some short holds: :func:`min_safe_hold`;
* the one tick-domain local search (:func:`descend_on_grid`): integer tick counts moved by
  small steps while the objective falls, so the command that runs is the one that was
  optimised (:func:`optimise_on_grid` for the shaper kinds; the band design supplies its
  own objective);
* the quantisation report, in its two layouts: :func:`quantisation_report` (a design's
  ``quantisation``: exact / rounded / grid-optimised worst V per band) and
  :func:`table_quantisation_report` (a rendered table's ``quantization_report.json``:
  rounding error per toggle, V ideal vs quantised on the design basis, the headline).
"""

from __future__ import annotations

import math

import numpy as np

from shapegen.errors import UserError, as_number
from shapegen.shaping.sensitivity import residual_vibration, worst_in_band, worst_per_band

# A band/frequency counts as "suppressed by design" when the ideal shaper leaves V <= this.
SUPPRESSED_V = 0.5


# ----------------------------------------------------------------------------- the tick

def parse_tick_us(value, param: str = "tick_us") -> int:
    """A positive whole number of microseconds (the generated C carries the tick as an integer)."""
    v = as_number(param, value)
    if not math.isfinite(v) or v <= 0 or v != int(v):
        raise UserError(f"{param}: the tick must be a positive whole number of microseconds, "
                        f"got {value!r}", param=param)
    return int(v)


def tick_seconds(tick_us, param: str = "tick_us") -> float:
    """:func:`parse_tick_us`, in seconds."""
    return parse_tick_us(tick_us, param) * 1e-6


def check_tick_s(tick_s, param: str = "tick_us") -> float:
    """A tick given in seconds by a library caller: positive and finite."""
    if not (math.isfinite(tick_s) and tick_s > 0):
        raise UserError(f"{param}: the tick must be positive, got {tick_s!r} s", param=param)
    return tick_s


# ----------------------------------------------------------------------------- quantising

def nearest_ticks(times_s, tick_s: float) -> np.ndarray:
    """Instants rounded to the nearest tick (int64), coincident ones left coincident."""
    return np.rint(np.asarray(times_s, dtype=float) / tick_s).astype(np.int64)


def quantise_to_ticks(times_s, tick_s: float, param: str = "tick_us") -> np.ndarray:
    """Round instants to the nearest tick; two toggles on one tick is a UserError.

    Returns int64 ticks (first at 0).
    """
    t = np.asarray(times_s, dtype=float)
    ticks = nearest_ticks(t, tick_s)
    merged = np.nonzero(np.diff(ticks) <= 0)[0]
    if merged.size:
        i = int(merged[0])
        raise UserError(
            f"{param}: a tick of {tick_s * 1e3:g} ms merges toggles {i} and {i + 1} "
            f"({t[i]:.4f} s and {t[i + 1]:.4f} s both fall on tick {ticks[i + 1]}); use a finer tick "
            f"or a design with a larger minimum interval", param=param)
    return ticks


def ticks_to_cover(duration, tick) -> int:
    """The fewest whole ticks that last at least ``duration`` (both in one unit): a dead time,
    a hold, a minimum interval is never shortened by the grid. A billionth of a tick of slack,
    so a duration of exactly k ticks is k ticks in floating point too."""
    return int(math.ceil(duration / tick - 1e-9))


def min_gap_ticks(min_interval_s: float, tick_s: float) -> int:
    """The fewest whole ticks that keep two toggles at least ``min_interval_s`` apart (≥ 1)."""
    return max(1, ticks_to_cover(min_interval_s, tick_s))


def open_gaps(ticks, min_gap: int) -> np.ndarray:
    """Push toggles later until every gap is at least ``min_gap`` ticks (rounding may have
    closed one below the minimum interval)."""
    ticks = np.array(ticks, dtype=np.int64)
    for i in range(1, ticks.size):
        ticks[i] = max(ticks[i], ticks[i - 1] + min_gap)
    return ticks


# ----------------------------------------------------------------------------- the maneuver

def unsafe_hold_intervals(times) -> np.ndarray:
    """Open intervals (lo, hi) of hold times T0 > 0 for which s(t) − s(t − T0) leaves {0, 1}.

    s is ON on [t_0, t_1), [t_2, t_3), ..., [t_{n−1}, ∞) and OFF on [t_1, t_2), .... Reverse
    motion happens when the release transition is ON while the press transition is OFF: an
    ON interval [a, b) shifted by T0 overlaps an OFF interval [c, d) iff c − b < T0 < d − a.
    """
    t = np.asarray(times, dtype=float)
    on_a, on_b = t[0:-1:2], t[1::2]          # finite ON intervals (the last one is infinite)
    off_c, off_d = t[1:-1:2], t[2::2]
    if off_c.size == 0:
        return np.empty((0, 2))
    lo = off_c[None, :] - on_b[:, None]
    hi = off_d[None, :] - on_a[:, None]
    keep = hi > np.maximum(lo, 0.0)
    return np.column_stack([np.maximum(lo[keep], 0.0), hi[keep]])


def min_safe_hold(times) -> float:
    """The shortest T0 such that every hold ≥ T0 keeps the maneuver command in {0, 1}."""
    iv = unsafe_hold_intervals(times)
    return float(iv[:, 1].max()) if iv.size else 0.0


def min_safe_hold_ticks(ticks) -> int:
    """:func:`min_safe_hold` of a table of whole ticks, as the whole number of ticks it is."""
    return int(round(min_safe_hold(ticks)))


def hold_is_safe(times, hold) -> bool:
    iv = unsafe_hold_intervals(times)
    return not bool(np.any((iv[:, 0] < hold) & (hold < iv[:, 1]))) if iv.size else True


def maneuver_toggles(times, amplitudes, hold):
    """Impulses (times, amplitudes) of the full maneuver: press at 0, release at ``hold``.

    Coincident impulses are merged (they cancel or add); zero impulses are dropped.
    """
    t = np.concatenate([np.asarray(times, float), np.asarray(times, float) + hold])
    a = np.concatenate([np.asarray(amplitudes, float), -np.asarray(amplitudes, float)])
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    keys = np.round(t, 9)
    uniq, inv = np.unique(keys, return_inverse=True)
    summed = np.zeros(uniq.size)
    np.add.at(summed, inv, a)
    nz = np.abs(summed) > 1e-12
    return uniq[nz], summed[nz]


def command_level(times, amplitudes, t_query) -> np.ndarray:
    """The command's level (running sum of impulses) at each query time (right-continuous)."""
    times = np.asarray(times, float)
    csum = np.concatenate([[0.0], np.cumsum(amplitudes)])
    idx = np.searchsorted(times, np.asarray(t_query, float), side="right")
    return csum[idx]


# ----------------------------------------------------------------------------- grid descent

_SINGLE_STEPS = ((1,), (-1,), (2,), (-2,))
_PAIR_STEPS = ((1, 1), (1, -1), (-1, 1), (-1, -1))


def descend_on_grid(ticks, cost, min_gap: int = 1, *, pair_moves: bool = False,
                    first_step_only: bool = False, max_sweeps: int = 40):
    """Discrete descent on integer ticks: move toggles by a few ticks while ``cost`` falls.

    Every toggle but the first (tick 0 stays) is tried at ±1 and ±2 ticks; with
    ``pair_moves`` every pair of toggles is also tried at (±1, ±1). Pair moves matter on a
    coarse grid: a single toggle often cannot move without raising V at some frequency, while
    two moved together can trade phase between them. A move is kept when it lowers the cost
    and keeps every gap ≥ ``min_gap``; ``first_step_only`` goes on to the next toggle after the
    first step kept. Stops after a sweep with no improvement or ``max_sweeps`` sweeps.
    Returns (ticks, cost).
    """
    ticks = np.asarray(ticks, np.int64).copy()
    best = cost(ticks)
    n = ticks.size
    moves = [((i,), _SINGLE_STEPS) for i in range(1, n)]
    if pair_moves:
        moves += [((i, j), _PAIR_STEPS) for i in range(1, n) for j in range(i + 1, n)]
    for _ in range(max_sweeps):
        improved = False
        for toggles, steps in moves:
            for step in steps:
                trial = ticks.copy()
                trial[list(toggles)] += step
                if np.any(np.diff(trial) < min_gap):
                    continue
                c = cost(trial)
                if c < best - 1e-12:
                    ticks, best, improved = trial, c, True
                    if first_step_only:
                        break
        if not improved:
            break
    return ticks, best


def optimise_on_grid(times_s, amplitudes, tick_s: float, bands_hz, damping: float = 0.0,
                     min_interval_s: float = 0.0, max_sweeps: int = 30, points: int = 801):
    """Integer tick counts that minimise the worst V over ``bands_hz``, from the rounded design.

    The objective is the largest V over ``points`` frequencies per band; the search is
    :func:`descend_on_grid` with single moves, one kept step per toggle and sweep, keeping
    the order and the minimum interval. Returns (ticks, worst V).
    """
    a = np.asarray(amplitudes, float)
    min_gap = min_gap_ticks(min_interval_s, tick_s)
    ticks = open_gaps(quantise_to_ticks(times_s, tick_s), min_gap)
    f = np.concatenate([np.linspace(lo, hi, points) for lo, hi in bands_hz])

    def cost(k):
        return float(np.max(residual_vibration(k * tick_s, a, f, damping)))

    return descend_on_grid(ticks, cost, min_gap, first_step_only=True, max_sweeps=max_sweeps)


# ----------------------------------------------------------------------------- the report

def _rounding_error_s(times_s, ticks, tick_s: float) -> np.ndarray:
    return np.asarray(ticks, float) * tick_s - np.asarray(times_s, float)


def quantisation_report(times_s, amplitudes, tick_s: float, bands_hz, damping: float = 0.0,
                        grid_ticks=None) -> dict:
    """A design's ``quantisation``: worst V per band of the exact design, of its rounding to
    the grid and (if given) of a grid-optimised one.

    ``bands_hz``: the frequency bands whose worst V is reported (for a single-frequency shaper,
    pass its insensitive range or a narrow band around the frequency).
    """
    t = np.asarray(times_s, float)
    a = np.asarray(amplitudes, float)
    rounded = quantise_to_ticks(t, tick_s)
    report = {
        "tick_s": tick_s,
        "exact": {"worst_v_per_band": worst_per_band(t, a, bands_hz, damping)},
        "rounded": {"ticks": rounded.tolist(),
                    "max_shift_s": float(np.max(np.abs(_rounding_error_s(t, rounded, tick_s)))),
                    "worst_v_per_band": worst_per_band(rounded * tick_s, a, bands_hz, damping)},
    }
    if grid_ticks is not None:
        g = np.asarray(grid_ticks, np.int64)
        report["grid_optimised"] = {
            "ticks": g.tolist(),
            "worst_v_per_band": worst_per_band(g * tick_s, a, bands_hz, damping)}
    return report


def table_quantisation_report(times_s, ticks, tick_s: float, basis: dict,
                              damping: float = 0.0) -> dict:
    """A toggle table's report (``quantization_report.json``): rounding error per toggle and V
    of the ideal vs the quantised unity-magnitude command on ``basis`` (``{"basis",
    "frequencies_hz", "bands_hz"}``, see :func:`shapegen.firmware.table.design_basis`)."""
    t = np.asarray(times_s, float)
    tq = np.asarray(ticks, float) * tick_s
    a = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    err = _rounding_error_s(t, ticks, tick_s)
    out = {
        "tick_s": tick_s,
        "toggle_error_s": [float(e) for e in err],
        "max_abs_error_s": float(np.max(np.abs(err))),
        "rms_error_s": float(np.sqrt(np.mean(err ** 2))),
        "basis": basis["basis"],
        "frequencies": [],
        "bands": [],
    }
    if basis["frequencies_hz"]:
        f = np.asarray(basis["frequencies_hz"], float)
        v_ideal = residual_vibration(t, a, f, damping)
        v_q = residual_vibration(tq, a, f, damping)
        out["frequencies"] = [{"f_hz": float(fi), "v_ideal": float(vi), "v_quantised": float(vq)}
                              for fi, vi, vq in zip(f, v_ideal, v_q)]
    for lo, hi in basis["bands_hz"]:
        out["bands"].append({"band_hz": [float(lo), float(hi)],
                             "v_max_ideal": worst_in_band(t, a, (lo, hi), damping),
                             "v_max_quantised": worst_in_band(tq, a, (lo, hi), damping)})
    # The headline: the worst V after quantisation where the shaper is meant to suppress
    # (ideal V <= SUPPRESSED_V). A paper band a single-mode shaper does not address is
    # still listed, but it would only report that shaper's design choice, not quantisation.
    pairs = ([(r["v_ideal"], r["v_quantised"]) for r in out["frequencies"]]
             + [(r["v_max_ideal"], r["v_max_quantised"]) for r in out["bands"]])
    kept = [vq for vi, vq in pairs if vi <= SUPPRESSED_V] or [vq for _, vq in pairs]
    out["v_max_quantised"] = float(max(kept)) if kept else None
    out["v_max_ideal"] = float(max((vi for vi, _ in pairs if vi <= SUPPRESSED_V),
                                   default=max((vi for vi, _ in pairs), default=0.0))) if pairs else None
    out["headline_excludes"] = [p for p, (vi, _) in zip(
        [f"{r['f_hz']:g} Hz" for r in out["frequencies"]]
        + [f"{r['band_hz'][0]:g}-{r['band_hz'][1]:g} Hz" for r in out["bands"]], pairs) if vi > SUPPRESSED_V]
    return out
