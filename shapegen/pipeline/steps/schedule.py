"""Step 3c: one command per hoisting-length segment against the one fixed command, recorded at
``/steps/maneuvers/schedule`` (the schedule itself is written to ``schedule.json``).

The residuals are emulated: the generated schedule firmware (its hoist encoder fed each
configuration's ℓ) and the generated fixed firmware (the schedule's fallback table) drive the
nonlinear crane, judged at one hold neither controller stretches (issue 15's criterion:
scheduled ≤ 1.1 × fixed at every configuration, lower on average) — on the actuator the
commands are designed for (velocity steps) and on the configured machine (relays, drive,
jitter). Then hoisting during the move: what the segment latched at the press costs.
"""

from __future__ import annotations

from dataclasses import replace


from shapegen.fileio import write_json_atomic
from shapegen.pipeline.context import Run, need, with_inputs
from shapegen.pipeline.results import View, jsonable
from shapegen.pipeline.steps.emulation import emulation_setup
from shapegen.report.demo_figures import schedule_figure
from shapegen.report.figures import save_png

SCHEDULE_MAX_SEGMENTS = 4     # the full demo's hoist schedule: auto over 1 … 4 segments
HOIST_SPEEDS_M_S = (0.0, 0.25, 0.5)   # the latched-segment study: pays rope out at these speeds
QUICK_HOIST_SPEEDS_M_S = (0.5,)     # its row carries the rope-held reference too
HOIST_MODEL = "masoud-articulated"


def _design_inputs(run: Run, dist: float, speed: float) -> tuple[tuple, dict]:
    """design_schedule's arguments: (positional, keywords)."""
    cfg = run.cfg
    # --quick: two segments; the full demo lets auto choose up to SCHEDULE_MAX_SEGMENTS.
    segments, max_seg = (2, 2) if run.quick else ("auto", SCHEDULE_MAX_SEGMENTS)
    return ((cfg.crane(), cfg["envelope.hoisting_length_m"], cfg["envelope.offset_m"],
             cfg["shaper.vtol"], cfg["shaper.min_interval_s"]),
            {"segments": segments, "max_segments": max_seg,
             "max_hoist_speed_m_s": cfg["maneuver.max_hoist_speed_m_s"], "maneuver_time_s": dist / speed,
             "band_margin_pct": cfg["shaper.band_margin_pct"],
             "tick_s": run.tick_s,   # on the controller's grid, as it will run
             "cache": True})         # a rerun with the same envelope looks it up


def _stored(args: tuple, kw: dict) -> bool:
    """Whether the schedule's designs are in the result store (its fallback's stands for all:
    design_schedule designs it first, with these arguments)."""
    try:
        from shapegen.shaping.schedule import schedule_stored
        return schedule_stored(*args, **kw)
    except Exception:  # noqa: BLE001 - not known to be stored: designed early, as on a first run
        return False


def start(run: Run) -> None:
    """At the demo's start: the schedule depends on the configuration only, so on a first run
    its design (the demo's longest computation) runs in a process of its own from the start,
    beside steps 1 to 3b; step 3c takes it. A warm run (its designs stored) forks nothing."""
    cfg = run.cfg
    try:
        from shapegen.shaping.schedule import design_schedule
    except ImportError:         # step 3c says so when its turn comes
        return
    args, kw = _design_inputs(run, cfg["maneuver.distance_m"], cfg["maneuver.trolley_speed_m_s"])
    if not _stored(args, kw):
        run.ahead_in_process("schedule_design", with_inputs, design_schedule, args, kw)


