"""Step 3c: one command per hoisting-length segment against the one fixed command, recorded at
``/steps/maneuvers/schedule`` (the schedule itself is written to ``schedule.json``)."""

from __future__ import annotations

import numpy as np

from shapegen.fileio import write_json_atomic
from shapegen.pipeline.context import Run, need
from shapegen.pipeline.results import View, jsonable
from shapegen.report.demo_figures import schedule_figure

SCHEDULE_MAX_SEGMENTS = 4     # the full demo's hoist schedule: auto over 1 … 4 segments


def run(run: Run, parent: View, configs, dist: float, speed: float, settle: float) -> None:
    cfg = run.cfg
    design_schedule = need("shapegen.shaping.schedule", "design_schedule")
    batch = need("shapegen.dynamics.envelope", "maneuver_residuals_batch")
    s = run.report.section("3c. Scheduled vs fixed (hoist-length schedule)")
    vtol, min_iv = cfg["shaper.vtol"], cfg["shaper.min_interval_s"]
    # --quick: two segments; the full demo lets auto choose up to SCHEDULE_MAX_SEGMENTS.
    segments, max_seg = (2, 2) if run.quick else ("auto", SCHEDULE_MAX_SEGMENTS)
    sched = design_schedule(cfg.crane(), cfg["envelope.hoisting_length_m"], cfg["envelope.offset_m"],
                            vtol, min_iv, segments=segments, max_segments=max_seg,
                            max_hoist_speed_m_s=cfg["maneuver.max_hoist_speed_m_s"],
                            maneuver_time_s=dist / speed, band_margin_pct=cfg["shaper.band_margin_pct"],
                            tick_s=run.tick_s)   # on the controller's grid, as it will run
    save = run.path("schedule.json")
    write_json_atomic(save, jsonable(sched))
    run.wrote(save)
    segs, fb = sched["segments"], sched["fallback"]

    def cmd(e):
        return ([i["time_s"] for i in e["impulses"]], [i["amplitude"] for i in e["impulses"]])

    def segment_of(length_m):
        return next(k for k, g in enumerate(segs)
                    if g["hoisting_length_m"][0] - 1e-9 <= length_m <= g["hoisting_length_m"][1] + 1e-9)
    fixed = batch(configs, *cmd(fb), dist, speed, settle)
    sched_pp = [0.0] * len(configs)
    for k in range(len(segs)):
        idx = [i for i, c in enumerate(configs) if segment_of(c.hoisting_length_m) == k]
        if idx:
            for i, pp in zip(idx, batch([configs[i] for i in idx], *cmd(segs[k]), dist, speed, settle)):
                sched_pp[i] = pp
    rows = [{"length_m": c.hoisting_length_m, "offset_m": c.offset_m,
             "segment": segment_of(c.hoisting_length_m) + 1, "fixed_pp_m": f, "scheduled_pp_m": p,
             "fixed_duration_s": fb["duration_s"],
             "scheduled_duration_s": segs[segment_of(c.hoisting_length_m)]["duration_s"]}
            for c, f, p in zip(configs, fixed, sched_pp)]
    worse = [r for r in rows if r["scheduled_pp_m"] > r["fixed_pp_m"] + 0.1 * r["fixed_pp_m"]]
    mean_fixed = float(np.mean(fixed))
    mean_sched = float(np.mean(sched_pp))
    res = {"segments": [{"hoisting_length_m": g["hoisting_length_m"], "duration_s": g["duration_s"],
                         "toggles": g["toggles"], "worst_v_per_band": g["worst_v_per_band"]} for g in segs],
           "fallback_duration_s": fb["duration_s"], "worst_duration_s": sched["worst_duration_s"],
           "mean_duration_s": sched["mean_duration_s"], "saving_pct": sched["saving_vs_fallback_pct"],
           "pareto": sched["pareto"], "rows": rows, "mean_fixed_pp_m": mean_fixed,
           "mean_scheduled_pp_m": mean_sched,
           "no_worse_than_fixed_by_10pct": not worse, "better_on_average": mean_sched < mean_fixed}
    out = parent.pending("schedule", res)
    s.paragraph(f"The crane knows its hoisting length (the hoist drive's absolute encoder), and f₁ depends "
                f"mostly on it: one band-guaranteed command per ℓ segment only has to cover that segment's "
                f"bands, at the same V ≤ {100 * vtol:g} % and ≥ {min_iv:g} s between toggles. The "
                f"full-envelope command stays as the fallback for an invalid or stale hoist reading. "
                f"Hoisting while travelling: {cfg['maneuver.max_hoist_speed_m_s']:g} m/s "
                f"(widens each segment by {sched['design']['hoist_widening_m']:.2f} m).")
    s.table(["segment", "ℓ (m)", "toggles", "duration (s)", "worst V low / high band (%)"],
            [[str(i), f"{g['hoisting_length_m'][0]:.2f} – {g['hoisting_length_m'][1]:.2f}",
              out.num("segments", i - 1, "toggles", fmt="d"),
              out.num("segments", i - 1, "duration_s", fmt=".3f"),
              " / ".join(f"{100 * w['worst_v']:.2f}" for w in g["worst_v_per_band"])]
             for i, g in enumerate(segs, 1)]
            + [["fixed", "whole envelope", str(fb["toggles"]),
                out.num("fallback_duration_s", fmt=".3f"),
                " / ".join(f"{100 * w['worst_v']:.2f}" for w in fb["worst_v_per_band"])]],
            caption="Commands of the schedule", table_id="schedule")
    s.paragraph(f"Move-time saving over the envelope: worst case {sched['saving_vs_fallback_pct']['worst']:.1f} %, "
                f"mean over ℓ {sched['saving_vs_fallback_pct']['mean']:.1f} %. Residual sway on the nonlinear "
                f"model (ideal actuator) over the {len(rows)} configurations: mean {mean_sched:.4f} m scheduled "
                f"vs {mean_fixed:.4f} m fixed; "
                + ("no configuration is worse than the fixed command by more than 10 % of its residual."
                   if not worse else f"{len(worse)} configuration(s) worse than fixed by more than 10 %."))
    png = schedule_figure(run.path("fig_schedule.png"), segs, fb, rows)
    run.wrote(png)
    s.figure(png, "Hoist-length schedule: (a) each segment's command duration against the fixed command; "
                  "(b) residual sway of the scheduled and the fixed command at every configuration")
    parent.put("schedule", res)
