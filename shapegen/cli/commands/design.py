"""``shapegen design``: one shaper per ``--freq`` (convolved), or a band-guaranteed UM command.

    shapegen design --shaper KIND --freq F [--freq F2 ...] [--damping Z] [--vtol V] [--out FILE]
    shapegen design --band LO:HI [--band ...] --vtol V [--min-interval S] [--max-impulses N]
                    [--damping Z] [--out FILE]
    shapegen design --schedule hoist [--segments N|auto] [--max-segments N] [--config FILE]
                    [--vtol V] [--min-interval S] [--tick-us US] [--target T] [--out FILE]
    common: [--tick-us US] [--hold S] [--pareto] [--plot FILE.png] [--json]
"""

from __future__ import annotations

import math

import numpy as np

from shapegen.shaping import shapers
from shapegen.shaping.convolution import convolve, unity_magnitude_report
from shapegen.errors import UserError, as_number
from shapegen.shaping.sensitivity import insensitivity_ranges, residual_vibration, worst_per_band
from shapegen.shaping.document import save_shaper, shaper_document
from shapegen.shaping.grid import hold_is_safe, maneuver_toggles, min_safe_hold
from shapegen.cli.commands._common import (add_force_option, add_standard_options, check_budget,
                                           check_output_files)
from shapegen.cli.parameters import default, keyed_option


def register(subparsers) -> None:
    p = subparsers.add_parser("design", help="design a shaper or a band-guaranteed UM command",
                              description=__doc__.splitlines()[0])
    p.add_argument("--shaper", metavar="KIND", help=f"one of {', '.join(shapers.SHAPERS)}")
    p.add_argument("--freq", action="append", metavar="F",
                   help="design frequency in Hz (repeat: one shaper per frequency, convolved)")
    p.add_argument("--band", action="append", metavar="LO:HI",
                   help="frequency band in Hz the command must cover (repeatable)")
    vtol = default("shaper.vtol")
    p.add_argument("--vtol", default=vtol, metavar="V",
                   help=f"tolerable residual vibration, a fraction (default {vtol} = {float(vtol) * 100:g} %%)")
    keyed_option(p, "--damping", "shaper.damping", "damping ratio ζ in [0, 1)", metavar="Z")
    keyed_option(p, "--min-interval", "shaper.min_interval_s", "band design: no two toggles closer than S seconds",
                 metavar="S")
    p.add_argument("--max-impulses", default=None, metavar="N",
                   help="band design: at most N impulses (odd)")
    p.add_argument("--tick-us", default=None, metavar="US",
                   help="controller tick in µs: design on that grid and report V after quantisation")
    p.add_argument("--hold", default=None, metavar="S",
                   help="check an operator maneuver held S seconds (press + release) for reverse motion")
    p.add_argument("--pareto", action="store_true",
                   help="band design: also tabulate tolerance vs duration vs toggles")
    p.add_argument("--plot", metavar="FILE.png", help="sensitivity curves and velocity profile")
    p.add_argument("--out", metavar="FILE", help="write the shaper (or schedule) document (JSON)")
    g = p.add_argument_group("hoist-length schedule (one command per hoisting-length segment)")
    g.add_argument("--schedule", metavar="hoist", help="design a schedule over the configured envelope")
    g.add_argument("--segments", default=default("schedule.segments"), metavar="N|auto",
                   help="number of ℓ segments (boundaries of equal f1 ratio), or auto (count and "
                        f"boundaries chosen for the shortest worst duration; default {default('schedule.segments')})")
    keyed_option(g, "--max-segments", "schedule.max_segments", "upper bound of --segments auto", metavar="N")
    g.add_argument("--target", default=None, metavar="psoc5lp|s7-200",
                   help="cap the schedule's toggles (all segments + fallback) by this target's table capacity")
    add_force_option(p)
    add_standard_options(p)
    p.set_defaults(func=run)


# ----------------------------------------------------------------------------- parsing

def _number(option, text) -> float:
    v = as_number(option, text)
    if not math.isfinite(v):
        raise UserError(f"{option}: {text!r} is not a finite number")
    return v


def parse_band(text: str) -> tuple[float, float]:
    parts = str(text).split(":")
    if len(parts) != 2:
        raise UserError(f"--band: {text!r} is not LO:HI (e.g. 0.085:0.147)")
    lo, hi = (_number("--band", s) for s in parts)
    if lo <= 0:
        raise UserError(f"--band: {text!r}: frequencies must be positive")
    if hi <= lo:
        raise UserError(f"--band: {text!r} is {'empty' if hi == lo else 'inverted'} (need LO < HI)")
    return lo, hi


