"""Traces of one emulation: a VCD file (GTKWave) and a PNG of command, trolley and payload.

VCD scopes: ``controller`` (the generated artifact's outputs run / dir_fwd / dir_rev),
``relay`` (the contacts, bounce included) and ``drive`` (the signed command the load sees, an
integer −1/0/1). Times are microseconds from the press. Both files are written atomically.
"""

from __future__ import annotations

import io

import numpy as np

from shapegen.fileio import write_text_atomic
from shapegen.report.figures import styled

from emulator.run import Emulation

TIMESCALE_US = 1e6


def vcd_text(em: Emulation, comment: str = "") -> str:
    """The VCD document of an emulation."""
    from vcd import VCDWriter
    buf = io.StringIO()
    changes: list[tuple[int, int, object, object]] = []
    with VCDWriter(buf, timescale="1 us", date=None, comment=comment or "shapegen emulate") as w:
        seq = 0
        for scope, traces in (("controller", em.controller_edges),
                              ("relay", {k: (c.times_s, c.levels) for k, c in em.contacts.items()})):
            for name in ("run", "dir_fwd", "dir_rev"):
                if name not in traces:
                    continue
                var = w.register_var(scope, name, "wire", size=1, init=0)
                t, lv = traces[name]
                for ti, li in zip(t, lv):
                    changes.append((int(round(ti * TIMESCALE_US)), seq, var, int(bool(li))))
                    seq += 1
        var = w.register_var("drive", "command", "integer", size=8, init=0)
        for ti, li in zip(em.level_times_s, em.levels):
            changes.append((int(round(ti * TIMESCALE_US)), seq, var, int(li)))
            seq += 1
        changes.sort(key=lambda c: (c[0], c[1]))
        t0 = 0
        for ts, _s, var, value in changes:
            t0 = max(t0, ts)                  # VCD time never runs backwards
            w.change(var, t0, value)
    return buf.getvalue()


def write_vcd(path, em: Emulation, option: str = "vcd") -> None:
    write_text_atomic(path, vcd_text(em), option)


def write_plant_csv(path, em: Emulation, option: str = "trace") -> None:
    """The emulated plant's response as a sway log (seconds from the press, SI units)."""
    r = em.plant_response
    rows = ["time_s,trolley_x_m,trolley_v_m_s,sway_m"]
    rows += [f"{t:.6f},{x:.9g},{v:.9g},{s:.9g}"
             for t, x, v, s in zip(r.t_s, r.trolley_x_m, r.trolley_v_m_s, r.rel_x_m)]
    write_text_atomic(path, "\n".join(rows) + "\n", option)


def _step(times, levels, t_end):
    """Step-plot coordinates of a right-continuous signal starting at 0."""
    t = np.concatenate([[0.0], np.repeat(np.asarray(times, float), 2), [t_end]])
    lv = np.concatenate([[0.0, 0.0], np.repeat(np.asarray(levels, float), 2)])
    return t, lv[:t.size]


def plot_png(path, em: Emulation, title: str = "", option: str = "plot") -> None:
    """Command (controller output and relay/drive level), trolley, and payload sway."""
    from shapegen.report.figures import save_png
    save_png(trace_figure(em, title), path, option)


@styled
def trace_figure(em: Emulation, title: str = ""):
    """The figure of :func:`plot_png` (laid out, not yet drawn)."""
    from shapegen.report.figures import pyplot
    plt = pyplot()
    resp, ideal = em.plant_response, em.ideal_response
    n = 3 if resp is not None else 1
    fig, axes = plt.subplots(n, 1, figsize=(10, 2.6 * n + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    t_end = float(resp.t_s[-1]) if resp is not None else em.t_controller_end_s
    ax = axes[0]
    it, il = _step(em.ideal_times_s, np.cumsum(em.ideal_amplitudes), t_end)
    ax.plot(it, il, color="0.6", lw=3, label="ideal quantised command")
    ct, cl = _step(*em.controller_edges["run"], t_end)
    ax.plot(ct, cl, color="C0", lw=1.2, label="controller run output")
    lt, ll = _step(em.level_times_s, em.levels, t_end)
    ax.plot(lt, 0.5 * ll - 0.7, color="C3", lw=1.0, label="relay → drive command (offset)")
    ax.set_ylabel("command")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or "shapegen emulate")
    if resp is not None:
        ax = axes[1]
        ax.plot(resp.t_s, resp.trolley_v_m_s, color="C0", label="emulated trolley velocity")
        if ideal is not None:
            ax.plot(ideal.t_s, ideal.trolley_v_m_s, color="0.5", ls="--", label="ideal actuator")
        ax.set_ylabel("velocity (m/s)")
        ax2 = ax.twinx()
        ax2.plot(resp.t_s, resp.trolley_x_m, color="C2", lw=0.8)
        ax2.set_ylabel("position (m)", color="C2")
        ax.legend(loc="upper right", fontsize=8)
        ax = axes[2]
        ax.plot(resp.t_s, resp.rel_x_m, color="C0",
                label=f"emulated plant (residual {em.residual_pp_m:.4g} m pp)")
        if ideal is not None:
            ax.plot(ideal.t_s, ideal.rel_x_m, color="0.5", ls="--",
                    label=f"ideal actuator ({em.ideal_residual_pp_m:.4g} m pp)")
        ax.set_ylabel("payload rel. x (m)")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time from the press (s)")
    # Fixed margins (inches, what tight_layout chose for these labels): a layout pass costs a
    # quarter of a second per trace, and the demo and every --plot draw several.
    w, h = fig.get_figwidth(), fig.get_figheight()
    fig.subplots_adjust(left=0.9 / w, right=1.0 - (0.65 if resp is not None else 0.15) / w,
                        bottom=0.6 / h, top=1.0 - 0.37 / h, hspace=0.09)
    return fig
