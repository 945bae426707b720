"""Step 1: the payload's modes over the operating envelope, linear and multibody → the bands
the commands are designed for."""

from __future__ import annotations

import numpy as np

from shapegen.pipeline.context import Run, StepUnavailable, need
from shapegen.pipeline.results import View
from shapegen.report.csvfile import write_csv
from shapegen.report.demo_figures import modes_figure
from shapegen.report.figures import save_png
from shapegen.report.html import Section


def run(run: Run, s: Section, out: View) -> None:
    cfg = run.cfg
    # The hoist schedule (step 3c) depends on the configuration only: on a first run it is
    # designed in a second process from now on.
    from shapegen.pipeline.steps import schedule
    schedule.start(run)
    linear_sweep, multibody_sweep = need("shapegen.dynamics.envelope", "linear_sweep", "multibody_sweep")
    base = cfg.crane()
    lin = linear_sweep(base, run.lengths_m, run.offsets_m)
    lin_rows = lin.rows()
    out["linear"] = {"rows": lin_rows, "bands": lin.bands(), "summary": lin.summary()}
    write_csv(run.path("modes_linear.csv"), lin_rows)
    mb = multibody_sweep(base, run.lengths_m, run.offsets_m, progress=False,
                         cache=True)      # the same envelope again: looked up
    mb_rows = mb.rows()
    out["multibody"] = {"rows": mb_rows, "bands": mb.bands(), "summary": mb.summary()}
    write_csv(run.path("modes_multibody.csv"), mb_rows)

    # The bands the design must cover: the envelope's own (multibody), widened by the
    # configured margin (the default), or the configured ones (e.g. the paper's eqs. 21-22).
    found = out["multibody"]["bands"]
    from shapegen.settings.config import design_bands_hz
    run.bands_hz = design_bands_hz(cfg, found)
    # shapegen's design needs only the bands: on a first run it computes in a second process
    # while this step draws its figures.
    from shapegen.pipeline.steps.commands import start_design
    start_design(run)
    margin = cfg["shaper.band_margin_pct"]
    if cfg["shaper.bands_hz"]:
        source = "configuration [shaper] bands_hz"
    else:
        source = "envelope" + (f" ± {margin:g} %" if margin else "")
        out["design_band_margin_pct"] = margin
    out["design_bands_hz"] = run.bands_hz
    out["design_bands_source"] = source
    covered = [bool(lo <= found[key][0] and found[key][1] <= hi)
               for (lo, hi), key in zip(run.bands_hz, ("f1_hz", "f2_hz"))]
    out["design_bands_cover_envelope"] = covered

    s.paragraph(f"Grid: {len(run.lengths_m)} hoisting lengths × {len(run.offsets_m)} offsets"
                + (" (quick)" if run.quick else "") + ". Linear: the double pendulum linearised "
                "from the Lagrangian (paper Appendix A). Multibody: free decay of the nonlinear "
                "model from a 2° perturbation, spectral peak with sub-bin interpolation.")
    rows = []
    for name in ("linear", "multibody"):
        if not out[name].get("bands"):
            continue
        rows.append([name] + [out.num(name, "bands", m, j, fmt=".5f")
                              for m in ("f1_hz", "f2_hz") for j in (0, 1)])
    rows.append(["design (" + source + ")"]
                + [out.num("design_bands_hz", i, j, fmt=".5f")
                   if i < len(run.bands_hz) else "— (not targeted)" for i in (0, 1) for j in (0, 1)])
    s.table(["model", "f1 min (Hz)", "f1 max (Hz)", "f2 min (Hz)", "f2 max (Hz)"], rows,
            caption="Mode bands over the envelope", table_id="bands")
    if not cfg["shaper.bands_hz"]:
        s.paragraph("Design bands: the multibody bands found over this envelope, each widened by "
                    f"{margin:g} % on both sides ([shaper] band_margin_pct; the default, 2 %, is this "
                    "model's largest disagreement with the paper's Simscape bands): "
                    + "; ".join(f"f{i + 1} {lo:.5f}–{hi:.5f} Hz" for i, (lo, hi) in enumerate(run.bands_hz))
                    + ". shapegen's command is designed for them; the paper's command keeps the "
                    "paper's design frequencies and is evaluated on the same bands.")
    for i, ok in enumerate(covered):
        if not ok:
            s.note(f"The design band of mode {i + 1} does not cover the frequencies found over the "
                   f"envelope: the guarantee of step 2 does not hold everywhere.")
    png = save_png(modes_figure(lin_rows, mb_rows, run.bands_hz), run.path("fig_modes.png"), "--out")
    run.wrote(png)
    s.figure(png, "f1 and f2 over the envelope (lines: linear, markers: multibody); shaded: design bands")
    try:
        plot_frequency_maps = need("shapegen.report.dynamics_plots", "plot_frequency_maps")
        p7 = run.path("fig_frequency_maps.png")
        plot_frequency_maps(mb.lengths_m, mb.offsets_m, mb.f1_hz, mb.f2_hz, p7, "hoisting length ℓ [m]",
                            "R [m]", f1_ref_hz=lin.f1_hz, f2_ref_hz=lin.f2_hz,
                            title="multibody frequencies and the linear model's relative error")
        run.wrote(p7)
        s.figure(p7, "Like the paper's Figure 7: multibody f1, f2 over (ℓ, R) and the linear model's "
                     "relative error against them")
    except StepUnavailable as exc:
        s.unavailable("The frequency maps", str(exc))
    try:
        small_angle_validity = need("shapegen.dynamics.linear", "small_angle_validity")
        plot_validity_map = need("shapegen.report.dynamics_plots", "plot_validity_map")
        n = 40 if run.quick else 120
        vmap = small_angle_validity(np.linspace(2.0, 100.0, n), np.linspace(0.1, 0.6, n // 3),
                                    cfg["payload.container_height_m"], cfg["payload.container_width_m"])
        p4 = run.path("fig_validity_map.png")
        plot_validity_map(vmap, p4)
        run.wrote(p4)
        rho = [cfg["envelope.hoisting_length_m"][0] / cfg["envelope.offset_m"][1],
               cfg["envelope.hoisting_length_m"][1] / cfg["envelope.offset_m"][0]]
        out["envelope_rho"] = rho
        out["envelope_mu"] = base.mu
        s.figure(p4, f"Like the paper's Figure 4: where the small-angle model stays within "
                     f"{vmap.limit_deg:g}° under the unit trolley impulse; this envelope spans "
                     f"ρ = {rho[0]:.3g}…{rho[1]:.3g} at μ = {base.mu:.3g}")
    except StepUnavailable as exc:
        s.unavailable("The small-angle validity map", str(exc))
    run.wrote("modes_linear.csv", *(["modes_multibody.csv"] if mb_rows else []))