def _positive(option, text, allow_zero=False) -> float:
    v = _number(option, text)
    if v < 0 or (v == 0 and not allow_zero):
        raise UserError(f"{option}: must be {'non-negative' if allow_zero else 'positive'}, got {text!r}")
    return v


# ----------------------------------------------------------------------------- modes

def _shaper_mode(args, damping, vtol):
    kind = args.shaper
    if kind not in shapers.SHAPERS:
        raise UserError(f"--shaper: unknown kind {kind!r} (choose from {', '.join(shapers.SHAPERS)})")
    if not args.freq:
        raise UserError("--freq: at least one design frequency is needed with --shaper")
    freqs = [shapers.check_frequency(_number("--freq", f)) for f in args.freq]
    factors = [shapers.design_shaper(kind, f, damping, vtol) for f in freqs]
    check_budget(args, "convolution_impulse_products", math.prod(len(ft) for ft, _ in factors),
                 f"--freq: convolving {len(factors)} {kind} shapers")
    t, a = convolve(*factors) if len(factors) > 1 else factors[0]
    design = {"mode": "shaper", "kind": kind, "freqs_hz": freqs, "damping": damping}
    if kind in shapers.VTOL_KINDS:
        design["vtol"] = vtol
    extra = {"design": design}
    if len(factors) > 1:
        extra["factors"] = [{"kind": kind, "freq_hz": f, "times_s": ft.tolist(),
                             "amplitudes": fa.tolist()} for f, (ft, fa) in zip(freqs, factors)]
    # Figures: V at every design frequency and the insensitive range (V ≤ Vtol) around each.
    extra["v_at_design_freqs"] = [float(residual_vibration(t, a, f, damping)) for f in freqs]
    ranges = insensitivity_ranges(t, a, vtol, 0.2 * min(freqs), 2.5 * max(freqs), damping)
    extra["insensitive_ranges_hz"] = [[lo, hi] for lo, hi in ranges]
    bands = [next(([lo, hi] for lo, hi in ranges if lo <= f <= hi), [0.95 * f, 1.05 * f]) for f in freqs]
    return t, a, extra, bands, [(f"{kind} {f:g} Hz", ft, fa) for f, (ft, fa) in zip(freqs, factors)]


def _band_mode(args, damping, vtol):
    from shapegen.shaping.banddesign import design_band_command, pareto_table
    bands = [parse_band(b) for b in args.band]
    # The search starts from every convolution of per-band seed factors (8 per band).
    check_budget(args, "band_design_seeds", 8.0 ** len(bands), f"--band: {len(bands)} bands")
    min_iv = _positive("--min-interval", args.min_interval, allow_zero=True)
    max_imp = None
    if args.max_impulses is not None:
        v = _number("--max-impulses", args.max_impulses)
        if v != int(v) or v < 1:
            raise UserError(f"--max-impulses: must be a positive whole number, got {args.max_impulses!r}")
        max_imp = int(v)
    tick_s = _tick(args)
    t, a, report = design_band_command(bands, vtol, min_iv, max_impulses=max_imp, damping=damping,
                                       tick_s=tick_s, cache=True)
    extra = {"design": {"mode": "band", "bands_hz": [list(b) for b in bands], "vtol": vtol,
                        "min_interval_s": min_iv, "max_impulses": max_imp, "damping": damping},
             # design_time_s is a timing, not a result: the document stays reproducible
             "band_report": {k: v for k, v in report.items() if k not in ("quantisation", "design_time_s")}}
    if "quantisation" in report:
        extra["quantisation"] = report["quantisation"]
    if args.pareto:
        extra["pareto"] = pareto_table(bands, min_iv, damping=damping)
    curves = []
    ref = report.get("paper_comparison")
    if ref:
        curves.append(("convolved per-band UM-EI (paper recipe)", np.array(ref["times_s"]),
                       np.array(ref["amplitudes"])))
    return t, a, extra, [list(b) for b in bands], curves


def _tick(args):
    if args.tick_us is None:
        return None
    from shapegen.shaping.grid import tick_seconds
    return tick_seconds(args.tick_us)