def run(run: Run, parent: View, configs, dist: float, speed: float, settle: float) -> None:
    cfg = run.cfg
    design_schedule = need("shapegen.shaping.schedule", "design_schedule")
    render_pair, compare, hoist_latch_cost, constant_speed_hoist, machine_check = need(
        "emulator.schedule_study", "render_pair", "compare", "hoist_latch_cost", "constant_speed_hoist",
        "machine_check")
    SpeedDrive = need("emulator.plants.crane", "SpeedDrive")
    Setup = need("emulator.run", "Setup")
    s = run.report.section("3c. Scheduled vs fixed (hoist-length schedule)")
    vtol, min_iv = cfg["shaper.vtol"], cfg["shaper.min_interval_s"]
    sched = run.take_or_call("schedule_design", design_schedule, *_design_inputs(run, dist, speed))
    save = run.path("schedule.json")
    write_json_atomic(save, jsonable(sched))
    run.wrote(save)
    segs, fb = sched["segments"], sched["fallback"]
    tick_us = int(cfg["controller.tick_us"])

    # the design's actuator (velocity steps, no relay delays) and the configured machine
    model_setup = Setup(plant="crane", drive=SpeedDrive(speed), hold_s=dist / speed, window_s=settle)
    machine_setup = replace(emulation_setup(run), plant="crane", hold_s=dist / speed, window_s=settle)
    with render_pair(sched, tick_us) as pair:
        ideal = compare(pair, configs, model_setup, as_pressed=True)
        machine = compare(pair, configs, machine_setup, as_pressed=False)
        latch = _latch_study(run, pair, hoist_latch_cost, constant_speed_hoist, model_setup, segs, dist / speed)
    rows = []
    for a, b in zip(ideal["rows"], machine["rows"]):
        rows.append({"length_m": a["length_m"], "offset_m": a["offset_m"], "segment": a["segment"],
                     "fixed_pp_m": a["fixed_pp_m"], "scheduled_pp_m": a["scheduled_pp_m"],
                     "ratio": a["scheduled_pp_m"] / a["fixed_pp_m"] if a["fixed_pp_m"] > 0 else None,
                     "pass": a["pass"],
                     "machine_fixed_pp_m": b["fixed_pp_m"], "machine_scheduled_pp_m": b["scheduled_pp_m"],
                     "machine_pass": b["pass"],
                     "pressed_fixed_pp_m": a["pressed_fixed_pp_m"], "pressed_scheduled_pp_m": a["pressed_scheduled_pp_m"],
                     "pressed_pass": a["pressed_pass"],
                     "scheduled_duration_s": segs[a["segment"] - 1]["duration_s"],
                     "fixed_duration_s": fb["duration_s"]})
    crit = {}
    for key, res in (("model", ideal["summary"]), ("machine", machine["summary"]),
                     ("as_pressed", ideal["pressed_summary"])):
        crit[key] = {"failures": res["failures"], "mean_fixed_pp_m": res["mean_fixed_pp_m"],
                     "mean_scheduled_pp_m": res["mean_scheduled_pp_m"],
                     "better_on_average": res["better_on_average"], "passes": res["passes"]}
    # What the configured relays and drive make of every table (the design assumes velocity
    # steps): the same check design --schedule hoist writes into the schedule document.
    check = machine_check(sched, machine_setup.drive, vtol, cfg["drive.relay_operate_ms"] * 1e-3,
                          cfg["drive.relay_release_ms"] * 1e-3)
    res = {"segments": [{"hoisting_length_m": g["hoisting_length_m"], "duration_s": g["duration_s"],
                         "toggles": g["toggles"], "worst_v_per_band": g["worst_v_per_band"],
                         "worst_v_over_fixed_cap_f1": (g.get("fallback_dominance") or {}).get(
                             "per_band", [{}])[0].get("worst_v_over_cap")} for g in segs],
           "machine_check": check,
           "fallback_duration_s": fb["duration_s"], "worst_duration_s": sched["worst_duration_s"],
           "mean_duration_s": sched["mean_duration_s"], "saving_pct": sched["saving_vs_fallback_pct"],
           "pareto": sched["pareto"], "rows": rows, "hold_s": ideal["hold_s"],
           "pressed_hold_s": ideal["pressed_hold_s"], "criterion": crit, "hoisting": latch,
           "dominance": sched["design"].get("fallback_dominance")}
    out = parent.pending("schedule", res)
    _report(run, s, out, sched, res, vtol, min_iv, speed)
    png = save_png(schedule_figure(segs, fb, rows), run.path("fig_schedule.png"), "--out")
    run.wrote(png)
    s.figure(png, "Hoist-length schedule: (a) each segment's command duration against the fixed command; "
                  "(b) emulated residual sway of the scheduled and the fixed controller at every "
                  "configuration (velocity-step actuator); (c) their ratio on both actuators, with the "
                  "criterion's 1.1 (failing points circled)")
    parent.put("schedule", res)


