"""Residual vibration of an impulse sequence (Singer–Seering), vectorised over frequency.

For impulses A_i at t_i applied to a mode of natural frequency ω and damping ζ,

    V(ω, ζ) = e^{−ζ ω t_N} · |Σ_i A_i e^{ζ ω t_i} e^{j ω_d t_i}| / Σ_i A_i ,   ω_d = ω √(1−ζ²)

i.e. the amplitude of the vibration left after the last impulse relative to that of a
single unit impulse. For a unity-magnitude sequence Σ A_i = 1, so the denominator is 1.
"""

from __future__ import annotations

import numpy as np


def residual_vibration(times_s, amplitudes, freqs_hz, damping: float = 0.0) -> np.ndarray:
    """V(f, ζ) for every frequency in ``freqs_hz`` (any shape); returns an array of that shape.

    Normalised by |Σ A_i| (the response to an unshaped unit step), so V = 1 is "no shaping".
    """
    t = np.asarray(times_s, dtype=float).ravel()
    a = np.asarray(amplitudes, dtype=float).ravel()
    f = np.asarray(freqs_hz, dtype=float)
    w = 2.0 * np.pi * f.reshape(-1, 1)
    wd = w * np.sqrt(1.0 - damping * damping)
    dt = t - t[-1]  # ≤ 0; factor e^{ζω(t_i − t_N)} is bounded, no overflow for long shapers
    decay = np.exp(damping * w * dt) if damping else 1.0
    phase = wd * t
    c = (a * decay * np.cos(phase)).sum(axis=1)
    s = (a * decay * np.sin(phase)).sum(axis=1)
    norm = abs(a.sum()) or 1.0
    return (np.hypot(c, s) / norm).reshape(f.shape)


def worst_in_band(times_s, amplitudes, band_hz, damping: float = 0.0, points: int = 2001) -> float:
    """Largest V over a dense grid of the band [lo, hi] (inclusive)."""
    lo, hi = band_hz
    f = np.linspace(lo, hi, points)
    return float(np.max(residual_vibration(times_s, amplitudes, f, damping)))
