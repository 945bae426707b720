"""The tick-interrupt timeline: when does the n-th timer ISR actually run?

A hardware timer raises its interrupt at h_k = φ + k·T_true, k ∈ ℤ, where T_true = T/(1 + ε) is
the nominal period T seen through the crystal error ε (ppm; a fast crystal, ε > 0, ticks early)
and φ is the phase of the tick grid against the operator's clock (the press is at t = 0).

The ISR that serves h_k starts later than h_k:

- while interrupts are *masked* (a critical section, the UART handler, flash writes, ...) the
  request waits in the interrupt controller's pending flag and is served when the mask ends;
  the flag holds ONE request, so every further tick inside the same masked stretch is LOST — a
  stretch longer than one period costs ticks, and the core's clock falls behind for good;
- every served request adds the interrupt latency (fixed part plus an exponential tail) and a
  jitter sample (uniform on [0, J] or half-normal with σ = J): an ISR is never early;
- ISRs are serialised: an entry never precedes the previous one.

The core counts ISR invocations, so invocation n (0-based) is the core's tick n and the output it
writes takes effect at the entry time e_n. Everything is vectorised over the ticks (a 36 s
maneuver at 1 ms is ~40 000 ticks: one numpy pass, no Python loop per tick).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shapegen.errors import UserError

JITTER_KINDS = ("uniform", "halfnormal")


@dataclass(frozen=True)
class TimerModel:
    """Disturbance model of a periodic tick interrupt.

    Parameters
    ----------
    period_s : nominal tick period T.
    crystal_ppm : crystal frequency error ε·10⁶ (positive = fast crystal = ticks early).
    jitter_s : J, the ISR entry jitter bound (``uniform``: U[0, J]) or scale (``halfnormal``: σ).
    jitter_kind : ``uniform`` | ``halfnormal``.
    latency_s : fixed interrupt latency (request → the output write inside the ISR).
    latency_tail_s : mean of an exponential extra latency (cache/bus contention); 0 = none.
    mask_interval_s : mean time between masked stretches (a Poisson process); 0 = never masked.
    mask_duration_min_s, mask_duration_max_s : each masked stretch lasts U[min, max].
    phase_s : φ, offset of the tick grid against the press instant, in [0, T).
    """

    period_s: float
    crystal_ppm: float = 0.0
    jitter_s: float = 0.0
    jitter_kind: str = "uniform"
    latency_s: float = 0.0
    latency_tail_s: float = 0.0
    mask_interval_s: float = 0.0
    mask_duration_min_s: float = 0.0
    mask_duration_max_s: float = 0.0
    phase_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise UserError(f"tick_us: the tick period must be positive, got {self.period_s!r} s", param="tick_us")
        if not (math.isfinite(self.crystal_ppm) and abs(self.crystal_ppm) < 1e5):
            raise UserError(f"timer.crystal_ppm: must be a finite number below 1e5 in magnitude, "
                            f"got {self.crystal_ppm!r}")
        for name in ("jitter_s", "latency_s", "latency_tail_s", "mask_interval_s",
                     "mask_duration_min_s", "mask_duration_max_s", "phase_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                param = "jitter_us" if name == "jitter_s" else f"timer.{name}"
                raise UserError(f"{param}: must be a non-negative finite number, got {v!r}", param=param)
        if self.jitter_kind not in JITTER_KINDS:
            raise UserError(f"timer.jitter_kind: must be one of {', '.join(JITTER_KINDS)}, "
                            f"got {self.jitter_kind!r}")
        if self.mask_duration_max_s < self.mask_duration_min_s:
            raise UserError("timer.mask_duration_max_s: must be ≥ mask_duration_min_s")
        if self.phase_s >= self.period_s:
            raise UserError(f"timer.phase_s: must be below the period ({self.period_s:g} s)")

    @property
    def true_period_s(self) -> float:
        """T_true = T / (1 + ε): the period the crystal really produces."""
        return self.period_s / (1.0 + self.crystal_ppm * 1e-6)

    @property
    def is_ideal(self) -> bool:
        return (self.crystal_ppm == 0 and self.jitter_s == 0 and self.latency_s == 0
                and self.latency_tail_s == 0 and self.mask_interval_s == 0)

    def mask_stretches(self, t0_s: float, t1_s: float, rng: np.random.Generator) -> np.ndarray:
        """Masked stretches [start, end) over [t0, t1] as an (M, 2) array, merged and sorted."""
        if self.mask_interval_s == 0 or self.mask_duration_max_s == 0:
            return np.empty((0, 2))
        span = t1_s - t0_s
        # Poisson arrivals: draw a generous number of exponential gaps at once (vectorised).
        n = int(span / self.mask_interval_s * 1.5 + 10 * math.sqrt(span / self.mask_interval_s) + 10)
        starts = t0_s + np.cumsum(rng.exponential(self.mask_interval_s, n))
        starts = starts[starts < t1_s]
        dur = rng.uniform(self.mask_duration_min_s, self.mask_duration_max_s, starts.size)
        ends = starts + dur
        if starts.size == 0:
            return np.empty((0, 2))
        # Merge overlaps: a stretch starting before the running maximum end joins it.
        run_end = np.maximum.accumulate(ends)
        new = np.concatenate([[True], starts[1:] > run_end[:-1]])
        group = np.cumsum(new) - 1
        m_start = starts[new]
        m_end = np.zeros(m_start.size)
        np.maximum.at(m_end, group, ends)
        return np.column_stack([m_start, m_end])

    def schedule(self, first_tick: int, n_ticks: int, rng: np.random.Generator | None = None
                 ) -> "TickSchedule":
        """ISR entry times of the hardware ticks ``first_tick … first_tick + n_ticks − 1``.

        ``first_tick`` may be negative (a pre-roll before the press at t = 0). Returns the entry
        times of the invocations that happen (lost ticks removed) and the bookkeeping.
        """
        rng = np.random.default_rng(0) if rng is None else rng
        k = np.arange(first_tick, first_tick + n_ticks, dtype=np.int64)
        hw = self.phase_s + k * self.true_period_s
        served = hw.copy()
        keep = np.ones(k.size, dtype=bool)
        masks = self.mask_stretches(float(hw[0]) - self.period_s, float(hw[-1]), rng)
        if masks.size:
            j = np.searchsorted(masks[:, 0], hw, side="right") - 1
            masked = (j >= 0) & (hw < masks[np.maximum(j, 0), 1])
            # The first tick in each masked stretch waits in the pending flag; the others are lost.
            first = masked & np.concatenate([[True], j[1:] != j[:-1]])
            keep = ~masked | first
            served[first] = masks[j[first], 1]
        served = served[keep]
        delay = np.full(served.size, self.latency_s)
        if self.latency_tail_s > 0:
            delay += rng.exponential(self.latency_tail_s, served.size)
        if self.jitter_s > 0:
            if self.jitter_kind == "uniform":
                delay += rng.uniform(0.0, self.jitter_s, served.size)
            else:
                delay += np.abs(rng.normal(0.0, self.jitter_s, served.size))
        entry = np.maximum.accumulate(served + delay) if delay.any() else served
        return TickSchedule(entry_s=entry, hardware_tick=k[keep], lost_ticks=int(k.size - keep.sum()),
                            masks_s=masks)


@dataclass(frozen=True)
class TickSchedule:
    """The invocations that really ran: ``entry_s[n]`` is when the core's n-th tick executed.

    ``hardware_tick[n]`` is the timer tick that invocation served (gaps = lost ticks).
    """

    entry_s: np.ndarray
    hardware_tick: np.ndarray
    lost_ticks: int
    masks_s: np.ndarray

    def first_at_or_after(self, times_s) -> np.ndarray:
        """Index of the first invocation whose entry is at or after each time (input sampling).

        An input that changes at t is seen by the first ISR that starts at t or later; a small
        tolerance absorbs the floating-point rounding of k·T so that an event placed exactly on a
        tick is seen by that tick.
        """
        t = np.asarray(times_s, dtype=float)
        return np.searchsorted(self.entry_s, t - 1e-12, side="left")