def _schedule_mode(args, damping, vtol) -> int:
    """``--schedule hoist``: the envelope, payload and maneuver come from --config (or the default
    crane); one band-guaranteed command per ℓ segment plus the full-envelope fallback."""
    import sys

    from shapegen.settings.config import config_from_args
    from shapegen.shaping.schedule import design_schedule
    if args.schedule != "hoist":
        raise UserError(f"--schedule: the one schedule variable is 'hoist' (the hoisting length), "
                        f"got {args.schedule!r}")
    for option, value in (("--band", args.band), ("--shaper", args.shaper), ("--freq", args.freq)):
        cfg_given = getattr(args, "config_data", None) is not None
        if value and not cfg_given:
            raise UserError(f"{option}: a schedule's bands come from the envelope; drop {option}")
    # Their ranges are checked where every option's is (RANGES["segments"], ["max_segments"]).
    seg = str(args.segments)
    if seg != "auto":
        v = _number("--segments", seg)
        if v != int(v):
            raise UserError(f"--segments: a whole number or auto, got {seg!r}")
        seg = int(v)
    v = _number("--max-segments", args.max_segments)
    if v != int(v):
        raise UserError(f"--max-segments: a whole number, got {args.max_segments!r}")
    max_seg = int(v)
    capacity = None
    if args.target is not None:
        from shapegen.firmware.render import check_target, table_capacity
        capacity = table_capacity(check_target(args.target))
    cfg = config_from_args(args)
    min_iv = _positive("--min-interval", args.min_interval, allow_zero=True)

    def progress(msg):
        sys.stderr.write(f"design --schedule: {msg}\n")
        sys.stderr.flush()
    doc = design_schedule(cfg.crane(), cfg["envelope.hoisting_length_m"], cfg["envelope.offset_m"],
                          vtol, min_iv, segments=seg, max_segments=max_seg, max_total_toggles=capacity,
                          max_hoist_speed_m_s=cfg["maneuver.max_hoist_speed_m_s"],
                          maneuver_time_s=cfg["maneuver.distance_m"] / cfg["maneuver.trolley_speed_m_s"],
                          band_margin_pct=cfg["shaper.band_margin_pct"], damping=damping,
                          tick_s=_tick(args), progress=progress, cache=True)
    doc["provenance"] = {"config": str(cfg.path) if cfg.path else "built-in default crane"}
    doc["machine_check"] = _machine_check(cfg, doc, vtol)
    if args.out:
        from shapegen.fileio import write_json_atomic
        write_json_atomic(args.out, doc, "--out")
    if args.json:
        from shapegen.cli import emit_json
        emit_json(doc)
        return 0
    fb = doc["fallback"]
    print(f"hoist schedule over ℓ {doc['envelope']['hoisting_length_m'][0]:g}-"
          f"{doc['envelope']['hoisting_length_m'][1]:g} m, R {doc['envelope']['offset_m'][0]:g}-"
          f"{doc['envelope']['offset_m'][1]:g} m, V ≤ {100 * vtol:g} %, ≥ {min_iv:g} s between toggles")
    print(f"  fallback (full envelope): {fb['toggles']} toggles, {fb['duration_s']:.3f} s")
    for i, s in enumerate(doc["segments"], 1):
        lo, hi = s["hoisting_length_m"]
        print(f"  segment {i}: ℓ {lo:6.2f}-{hi:6.2f} m  {s['toggles']:3d} toggles  {s['duration_s']:.3f} s  "
              "worst V " + " / ".join(f"{100 * w['worst_v']:.2f} %" for w in s["worst_v_per_band"]))
    print(f"  worst {doc['worst_duration_s']:.3f} s, mean over ℓ {doc['mean_duration_s']:.3f} s "
          f"(saving {doc['saving_vs_fallback_pct']['worst']:.1f} % / {doc['saving_vs_fallback_pct']['mean']:.1f} %"
          " vs the fallback)")
    _print_machine_check(doc["machine_check"])
    print("  Pareto (segments, boundaries: worst / mean duration):")
    for r in doc["pareto"]:
        print(f"    {r['segments']:2d}, {r['boundaries'].split(' ')[0]:8s}: {r['worst_duration_s']:.3f} s / "
              f"{r['mean_duration_s']:.3f} s  ℓ " + " ".join(f"{x:.2f}" for x in r["boundaries_m"])
              + ("" if r["fits"] else "  (exceeds the table capacity)"))
    return 0


