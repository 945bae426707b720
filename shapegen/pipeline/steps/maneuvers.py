"""Step 3: the nonlinear maneuver sweep (16 m at 2 m/s on the crane) for every command →
residual table; then 3b, hoisting during travel, and 3c, the hoist-length schedule."""

from __future__ import annotations

import numpy as np

from shapegen.pipeline.context import Run, StepUnavailable, need
from shapegen.pipeline.results import View
from shapegen.pipeline.steps import hoisting, schedule
from shapegen.report.csvfile import write_csv
from shapegen.report.demo_figures import MANEUVER_STYLES, maneuvers_figure
from shapegen.report.figures import pyplot, save_png
from shapegen.report.html import Section


def run(run: Run, s: Section, out: View) -> None:
    cfg = run.cfg
    if not run.commands:
        raise StepUnavailable("no commands (step 2 did not run)")
    batch, configurations = need("shapegen.dynamics.envelope", "maneuver_residuals_batch", "configurations")
    configs = configurations(cfg.crane(), run.lengths_m, run.offsets_m)
    dist, speed, settle = (cfg["maneuver.distance_m"], cfg["maneuver.trolley_speed_m_s"],
                           cfg["maneuver.settle_s"])
    # One batched integration per command over every configuration (fixedstep.py).
    shapes = [("unshaped", None, None)] + [(n, t.tolist(), a.tolist()) for n, (t, a, _) in run.commands.items()]
    res = [pp for _, t, a in shapes for pp in batch(configs, t, a, dist, speed, settle)]
    n = len(configs)
    rows = []
    for k, c in enumerate(configs):
        row = {"length_m": c.hoisting_length_m, "offset_m": c.offset_m, "unshaped_pp_m": res[k]}
        for j, (name, _, _) in enumerate(shapes[1:], start=1):
            pp = res[j * n + k]
            row[f"{name}_pp_m"] = pp
            row[f"{name}_reduction_pct"] = 100.0 * (1.0 - pp / res[k]) if res[k] > 0 else None
        rows.append(row)
    write_csv(run.path("maneuvers.csv"), rows)
    run.wrote("maneuvers.csv")
    summary = {"unshaped": {"min_pp_m": min(r["unshaped_pp_m"] for r in rows),
                            "max_pp_m": max(r["unshaped_pp_m"] for r in rows)}}
    for name in run.commands:
        red = [r[f"{name}_reduction_pct"] for r in rows if r[f"{name}_reduction_pct"] is not None]
        summary[name] = {"min_pp_m": min(r[f"{name}_pp_m"] for r in rows),
                         "max_pp_m": max(r[f"{name}_pp_m"] for r in rows),
                         "min_reduction_pct": min(red) if red else None,
                         "median_reduction_pct": float(np.median(red)) if red else None}
    out.data.update({"distance_m": dist, "speed_m_s": speed, "settle_s": settle, "rows": rows,
                     "summary": summary})

    s.paragraph(f"Nonlinear multibody model, {dist:g} m at {speed:g} m/s (the joystick held "
                f"{dist / speed:g} s), both the press and the release shaped; the figure is the "
                f"peak-to-peak horizontal sway of the container's centre of mass relative to the "
                f"trolley over the {settle:g} s after the trolley stops.")
    names = list(run.commands)
    table = []
    for i in range(len(rows)):
        r = out.at("rows", i)
        table.append([r.num("length_m", fmt="g"), r.num("offset_m", fmt="g"),
                      r.num("unshaped_pp_m", fmt=".4g")]
                     + [x for nm in names for x in (r.num(f"{nm}_pp_m", fmt=".4g"),
                                                    r.num(f"{nm}_reduction_pct", fmt=".1f"))])
    cols = ["ℓ (m)", "R (m)", "unshaped p-p (m)"] + [x for nm in names for x in
                                                      (f"{nm} p-p (m)", f"{nm} reduction (%)")]
    s.table(cols, table, caption="Residual sway per configuration", table_id="maneuvers")
    sm = out.at("summary")
    srows = [[nm] + [sm.num(nm, k, fmt=f) if k in summary[nm] else "—"
                     for k, f in (("min_pp_m", ".4g"), ("max_pp_m", ".4g"), ("min_reduction_pct", ".1f"),
                                  ("median_reduction_pct", ".1f"))]
             for nm in ["unshaped"] + names]
    s.table(["command", "min p-p (m)", "max p-p (m)", "worst reduction (%)", "median reduction (%)"],
            srows, caption="Summary over the envelope", table_id="maneuver-summary")
    png = save_png(maneuvers_figure(pyplot(), rows, names), run.path("fig_maneuvers.png"), "--out")
    run.wrote(png)
    s.figure(png, "Residual peak-to-peak sway vs hoisting length, one colour per R: "
             "unshaped (solid), " + ", ".join(f"{nm} ({word})" for nm, (_, word) in zip(names, MANEUVER_STYLES[1:])))
    try:
        plot_residual_maps = need("shapegen.report.dynamics_plots", "plot_residual_maps")
        for nm in names:
            p11 = run.path(f"fig_residual_map_{nm}.png")
            plot_residual_maps([{"length_m": r["length_m"], "offset_m": r["offset_m"],
                                 "unshaped_pp_m": r["unshaped_pp_m"], "shaped_pp_m": r[f"{nm}_pp_m"],
                                 "reduction_pct": r[f"{nm}_reduction_pct"]} for r in rows], p11)
            run.wrote(p11)
            s.figure(p11, f"Like the paper's Figure 11, {run.commands[nm][2]}: (a) reduction over (ℓ, R), "
                          f"(b) unshaped vs shaped residual")
    except StepUnavailable as exc:
        s.unavailable("The residual maps", str(exc))
    try:
        hoisting.run(run, out, shapes, dist, speed, settle)
    except StepUnavailable as exc:
        run.report.section("3b. Hoisting during travel").unavailable("The hoisting study", str(exc))
    try:
        schedule.run(run, out, configs, dist, speed, settle)
    except StepUnavailable as exc:
        run.report.section("3c. Scheduled vs fixed").unavailable("The hoist schedule", str(exc))
