"""Pictures of a design: sensitivity curves with bands and tolerance (paper Figs 8, 10) and the
command as a bang–off–bang velocity profile (Fig 9). matplotlib, Agg backend, PNG."""

from __future__ import annotations

import numpy as np

from shapegen.report.figures import pyplot, save_png, styled
from shapegen.shaping.sensitivity import residual_vibration


@styled
def plot_design(path, curves, bands_hz=(), vtol=None, damping: float = 0.0, command=None,
                f_max_hz: float | None = None, title: str = "", option: str = "plot") -> None:
    """Write a two-panel PNG.

    curves: [(label, times_s, amplitudes), ...]; the first is the design, drawn bold.
    command: (times_s, amplitudes) drawn as the velocity level (running sum) over time.
    """
    plt = pyplot()
    hi = f_max_hz or 1.3 * max([b[1] for b in bands_hz] or [1.0])
    f = np.linspace(hi / 2000, hi, 4000)
    fig, (ax_v, ax_u) = plt.subplots(2, 1, figsize=(8, 7), gridspec_kw={"height_ratios": [3, 2]})
    for lo, up in bands_hz:
        ax_v.axvspan(lo, up, color="tab:green", alpha=0.15)
    for k, (label, t, a) in enumerate(curves):
        v = 100 * residual_vibration(t, a, f, damping)
        ax_v.plot(f, v, lw=2.0 if k == 0 else 1.0, ls="-" if k == 0 else "--", label=label)
    if vtol is not None:
        ax_v.axhline(100 * vtol, color="tab:red", lw=0.8, label=f"tolerance {100 * vtol:g} %")
    ax_v.set_ylim(0, 120)
    ax_v.set_xlim(0, hi)
    ax_v.set_xlabel("mode frequency f (Hz)")
    ax_v.set_ylabel("residual vibration V (%)")
    ax_v.grid(alpha=0.3)
    ax_v.legend(fontsize=8, loc="upper right")
    if title:
        ax_v.set_title(title)
    if command is not None:
        t, a = (np.asarray(x, float) for x in command)
        level = np.concatenate([[0.0], np.cumsum(a)])
        tt = np.concatenate([[t[0] - 0.05 * max(t[-1], 1.0)], t, [t[-1] + 0.1 * max(t[-1], 1.0)]])
        ax_u.step(tt, np.concatenate([level, [level[-1]]]), where="post", color="k")
        ax_u.set_xlabel("time (s)")
        ax_u.set_ylabel("velocity command (u / U_max)")
        ax_u.set_ylim(min(-0.1, level.min() - 0.1), max(1.1, level.max() + 0.1))
        ax_u.grid(alpha=0.3)
    else:
        ax_u.axis("off")
    fig.tight_layout()
    save_png(fig, path, option)