def _machine_check(cfg, doc: dict, vtol: float) -> dict | None:
    """Each table through the configured machine: the relays' mean delays ([drive]
    relay_operate_ms / relay_release_ms) and the crane's speed drive (the emulator parameters:
    [drive] emulator_params_file, else the built-in ramp and speed loop), at the configured
    trolley speed. The design itself is not changed (it assumes velocity steps); None for the
    lab rig, whose actuator is the DC motor, not a speed drive."""
    import sys

    from emulator.params import speed_drive
    from emulator.schedule_study import machine_check
    from emulator.setup import config_params
    if cfg["rig.kind"] != "crane":
        return None
    drive = speed_drive(config_params(cfg), cfg["maneuver.trolley_speed_m_s"])
    check = machine_check(doc, drive, vtol, cfg["drive.relay_operate_ms"] * 1e-3,
                          cfg["drive.relay_release_ms"] * 1e-3)
    if check["failures"]:
        t = max(check["tables"], key=lambda r: max(r["worst_v_per_band"]))
        band = int(np.argmax(t["worst_v_per_band"])) + 1
        sys.stderr.write(f"design --schedule: warning: {check['failures']} of {len(check['tables'])} tables "
                         f"exceed V {100 * vtol:g} % through the configured machine ({_machine_text(check)}); "
                         f"worst {t['table']}, {100 * max(t['worst_v_per_band']):.2f} % in band {band} "
                         f"(the design assumes velocity steps; machine_check in the document)\n")
    return check


def _machine_text(check: dict) -> str:
    d = check["drive"]
    ramp = "no ramp limit" if d["accel_limit_m_s2"] is None else f"{d['accel_limit_m_s2']:g} m/s² ramp"
    loop = "no speed-loop lag" if d["bandwidth_hz"] is None else f"{d['bandwidth_hz']:g} Hz speed loop"
    return (f"drive {ramp}, {loop} at {d['speed_m_s']:g} m/s; relays {check['relay_operate_ms']:g}/"
            f"{check['relay_release_ms']:g} ms")


def _print_machine_check(check: dict | None) -> None:
    if check is None:
        return
    print(f"  through the configured machine ({_machine_text(check)}): worst V per band")
    for t in check["tables"]:
        print(f"    {t['table']:>10}: " + " / ".join(f"{100 * v:.2f} %" for v in t["worst_v_per_band"])
              + ("" if t["pass"] else f"  > {100 * check['vtol']:g} %"))


def run(args) -> int:
    check_output_files(args, ("out", "plot"))   # before the design: never leave --out when --plot fails
    damping = shapers.check_damping(_number("--damping", args.damping))
    vtol = shapers.check_vtol(_number("--vtol", args.vtol))
    if args.schedule is not None:
        return _schedule_mode(args, damping, vtol)
    hold = _positive("--hold", args.hold) if args.hold is not None else None
    band_mode = bool(args.band)
    if args.band and args.shaper:
        cfg = getattr(args, "config_data", None)
        if cfg is None:
            raise UserError("--band and --shaper: choose one (a band-guaranteed design or a shaper kind)")
        # One of them came from --config, the other was typed: the typed one wins. The config
        # supplies --band only for kind = "band" and --shaper only for the other kinds.
        band_mode = cfg["shaper.kind"] != "band"
    if band_mode:
        t, a, extra, bands, curves = _band_mode(args, damping, vtol)
    elif args.shaper:
        t, a, extra, bands, curves = _shaper_mode(args, damping, vtol)
        tick_s = _tick(args)
        if tick_s is not None:
            from shapegen.shaping.grid import optimise_on_grid, quantisation_report
            ticks, _ = optimise_on_grid(t, a, tick_s, bands, damping)
            extra["quantisation"] = quantisation_report(t, a, tick_s, bands, damping, grid_ticks=ticks)
            extra["exact_times_s"] = t.tolist()
            t = ticks * tick_s   # the command that will run is the one on the grid
    else:
        raise UserError("--shaper KIND --freq F, or --band LO:HI, is required")

    um = unity_magnitude_report(a, n_factors=len(extra.get("factors", ())) or 1)
    extra.update({k: v for k, v in um.items() if k != "unity_magnitude"})
    if bands:
        extra["worst_v_per_band"] = worst_per_band(t, a, bands, damping)
    if um["unity_magnitude"]:
        safe = min_safe_hold(t)
        extra["maneuver"] = {"min_safe_hold_s": safe}
        if hold is not None:
            if not hold_is_safe(t, hold):
                raise UserError(f"--hold: a hold of {hold:g} s makes the press and release transitions "
                                f"overlap into reverse motion; hold at least {safe:.3f} s")
            mt, ma = maneuver_toggles(t, a, hold)
            extra["maneuver"].update({"hold_s": hold, "toggles_s": mt.tolist(),
                                      "amplitudes": ma.tolist()})
    elif hold is not None:
        raise UserError("--hold: the command is not unity magnitude, so it has no ON/OFF maneuver")

    doc = shaper_document(t, a, **extra)
    if args.plot:
        from shapegen.report.shaper_plots import plot_design
        design = extra["design"]
        label = design.get("kind", "band-guaranteed UM")
        all_curves = [(f"{label} (this design)", t, a)] + (curves if len(curves) > 1 or args.band else [])
        plot_design(args.plot, all_curves, bands_hz=bands, vtol=vtol, damping=damping,
                    command=(t, a), title=_title(doc))
    if args.out:
        save_shaper(args.out, doc)
    if args.json:
        from shapegen.cli import emit_json
        emit_json(doc)
    else:
        _print_summary(doc)
    return 0