def _latch_study(run: Run, pair, hoist_latch_cost, constant_speed_hoist, model_setup, segs, hold_s) -> dict:
    """Pay rope out at constant speed while the joystick is held, from a length in the first
    segment (so the move ends in another one), and the configured profile if there is one."""
    cfg = run.cfg
    lo, hi = segs[0]["hoisting_length_m"]
    l0 = round(0.5 * (lo + hi), 1)
    setup = replace(model_setup, model=HOIST_MODEL, crane=cfg.crane(l0, cfg["envelope.nominal_offset_m"]))
    rows, memo = [], {}          # memo: the rope-held reference is one run for every speed
    for v in (QUICK_HOIST_SPEEDS_M_S if run.quick else HOIST_SPEEDS_M_S):
        rows.append({"profile": f"{v:g} m/s", "speed_m_s": v,
                     **hoist_latch_cost(pair, setup, constant_speed_hoist(l0, v, hold_s), memo=memo)})
    if cfg["maneuver.hoist_profile"] and not run.quick:
        load = need("shapegen.dynamics.masoud", "load_hoist_profile")
        hoist = load(cfg.resolve_path(cfg["maneuver.hoist_profile"]), "[maneuver] hoist_profile")
        prof = replace(setup, crane=cfg.crane(float(hoist.length_m[0]), cfg["envelope.nominal_offset_m"]))
        rows.append({"profile": cfg["maneuver.hoist_profile"], "speed_m_s": None,
                     **hoist_latch_cost(pair, prof, hoist, memo=memo)})
    return {"model": HOIST_MODEL, "offset_m": cfg["envelope.nominal_offset_m"], "rows": rows}


