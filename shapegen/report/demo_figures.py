"""The demo report's own figures: modes over the envelope, the two commands, the maneuver sweep,
hoisting during travel and the hoist-length schedule. (The paper-layout maps are in
:mod:`shapegen.report.dynamics_plots`, the emulated traces in :mod:`emulator.trace`.)

Each function takes the numbers the step computed and returns the figure (the step writes it
with :func:`shapegen.report.figures.save_png`); none computes physics except V(f) of a command,
which is what the figure is of. Their margins are fixed (:func:`~shapegen.report.figures.fixed_margins`,
in inches: what constrained layout chose for them, plus a little), not a layout engine's.
"""

from __future__ import annotations

import numpy as np

from shapegen.report.figures import fixed_margins, pyplot, styled


@styled
def modes_figure(lin_rows, mb_rows, bands_hz):
    """f1 and f2 against ℓ, one colour per R: lines linear, markers multibody, bands shaded."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    offsets = sorted({r["offset_m"] for r in lin_rows})
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
    for i, (ax, key) in enumerate(zip(axes, ("f1_hz", "f2_hz"))):
        if i < len(bands_hz):
            ax.axhspan(*bands_hz[i], color="tab:orange", alpha=0.15, label="design band")
        for c, r in zip(colors, offsets):
            pts = sorted((x["length_m"], x[key]) for x in lin_rows if x["offset_m"] == r)
            ax.plot(*zip(*pts), color=c, label=f"R = {r:.3g} m")
            if mb_rows:
                pts = sorted((x["length_m"], x[key]) for x in mb_rows if x["offset_m"] == r)
                ax.plot(*zip(*pts), "o", mfc="none", color=c, ms=6)
        ax.set_xlabel("hoisting length ℓ (m)")
        ax.set_ylabel(f"{key[:2]} (Hz)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title("global pendular mode f1")
    axes[1].set_title("spreader–container ringing f2")
    fixed_margins(fig, left=0.7, right=0.06, bottom=0.48, top=0.27, wgap=0.72)
    return fig


@styled
def commands_figure(commands: dict, bands_hz, vtol: float, damping: float):
    """V(f) of every command with the bands and the tolerance; below, the ON/OFF commands.
    ``commands``: name → (times_s, amplitudes, label)."""
    from shapegen.shaping.sensitivity import residual_vibration
    plt = pyplot()
    hi = max(b[1] for b in bands_hz)
    f = np.linspace(0.2 * min(b[0] for b in bands_hz), 1.5 * hi, 3000)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6.2),
                                  gridspec_kw={"height_ratios": [2, 1.2]})
    for lo, up in bands_hz:
        ax.axvspan(lo, up, color="tab:orange", alpha=0.15)
    ax.axhline(100 * vtol, color="k", ls="--", lw=1, label="tolerance")
    for i, (name, (t, a, label)) in enumerate(commands.items()):
        ax.plot(f, 100 * residual_vibration(t, a, f, damping), label=label)
        tt = np.concatenate([[-0.5], t, [t[-1] + 1.0]])
        lvl = np.concatenate([[0.0], np.cumsum(a), [np.sum(a)]])
        ax2.step(tt, lvl * 0.9 + 1.1 * i, where="post", label=label)
    ax.set_ylim(0, 40)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("residual vibration V (%)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax2.set_xlabel("time from the joystick press (s)")
    ax2.set_yticks([])
    ax2.set_ylabel("drive ON/OFF")
    ax2.legend(fontsize=8, loc="lower right")
    fixed_margins(fig, left=0.56, right=0.06, bottom=0.48, top=0.1, hgap=0.52)
    return fig


# Line style of each command in the maneuver figure: unshaped, then the shaped commands in order.
MANEUVER_STYLES = (("-", "solid"), ("--", "dashed"), (":", "dotted"))


@styled
def maneuvers_figure(plt, rows, names):
    """Residual sway (left) and reduction (right) vs ℓ: one colour per R, one line style per
    command. Each panel's legend names both encodings, so either panel reads alone."""
    from matplotlib.lines import Line2D

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    offsets = sorted({r["offset_m"] for r in rows})
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
    shaped_styles = [ls for ls, _ in MANEUVER_STYLES[1:len(names) + 1]]
    for c, R in zip(colors, offsets):
        sel = sorted((r for r in rows if r["offset_m"] == R), key=lambda r: r["length_m"])
        L = [r["length_m"] for r in sel]
        ax.semilogy(L, [r["unshaped_pp_m"] for r in sel], "-o", color=c, ms=3)
        for nm, ls in zip(names, shaped_styles):
            ax.semilogy(L, [max(r[f"{nm}_pp_m"], 1e-6) for r in sel], ls, color=c)
            ax2.plot(L, [r[f"{nm}_reduction_pct"] for r in sel], ls + "o", color=c, ms=3)
    by_colour = [Line2D([], [], color=c, lw=2, label=f"R = {R:.3g} m") for c, R in zip(colors, offsets)]

    def by_style(commands):
        return [Line2D([], [], color="0.35", ls=ls, label=f"{nm} ({word})")
                for nm, (ls, word) in commands]
    styled = list(zip(["unshaped", *names], MANEUVER_STYLES))
    # R inside (where the left panel leaves room, as before), the line styles in one row
    # above each panel.
    for a, commands in ((ax2, styled[1:]), (ax, styled)):
        a.legend(handles=by_style(commands), fontsize=7, ncol=len(commands), loc="lower left",
                 bbox_to_anchor=(0, 1.0), frameon=False)
    styles = ax.get_legend()
    ax.legend(handles=by_colour, fontsize=7, loc="upper left")
    ax.add_artist(styles)            # a second legend replaces the first unless re-added
    styles.set_clip_on(False)        # add_artist clips to the axes; this one sits above them
    ax.set_xlabel("hoisting length ℓ (m)")
    ax.set_ylabel("residual sway p-p (m)")
    ax.grid(alpha=0.3, which="both")
    ax2.set_xlabel("hoisting length ℓ (m)")
    ax2.set_ylabel("reduction (%)")
    ax2.grid(alpha=0.3)
    fixed_margins(fig, left=0.7, right=0.06, bottom=0.48, top=0.29, wgap=0.6)   # top: the style legends
    return fig