def _title(doc):
    return (f"{len(doc['impulses'])} impulses, {doc['duration_s']:.3f} s, "
            f"min interval {doc['min_interval_s'] or 0:.3f} s")


def _print_summary(doc) -> None:
    d = doc["design"]
    if d["mode"] == "shaper":
        print(f"{d['kind']} at {', '.join(f'{f:g}' for f in d['freqs_hz'])} Hz, ζ = {d['damping']:g}")
    else:
        print("band-guaranteed UM command for " + ", ".join(f"{lo:g}-{hi:g} Hz" for lo, hi in d["bands_hz"])
              + f" at V ≤ {100 * d['vtol']:g} %")
    print(f"  {len(doc['impulses'])} impulses, duration {doc['duration_s']:.4f} s, "
          f"min interval {doc['min_interval_s'] or 0:.4f} s, unity magnitude: {doc['unity_magnitude']}")
    for imp in doc["impulses"]:
        print(f"    {imp['amplitude']:+.6g} at {imp['time_s']:.4f} s")
    for w in doc.get("worst_v_per_band", []):
        lo, hi = w["band_hz"]
        print(f"  worst V in {lo:g}-{hi:g} Hz: {100 * w['worst_v']:.2f} % at {w['at_hz']:.5f} Hz")
    if "non_unity_note" in doc:
        print("  note: " + doc["non_unity_note"])
    if "maneuver" in doc:
        print(f"  shortest safe hold (press to release): {doc['maneuver']['min_safe_hold_s']:.3f} s")
    ref = doc.get("band_report", {}).get("paper_comparison")
    if ref:
        print(f"  vs {ref['recipe']}: {ref['impulses']} impulses, {ref['duration_s']:.3f} s, "
              f"min interval {ref['min_interval_s']:.3f} s, worst V "
              + " / ".join(f"{100 * w['worst_v']:.1f} %" for w in ref["worst_v_per_band"]))
    if doc.get("pareto"):
        print("  Pareto table (Vtol, impulses, duration, min interval, worst V; * = Pareto-optimal):")
        for r in doc["pareto"]:
            print(f"    {100 * r['vtol']:5.1f} %  {r['impulses']:3d}  {r['duration_s']:8.3f} s  "
                  f"{r['min_interval_s']:.3f} s  {100 * r['worst_v']:5.2f} %  {'*' if r['pareto'] else ''}")
    q = doc.get("quantisation")
    if q:
        print(f"  on a {q['tick_s'] * 1e3:g} ms grid: worst V rounded "
              + ", ".join(f"{100 * w['worst_v']:.2f} %" for w in q["rounded"]["worst_v_per_band"])
              + ("; grid-optimised " + ", ".join(f"{100 * w['worst_v']:.2f} %"
                                                  for w in q["grid_optimised"]["worst_v_per_band"])
                 if "grid_optimised" in q else ""))
        if q.get("meets_spec_on_grid") is False:
            print(f"  WARNING: on this grid the command does not meet V ≤ {100 * d['vtol']:g} % in every "
                  "band; use a finer tick, a looser --vtol or allow more impulses")
