"""Step 2: the paper's convolved UM-EI command and shapegen's configured (band-guaranteed) one,
side by side: toggles, duration, shortest interval, worst V per band before and after the tick."""

from __future__ import annotations

import time
from functools import partial

import numpy as np

from shapegen.pipeline.context import Run, StepUnavailable, need, with_inputs
from shapegen.pipeline.results import View, jsonable
from shapegen.report.csvfile import write_csv
from shapegen.report.demo_figures import commands_figure
from shapegen.report.figures import save_png
from shapegen.report.html import Section

V_GRID_POINTS = 4001          # dense frequency grid for "worst V in the band"


def as_pair(shaper) -> tuple[np.ndarray, np.ndarray]:
    """A shaper ``(times_s, amplitudes)`` as float arrays."""
    t, a = shaper[0], shaper[1]
    return np.asarray(t, float), np.asarray(a, float)


def run(run: Run, s: Section, out: View) -> None:
    cfg = run.cfg
    if not run.bands_hz:     # step 1 failed: the configured bands, or the linear envelope's
        from shapegen.settings.config import design_bands_hz
        run.bands_hz = design_bands_hz(cfg)
    worst_in_band = need("shapegen.shaping.sensitivity", "worst_in_band")
    shaper_document, save_shaper, is_um = need("shapegen.shaping.document", "shaper_document", "save_shaper",
                                               "is_unity_magnitude")
    quantise_to_ticks, min_safe_hold, hold_is_safe = need("shapegen.shaping.grid", "quantise_to_ticks",
                                                          "min_safe_hold", "hold_is_safe")
    freqs = cfg["shaper.design_frequencies_hz"]
    vtol, zeta = cfg["shaper.vtol"], cfg["shaper.damping"]

    # The paper's method: one UM-EI per design frequency, convolved (§3, Table 4).
    um_ei = need("shapegen.shaping.shapers", "um_ei")
    convolve = need("shapegen.shaping.convolution", "convolve")
    factors = [um_ei(f, zeta, vtol) for f in freqs]
    paper = as_pair(convolve(*factors))
    run.commands["paper"] = (*paper, f"convolved UM-EI at {', '.join(f'{f:g}' for f in freqs)} Hz")

    # shapegen's configured command (band-guaranteed by default).
    missing = None
    try:
        t0 = time.perf_counter()
        t, a, label, design_report = configured_command(run, paper, convolve)
        design_s = time.perf_counter() - t0
        run.commands["shapegen"] = (np.asarray(t, float), np.asarray(a, float), label)
    except StepUnavailable as exc:
        missing = str(exc)
        s.unavailable("shapegen's configured command", missing)

    out.data.update({"bands_hz": run.bands_hz, "vtol": vtol, "damping": zeta, "tick_s": run.tick_s,
                     "commands": {}})
    for name, (t, a, label) in run.commands.items():
        tq = quantise_to_ticks(t, run.tick_s, param="[controller] tick_us") * run.tick_s
        worst = [worst_in_band(t, a, b, zeta, V_GRID_POINTS) for b in run.bands_hz]
        worst_q = [worst_in_band(tq, a, b, zeta, V_GRID_POINTS) for b in run.bands_hz]
        gaps = np.diff(t)
        doc = shaper_document(t, a, label=label, bands_hz=run.bands_hz,
                              worst_v_per_band=worst, worst_v_per_band_quantized=worst_q)
        p = run.path("shapers", f"{name}.json")
        save_shaper(p, doc)
        write_csv(run.path("shapers", f"{name}.csv"),
                  [{"amplitude": int(round(x)), "time_s": f"{y:.6f}"} for x, y in zip(a, t)])
        run.wrote(p, f"shapers/{name}.csv")
        out["commands"][name] = {
            "label": label, "toggles": int(t.size), "duration_s": float(t[-1] - t[0]),
            "min_interval_s": float(gaps.min()) if gaps.size else None,
            "unity_magnitude": bool(is_um(a)),
            "worst_v_per_band": worst, "worst_v_per_band_quantized": worst_q,
            "meets_vtol": bool(max(worst_q) <= vtol + 1e-9),
            "min_safe_hold_s": float(min_safe_hold(t)),
            "test_hold_is_safe": bool(hold_is_safe(t, cfg.press_hold_s)),
            "file": run.rel(p),
            "times_s": t.tolist(), "amplitudes": a.tolist(),
        }
    if missing:
        out["commands"]["shapegen"] = {"status": "unavailable", "reason": missing}
    else:
        run.results.time("shapegen_design", design_s)
    if not missing and design_report:
        # Wall-clock figures go to timing_s: results.json must not change from run to run.
        out["commands"]["shapegen"]["design_report"] = jsonable(
            {k: v for k, v in design_report.items() if not k.endswith("time_s")
             and (not isinstance(v, (list, np.ndarray)) or len(v) < 200)})
    _report(run, s, out, freqs, vtol, zeta)


