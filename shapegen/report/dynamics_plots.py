"""PNG figures of the payload dynamics, in the layout of the paper's Figures 4, 7 and 11.

matplotlib with the Agg backend; every file is rendered to memory and written atomically.
"""

from __future__ import annotations

import numpy as np

from shapegen.report.figures import pyplot as _pyplot, save_png, styled


# Fixed subplot margins instead of tight_layout(): the layout pass costs a draw of its own
# (as much as 40 % on top of savefig for these pcolormesh + colorbar figures), and these
# figures' sizes and labels are fixed, so the margins that fit them are too.
FIXED_MARGINS = dict(left=0.06, right=0.97, bottom=0.12, top=0.92, wspace=0.25)
FIXED_MARGINS_2ROWS = dict(left=0.06, right=0.97, bottom=0.07, top=0.95, wspace=0.25, hspace=0.3)
FIXED_MARGINS_SINGLE = dict(left=0.13, right=0.96, bottom=0.12, top=0.92)


def _save(fig, path, option: str) -> None:
    save_png(fig, path, option)


@styled
def plot_validity_map(vmap, path, option: str = "plot") -> None:
    """Figure 4: the small-angle validity region over (ρ, μ)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    ax.pcolormesh(vmap.rho, vmap.mu, vmap.valid.astype(float), cmap="viridis", shading="auto",
                  vmin=0, vmax=1)
    ax.plot(vmap.boundary_rho(), vmap.mu, "w--", lw=1)
    ax.set_xlabel("ρ = ℓ/R")
    ax.set_ylabel("μ = m_s/m")
    ax.set_title(f"small-angle validity (yellow: max|φ|, max|θ| ≤ {vmap.limit_deg:g}°)")
    ax = axes[1]
    worst = np.maximum(vmap.phi_max_deg, vmap.theta_max_deg)
    mesh = ax.pcolormesh(vmap.rho, vmap.mu, worst, cmap="inferno", shading="auto")
    ax.contour(vmap.rho, vmap.mu, worst, levels=[vmap.limit_deg], colors="c")
    fig.colorbar(mesh, ax=ax, label="max(|φ|, |θ|) under the unit impulse [°]")
    ax.set_xlabel("ρ = ℓ/R")
    ax.set_ylabel("μ = m_s/m")
    ax.set_title("peak angle, linear model")
    fig.subplots_adjust(**FIXED_MARGINS)
    _save(fig, path, option)


@styled
def plot_frequency_maps(x, y, f1_hz, f2_hz, path, xlabel: str, ylabel: str,
                        f1_ref_hz=None, f2_ref_hz=None, title: str = "",
                        option: str = "plot") -> None:
    """Figure 7: f₁ and f₂ maps over a 2-D grid; with reference values, their relative errors.

    Arrays are [len(x), len(y)] (x-major, as the sweep rows).
    """
    plt = _pyplot()
    with_err = f1_ref_hz is not None and f2_ref_hz is not None
    fig, axes = plt.subplots(2 if with_err else 1, 2, figsize=(11, 8 if with_err else 4.2),
                             squeeze=False)
    panels = [(axes[0, 0], f1_hz, "f₁ [Hz] (global sway)"), (axes[0, 1], f2_hz, "f₂ [Hz] (ringing)")]
    if with_err:
        panels += [(axes[1, 0], 100 * (np.asarray(f1_ref_hz) / f1_hz - 1), "f₁ relative error [%]"),
                   (axes[1, 1], 100 * (np.asarray(f2_ref_hz) / f2_hz - 1), "f₂ relative error [%]")]
    for ax, z, label in panels:
        mesh = ax.pcolormesh(x, y, np.asarray(z).T, cmap="jet", shading="auto")
        fig.colorbar(mesh, ax=ax, label=label)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(label)
    if title:
        fig.suptitle(title)
    margins = dict(FIXED_MARGINS_2ROWS if with_err else FIXED_MARGINS)
    if title:                                    # room for the suptitle
        margins["top"] = 0.92 if with_err else 0.85
    fig.subplots_adjust(**margins)
    _save(fig, path, option)


@styled
def plot_residual_maps(rows, path, option: str = "plot") -> None:
    """Figure 11: (a) reduction [%] over (ℓ, R); (b) peak-to-peak residual vs ℓ, log scale,
    solid unshaped, dashed shaped, one colour per R."""
    plt = _pyplot()
    lengths = sorted({r["length_m"] for r in rows})
    offsets = sorted({r["offset_m"] for r in rows})
    idx = {(r["length_m"], r["offset_m"]): r for r in rows}
    shaped = all(r["shaped_pp_m"] is not None for r in rows)
    fig, axes = plt.subplots(1, 2 if shaped else 1, figsize=(12 if shaped else 6.5, 4.5),
                             squeeze=False)
    ax_lines = axes[0, -1]
    if shaped:
        red = np.array([[idx[(ell, r)]["reduction_pct"] for r in offsets] for ell in lengths])
        ax = axes[0, 0]
        mesh = ax.pcolormesh(lengths, offsets, red.T, cmap="jet", shading="auto")
        fig.colorbar(mesh, ax=ax, label="residual reduction [%]")
        ax.set_xlabel("hoisting length ℓ [m]")
        ax.set_ylabel("R [m]")
        ax.set_title("(a) reduction by the shaper")
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
    for c, r in zip(colours, offsets):
        ax_lines.semilogy(lengths, [idx[(ell, r)]["unshaped_pp_m"] for ell in lengths], "-o",
                          color=c, label=f"R = {r:g} m")
        if shaped:
            ax_lines.semilogy(lengths, [idx[(ell, r)]["shaped_pp_m"] for ell in lengths], "--s",
                              color=c)
    ax_lines.set_xlabel("hoisting length ℓ [m]")
    ax_lines.set_ylabel("residual peak-to-peak [m]")
    # panel letters only when there are two panels (without SHAPER there is no (a) map)
    ax_lines.set_title("(b) unshaped (solid) vs shaped (dashed)" if shaped
                       else "residual sway of the unshaped maneuver")
    ax_lines.grid(True, which="both", alpha=0.3)
    ax_lines.legend(fontsize=8)
    fig.subplots_adjust(**(FIXED_MARGINS if shaped else FIXED_MARGINS_SINGLE))
    _save(fig, path, option)


@styled
def plot_identification(entries, path, option: str = "plot") -> None:
    """One row per log: the record and the fitted modes (left), the Hann spectrum with each
    identified frequency and its interval (right). ``entries``: [(SwayLog, Identification)]."""
    from shapegen.dynamics.identify import hann_spectrum
    plt = _pyplot()
    n = len(entries)
    fig, axes = plt.subplots(n, 2, figsize=(11, 3.0 * n), squeeze=False,
                             gridspec_kw={"width_ratios": [1.6, 1]}, constrained_layout=True)
    for (log, ident), (ax, bx) in zip(entries, axes):
        ax.plot(log.t_s, log.values, ".", ms=1.5, color="0.55", label="log (valid samples)")
        ax.plot(log.t_s, ident.fitted, lw=0.9, color="tab:blue", label="damped-mode fit")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{log.signal} ({log.unit})")
        ell = f", ℓ = {log.hoisting_length_m:g} m" if log.hoisting_length_m else ""
        ax.set_title(f"{log.file}{ell}", fontsize=9)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
        trend = np.polyval(np.polyfit(log.t_s - log.t_s[0], log.values, 1), log.t_s - log.t_s[0])
        f, mag = hann_spectrum(log.t_s, log.values - trend)
        f_hi = 1.6 * max(m.frequency_hz for m in ident.modes)
        sel = f <= f_hi
        bx.semilogy(f[sel], mag[sel] / mag[sel].max(), color="0.3", lw=0.8)
        for m in ident.modes:
            bx.axvspan(*m.ci_hz, color="tab:orange", alpha=0.5)
            bx.axvline(m.frequency_hz, color="tab:orange", lw=0.8, ls="--")
            bx.annotate(f"{m.frequency_hz:.4f} Hz\nζ = {m.damping_ratio:.2g}\n{m.quality}",
                        (m.frequency_hz, 1.0), fontsize=7, va="top", ha="left",
                        xytext=(3, -2), textcoords="offset points")
        bx.set_xlabel("frequency (Hz)")
        bx.set_ylabel("Hann spectrum (rel.)")
        bx.set_xlim(0, f_hi)
        bx.grid(alpha=0.3)
    _save(fig, path, option)