def _report(run: Run, s, out: View, sched, res, vtol, min_iv, speed) -> None:
    cfg = run.cfg
    segs, fb, rows = sched["segments"], sched["fallback"], res["rows"]
    dom = res["dominance"]
    s.paragraph(f"The crane knows its hoisting length (the hoist drive's absolute encoder), and f₁ depends "
                f"mostly on it: one band-guaranteed command per ℓ segment only has to cover that segment's "
                f"bands, at the same V ≤ {100 * vtol:g} % and ≥ {min_iv:g} s between toggles. The "
                f"full-envelope command stays as the fallback for an invalid or stale hoist reading and is "
                f"the fixed command compared with. "
                + (f"Each segment's command also keeps V ≤ {dom['ratio']:g} × the fixed command's V "
                   f"(+ {100 * dom['floor']:g} %) at every frequency of its f₁ band: without that cap a "
                   f"segment command spends its whole tolerance where the fixed command happens to sit far "
                   f"below it (the fixed command has a zero of V near ℓ = 25 m), and the crane sways more "
                   f"with the shorter command there. " if dom else "")
                + f"Hoisting while travelling: {cfg['maneuver.max_hoist_speed_m_s']:g} m/s "
                f"(widens each segment by {sched['design']['hoist_widening_m']:.2f} m).")
    s.table(["segment", "ℓ (m)", "toggles", "duration (s)", "worst V low / high band (%)",
             "worst V / cap in f₁", "through relays + drive (%)"],
            [[str(i), f"{g['hoisting_length_m'][0]:.2f} – {g['hoisting_length_m'][1]:.2f}",
              out.num("segments", i - 1, "toggles", fmt="d"),
              out.num("segments", i - 1, "duration_s", fmt=".3f"),
              " / ".join(f"{100 * w['worst_v']:.2f}" for w in g["worst_v_per_band"]),
              out.num("segments", i - 1, "worst_v_over_fixed_cap_f1", fmt=".3f"),
              " / ".join(f"{100 * v:.2f}" for v in res["machine_check"]["tables"][i]["worst_v_per_band"])]
             for i, g in enumerate(segs, 1)]
            + [["fixed", "whole envelope", str(fb["toggles"]),
                out.num("fallback_duration_s", fmt=".3f"),
                " / ".join(f"{100 * w['worst_v']:.2f}" for w in fb["worst_v_per_band"]), "—",
                " / ".join(f"{100 * v:.2f}" for v in res["machine_check"]["tables"][0]["worst_v_per_band"])]],
            caption="Commands of the schedule", table_id="schedule")
    s.paragraph(f"Move-time saving over the envelope: worst case {sched['saving_vs_fallback_pct']['worst']:.1f} %, "
                f"mean over ℓ {sched['saving_vs_fallback_pct']['mean']:.1f} % (worst segment "
                f"{sched['worst_duration_s']:.3f} s, mean {sched['mean_duration_s']:.3f} s, fixed "
                f"{fb['duration_s']:.3f} s).")
    c = res["criterion"]

    def verdict(k):
        x = c[k]
        return (f"{len(rows) - x['failures']} of {len(rows)} configurations pass, mean {x['mean_scheduled_pp_m']:.4f} m "
                f"scheduled vs {x['mean_fixed_pp_m']:.4f} m fixed — criterion "
                + ("MET" if x["passes"] else "NOT MET"))
    s.paragraph(f"Emulated residual sway (the generated firmware of both, the nonlinear crane), criterion "
                f"scheduled ≤ 1.1 × fixed at every configuration and lower on average. Both controllers "
                f"are judged at a {res['hold_s']:g} s hold: with the maneuver's {res['pressed_hold_s']:g} s "
                f"press the fixed command's release waits for its end (its minimum safe hold) while the "
                f"scheduled one's does not, so the two would make different moves. Velocity-step "
                f"actuator (the commands' design model): {verdict('model')}. Configured machine (relays, "
                f"drive, jitter): {verdict('machine')} — the drive cannot finish the shortest pulses "
                f"(the table's last column: V as the payload receives it through the relays' mean delays and the "
                f"configured drive, {res['machine_check']['failures']} of {len(res['machine_check']['tables'])} "
                f"tables above {100 * vtol:g} %; the schedule document's machine_check). "
                f"As pressed ({res['pressed_hold_s']:g} s, different "
                f"moves): {verdict('as_pressed')}.")
    table = []
    for i in range(len(rows)):
        r = out.at("rows", i)
        table.append([r.num("length_m", fmt="g"), r.num("offset_m", fmt="g"), r.num("segment", fmt="d"),
                      r.num("fixed_pp_m", fmt=".4f"), r.num("scheduled_pp_m", fmt=".4f"),
                      r.num("ratio", fmt=".2f"), "PASS" if rows[i]["pass"] else "FAIL",
                      r.num("machine_fixed_pp_m", fmt=".4f"), r.num("machine_scheduled_pp_m", fmt=".4f"),
                      "PASS" if rows[i]["machine_pass"] else "FAIL"])
    s.table(["ℓ (m)", "R (m)", "segment", "fixed p-p (m)", "scheduled p-p (m)", "ratio", "criterion",
             "machine: fixed (m)", "machine: scheduled (m)", "machine: criterion"], table,
            caption=f"Emulated residual sway per configuration at a {res['hold_s']:g} s hold", table_id="schedule-criterion")
    lat = res["hoisting"]
    s.paragraph(f"Hoisting during the move ({lat['model']} rope model, R = {lat['offset_m']:g} m, velocity-step "
                f"actuator): the firmware latches the segment at the press and never switches tables "
                f"mid-command, so a move that pays rope out runs the press length's command while ℓ — and "
                f"f₁ — changes. The latched segment against the segment that matches the final length (the "
                f"same firmware fed the final ℓ) and the fixed command, on the same hoisting move.")
    ht = []
    for i, h in enumerate(lat["rows"]):
        r = out.at("hoisting", "rows", i)
        ht.append([h["profile"], f"{h['press_length_m']:g} → {h['final_length_m']:g}",
                   f"{h['latched_segment']} / {h['final_segment']}", r.num("static_latched_pp_m", fmt=".4f"),
                   r.num("latched_pp_m", fmt=".4f"), r.num("final_segment_pp_m", fmt=".4f"),
                   r.num("fixed_pp_m", fmt=".4f")])
    s.table(["hoist", "ℓ (m)", "segment latched / of the final ℓ", "rope held (m)", "latched (m)",
             "final ℓ's segment (m)", "fixed (m)"], ht,
            caption="What the latched segment costs while hoisting", table_id="schedule-hoisting")