@styled
def hoisting_figure(res: dict, first_length_m: float, last_length_m: float, bands_hz):
    """Left: residual per command, hoisting (bars) vs the rope held (markers); right: the
    frozen-length frequencies along the hoist profile over the design bands."""
    plt = pyplot()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    rows = res["rows"]
    names = list(dict.fromkeys(r["command"] for r in rows))
    offsets = sorted({r["offset_m"] for r in rows})
    width = 0.8 / len(offsets)
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
    for j, (R, c) in enumerate(zip(offsets, colors)):
        sel = [next(r for r in rows if r["command"] == n and r["offset_m"] == R) for n in names]
        x = np.arange(len(names)) + (j - (len(offsets) - 1) / 2) * width
        ax.bar(x, [r["hoisting_pp_m"] for r in sel], width, color=c, label=f"R = {R:.3g} m")
        ax.plot(x, [r["constant_start_pp_m"] for r in sel], "k^", ms=4)
        ax.plot(x, [r["constant_end_pp_m"] for r in sel], "kv", ms=4)
    ax.plot([], [], "k^", label=f"ℓ held at {first_length_m:g} m")
    ax.plot([], [], "kv", label=f"ℓ held at {last_length_m:g} m")
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_yscale("log")
    ax.set_ylabel("residual sway p-p (m)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both", axis="y")
    tr = res["frequency_trace"]
    for lo, hi in bands_hz:
        ax2.axhspan(lo, hi, color="0.85")
    ax2.plot(tr["t_s"], tr["f1_hz"], label="f₁")
    if tr["f2_hz"] is not None:
        ax2.plot(tr["t_s"], tr["f2_hz"], label="f₂")
    ax2.set_xlabel("time from the press (s)")
    ax2.set_ylabel("frozen-length frequency (Hz)")
    ax2.legend(fontsize=7)
    ax2.grid(alpha=0.3)
    fixed_margins(fig, left=0.7, right=0.06, bottom=0.48, top=0.06, wgap=0.64)
    return fig


@styled
def schedule_figure(segments, fallback, rows):
    """(a) each segment's command duration against the fixed command; (b) emulated residual sway
    of the scheduled and the fixed controller at every configuration; (c) their ratio on the
    design's actuator and on the configured machine (``machine_*`` keys), with the criterion's
    1.1 and the failing points circled."""
    plt = pyplot()
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(14, 3.8))
    for g in segments:
        ax1.plot(g["hoisting_length_m"], [g["duration_s"]] * 2, "-", lw=3, color="tab:blue")
    ax1.axhline(fallback["duration_s"], color="tab:red", ls="--", label="fixed (full envelope)")
    ax1.set_xlabel("hoisting length ℓ (m)")
    ax1.set_ylabel("command duration (s)")
    ax1.set_title("(a) duration per segment")
    ax1.legend(loc="lower right", fontsize=8)
    L = np.array([r["length_m"] for r in rows])
    ax2.plot(L, [r["fixed_pp_m"] for r in rows], "o", mfc="none", color="tab:red", label="fixed")
    ax2.plot(L, [r["scheduled_pp_m"] for r in rows], "x", color="tab:blue", label="scheduled")
    ax2.set_xlabel("hoisting length ℓ (m)")
    ax2.set_ylabel("residual sway p-p (m)")
    ax2.set_title("(b) residual, every (ℓ, R)")
    ax2.legend(fontsize=8)
    for key, colour, label, dx in (("", "tab:blue", "velocity-step actuator", -0.25),
                                   ("machine_", "tab:orange", "configured machine", 0.25)):
        ratio = np.array([r[f"{key}scheduled_pp_m"] / r[f"{key}fixed_pp_m"] for r in rows])
        ok = np.array([r[f"{key}pass" if key else "pass"] for r in rows], bool)
        ax3.plot(L + dx, ratio, ".", color=colour, label=label)
        ax3.plot(L[~ok] + dx, ratio[~ok], "o", mfc="none", ms=9, color="black")
    ax3.axhline(1.1, color="black", ls="--", lw=1, label="criterion 1.1")
    ax3.set_yscale("log")
    ax3.set_xlabel("hoisting length ℓ (m)")
    ax3.set_ylabel("scheduled / fixed residual")
    ax3.set_title("(c) the criterion per configuration")
    ax3.legend(fontsize=7)
    fixed_margins(fig, left=0.78, right=0.16, bottom=0.6, top=0.37, wgap=1.02)
    return fig
