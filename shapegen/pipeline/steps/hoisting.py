"""Step 3b: the same commands while the hoist moves (the rope model of §2.4, eq. 14), recorded
at ``/steps/maneuvers/hoisting``."""

from __future__ import annotations

from shapegen.pipeline.context import Run, need
from shapegen.pipeline.results import View
from shapegen.report.csvfile import write_csv
from shapegen.report.demo_figures import hoisting_figure
from shapegen.report.figures import save_png


def run(run: Run, parent: View, shapes, dist: float, speed: float, settle: float) -> None:
    cfg = run.cfg
    study, rope_length, load = need("shapegen.dynamics.masoud", "hoisting_study", "RopeLength", "load_hoist_profile")
    s = run.report.section("3b. Hoisting during travel")
    if cfg["maneuver.hoist_profile"]:
        hoist = load(cfg.resolve_path(cfg["maneuver.hoist_profile"]), "[maneuver] hoist_profile")
        source = f"the configured profile {cfg['maneuver.hoist_profile']}"
    else:   # the example: ℓ from the envelope's top to half of it during the press
        top = cfg["envelope.hoisting_length_m"][1]
        end = max(cfg["envelope.hoisting_length_m"][0], 0.5 * top)
        hoist = rope_length([0.0, dist / speed], [top, end])
        source = f"ℓ from {top:g} m to {end:g} m at constant speed while the joystick is held"
    offsets = run.offsets_m[[0, -1]] if run.quick else run.offsets_m
    cranes = [cfg.crane(float(hoist.length_m[0]), float(r)) for r in offsets]
    model = "masoud-articulated"
    res = study(model, cranes, {n: (t, a) for n, t, a in shapes}, hoist, dist, speed, settle)
    out = parent.pending("hoisting", res)
    rows = res["rows"]
    write_csv(run.path("hoisting.csv"), rows)
    run.wrote("hoisting.csv")
    s.paragraph(f"The {model} model (two rope pairs, container hinged below the spreader; rope "
                f"spacings w = {cfg['payload.spreader_rope_spacing_m']:g} m, d = "
                f"{cfg['payload.trolley_rope_spacing_m']:g} m) with {source}. Each command's residual "
                f"sway with the hoist moving, against the rope held at the profile's first and last length.")
    table = []
    for i, r in enumerate(rows):
        c = out.at("rows", i)
        table.append([r["command"], c.num("offset_m", fmt="g"), c.num("constant_start_pp_m", fmt=".4g"),
                      c.num("constant_end_pp_m", fmt=".4g"), c.num("hoisting_pp_m", fmt=".4g")])
    l0, l1 = float(hoist.length_m[0]), float(hoist.length_m[-1])
    s.table(["command", "R (m)", f"ℓ = {l0:g} m p-p (m)", f"ℓ = {l1:g} m p-p (m)", "hoisting p-p (m)"],
            table, caption="Residual sway with and without hoisting during travel", table_id="hoisting")
    tr = res["frequency_trace"]
    inside = [all(any(lo <= f <= hi for lo, hi in run.bands_hz) for f in tr[k])
              for k in ("f1_hz", "f2_hz") if tr[k] is not None]
    worst = {n: (max(r["hoisting_pp_m"] for r in rows if r["command"] == n),
                 max(r["constant_end_pp_m"] for r in rows if r["command"] == n))
             for n in dict.fromkeys(r["command"] for r in rows)}
    res["cost"] = {n: {"hoisting_pp_m": h, "constant_end_pp_m": c, "ratio": h / c if c > 0 else None}
                   for n, (h, c) in worst.items()}
    f2 = tr["f2_hz"] or [float("nan")]
    s.paragraph(f"While the hoist moves, f₁ runs from {min(tr['f1_hz']):.4f} to {max(tr['f1_hz']):.4f} Hz "
                f"and f₂ from {min(f2):.4f} to {max(f2):.4f} Hz; "
                + ("the design bands contain every one of these frozen-length frequencies. "
                   if inside and all(inside) else "the design bands do NOT contain all of them. ")
                + "Worst residual, hoisting vs the rope held at the end length: "
                + "; ".join(f"{n} {h:.3g} m vs {c:.3g} m" for n, (h, c) in worst.items()) + ". "
                "What it means for the bands: a band bounds the residual of a time-invariant payload. "
                "Hoisting during a transition makes the payload time-varying, so the impulses no longer "
                "cancel as designed even with every instantaneous frequency inside the band; the bands "
                "must span the lengths passed through while hoisting, and the guarantee holds only for "
                "transitions made at (nearly) constant length — hoist between the transitions, or "
                "schedule the command over ℓ.")
    png = save_png(hoisting_figure(res, float(hoist.length_m[0]), float(hoist.length_m[-1]), run.bands_hz),
                   run.path("fig_hoisting.png"), "--out")
    run.wrote(png)
    s.figure(png, "Left: residual sway per command, hoisting during the "
             "move (bars) against the rope held at the first and last length (markers). Right: the "
             "frozen-length f₁, f₂ along the hoist profile, with the design bands shaded.")
    parent.put("hoisting", res)