def _report(run: Run, s: Section, out: View, freqs, vtol: float, zeta: float) -> None:
    cfg = run.cfg
    s.paragraph(f"Both commands are unity magnitude (the drive is only switched on or off). "
                f"Design bands: " + "; ".join(f"{lo:.4f}–{hi:.4f} Hz" for lo, hi in run.bands_hz)
                + f"; tolerance V ≤ {vtol:g}; minimum interval {cfg['shaper.min_interval_s']:g} s "
                f"for shapegen's design. V is evaluated on a {V_GRID_POINTS}-point grid per band, "
                f"before and after rounding the toggles to the {run.tick_s * 1e3:g} ms tick.")
    rows = []
    for name in run.commands:
        c = out.at("commands", name)
        rows.append([c["label"], c.num("toggles", fmt="d"), c.num("duration_s", fmt=".3f"),
                     c.num("min_interval_s", fmt=".3f")]
                    + [c.num("worst_v_per_band", i, fmt=".4f") for i in range(len(c["worst_v_per_band"]))]
                    + [c.num("worst_v_per_band_quantized", i, fmt=".4f")
                       for i in range(len(c["worst_v_per_band_quantized"]))]
                    + [c["meets_vtol"], c.num("min_safe_hold_s", fmt=".3f")])
    cols = (["command", "toggles", "duration (s)", "min interval (s)"]
            + [f"worst V band {i + 1}" for i in range(len(run.bands_hz))]
            + [f"worst V band {i + 1} @tick" for i in range(len(run.bands_hz))]
            + ["meets Vtol", "min safe hold (s)"])
    s.table(cols, rows, caption="The two commands side by side", table_id="commands")
    for name in run.commands:
        c = out["commands"][name]
        hold = cfg.press_hold_s
        if hold >= c["min_safe_hold_s"]:
            continue
        what = (f"{c['label']}: the test maneuver's joystick hold ({hold:g} s = "
                f"{cfg['maneuver.distance_m']:g} m at {cfg['maneuver.trolley_speed_m_s']:g} m/s) is "
                f"shorter than this command's minimum safe hold ({c['min_safe_hold_s']:.3f} s). ")
        if c["test_hold_is_safe"]:
            what += ("This particular hold happens to keep the superposed command 0/1, so the ideal "
                     "maneuvers of step 3 are exact; the generated firmware, which defers every "
                     "release earlier than the minimum safe hold, runs the press transition to its "
                     "end first (step 5), so the trolley travels further than the configured distance.")
        else:
            what += ("At this hold the release transition would overlap the press transition's OFF "
                     "intervals (reverse motion): step 3 simulates the superposition as commanded, "
                     "the firmware (step 5) defers the release instead.")
        s.note(what)
    from shapegen.settings.config import PAPER_DESIGN_FREQUENCIES_HZ
    if list(freqs) == PAPER_DESIGN_FREQUENCIES_HZ and vtol == 0.05 and zeta == 0.0:
        s.note("The paper's command is recomputed here with its method — exact UM-EI designs at the "
               "design frequencies, convolved — rather than copied from its Table 4, whose instants "
               "come from the tabulated Pao–Singhose fits: the two agree within a few milliseconds "
               "(0.002 periods), but Table 4's closest toggles are 70 ms apart where the exact "
               f"designs give {1e3 * out['commands']['paper']['min_interval_s']:.0f} ms.")
    png = save_png(commands_figure(run.commands, run.bands_hz, vtol, zeta), run.path("fig_commands.png"),
                   "--out")
    run.wrote(png)
    s.figure(png, "Residual vibration V(f) of both commands, design bands shaded, "
             "tolerance dashed; below: the bang–off–bang velocity commands")


def _band_design_inputs(run: Run) -> tuple:
    """design_band_command's arguments for shapegen's command: (positional, keywords)."""
    cfg = run.cfg
    return ((run.bands_hz, cfg["shaper.vtol"], cfg["shaper.min_interval_s"]),
            {"max_impulses": cfg["shaper.max_impulses"] or None, "damping": cfg["shaper.damping"],
             "tick_s": run.tick_s})


def start_design(run: Run) -> None:
    """Step 1 has the bands: shapegen's band design starts in a process of its own while step 1
    draws its figures; step 2 takes it. Only on a first run: a design already in the result
    store is a lookup, and a warm run forks nothing."""
    if run.cfg["shaper.kind"] != "band" or not run.bands_hz:
        return
    try:
        from shapegen.shaping.banddesign import band_command_stored, design_band_command
    except ImportError:
        return
    args, kw = _band_design_inputs(run)
    if not band_command_stored(*args, **kw):
        run.ahead_in_process("band_design", with_inputs, partial(design_band_command, cache=True),
                             args, kw)


def configured_command(run: Run, paper, convolve):
    """The command ``[shaper] kind`` asks for: (times, amps, label, design report)."""
    cfg = run.cfg
    kind, freqs = cfg["shaper.kind"], cfg["shaper.design_frequencies_hz"]
    vtol, zeta = cfg["shaper.vtol"], cfg["shaper.damping"]
    if kind == "band":
        design_band_command = need("shapegen.shaping.banddesign", "design_band_command")
        t, a, rep = run.take_or_call("band_design", partial(design_band_command, cache=True),
                                     *_band_design_inputs(run))
        return t, a, "band-guaranteed (shapegen)", rep
    if kind == "convolved":
        return paper[0], paper[1], "convolved UM-EI (as configured)", {}
    design_shaper = need("shapegen.shaping.shapers", "design_shaper")
    parts = [design_shaper(kind, f, zeta, vtol) for f in freqs]
    t, a = as_pair(convolve(*parts))
    return t, a, f"{kind} at {', '.join(f'{f:g}' for f in freqs)} Hz", {}
