"""``shapegen emulate (SHAPER | --firmware DIR) --target psoc5lp|s7-200 [...]``: run the generated
firmware against models of the timer, PLC, relays, drive and plant (hardware in the loop).

The artifacts are rendered on the fly from SHAPER (into a private temporary directory) or taken
from DIR exactly as they are on disk. One press is held ``--hold`` seconds and released; the
output is the controller's edges, their timing error against the ideal quantised command,
switching-interval violations, relay operations and — with ``--plant lab|crane`` — the residual
sway of the emulated plant next to the ideal actuator's. ``--runs N`` adds a Monte Carlo study
over the disturbance distributions (percentiles). ``--serve`` runs the virtual bench controller.
"""

from __future__ import annotations

import math
import sys

from shapegen.errors import UserError, as_number
from shapegen.cli.commands._common import (add_force_option, add_s7_hoist_options, check_budget,
                                           s7_hoist_from_args,
                                           add_crane_options, add_executor_option, add_standard_options, check_output_files,
                      crane_from_args, hoist_profile_option, positive_float)
from shapegen.cli.parameters import default, from_config, keyed_option

TARGETS = ("psoc5lp", "s7-200")
CPUS = ("host", "cortex-m3")
S7_TIMINGS = ("scan", "interrupt")
PLANTS = ("none", "lab", "crane")


def register(subparsers) -> None:
    p = subparsers.add_parser("emulate", help="run the generated firmware against hardware and plant models",
                              description=__doc__.splitlines()[0])
    p.add_argument("shaper", nargs="?", metavar="SHAPER", help="shaper document (JSON) or CSV amplitude,time_s")
    p.add_argument("--firmware", metavar="DIR", help="a rendered directory, used exactly as it is on disk")
    p.add_argument("--schedule", metavar="SCHEDULE",
                   help="a hoist-length schedule (shapegen.schedule/1), rendered for --target; the "
                        "crane's --length goes to the controller's hoist input (psoc5lp: the "
                        "encoder, 1 mm; s7-200: the analog input at the module's resolution)")
    p.add_argument("--hoist-fault", default="none", metavar="none|stale|invalid|out-of-range",
                   help="scheduled controller: the hoist input delivers (none), stopped "
                        "delivering (stale: psoc5lp no readings, s7-200 a value outside the live "
                        "range), flags its readings invalid (s7-200: the wire-break code 32767), "
                        "or (s7-200) reads a live length outside the envelope (default none)")
    p.add_argument("--target", metavar="|".join(TARGETS), help="controller (default: DIR's, else psoc5lp)")
    p.add_argument("--tick-us", default=None, metavar="US",
                   help=f"timer tick when rendering SHAPER (default {default('controller.tick_us')})")
    keyed_option(p, "--hold", "maneuver.press_hold_s", "joystick hold time", suffix=": distance / speed",
                 metavar="S")
    p.add_argument("--unshaped", action="store_true", help="mode input off: the unshaped (direct) command")
    p.add_argument("--cpu", default="host", metavar="|".join(CPUS),
                   help="psoc5lp: run the generated core built for the host (default) or the linked "
                        "Cortex-M3 image, main.c and all, in an emulated core (processor in the loop)")
    p.add_argument("--cpu-clock-hz", default=None, metavar="HZ",
                   help=f"Cortex-M3 core clock for --cpu cortex-m3 (default {float(default('psoc5lp.cpu_clock_hz')):g}; "
                        "[psoc5lp] cpu_clock_hz)")
    p.add_argument("--dead-time-ms", default=None, metavar="MS",
                   help="direction-change dead time when rendering SHAPER for psoc5lp "
                        f"(default {default('controller.dead_time_ms')})")
    g = p.add_argument_group("disturbances (all zero by default)")
    g.add_argument("--jitter-us", default=None, metavar="J", help="tick ISR entry jitter, U[0, J] (PSoC)")
    g.add_argument("--scan-ms", default=None, metavar="MIN:MAX", help="S7-200 scan time range")
    keyed_option(g, "--s7-timing", "controller.s7_timing", "S7-200 strategy", metavar="|".join(S7_TIMINGS))
    g.add_argument("--relay-operate-ms", default=None, metavar="X", help="relay operate delay")
    g.add_argument("--relay-release-ms", default=None, metavar="Y", help="relay release delay")
    g.add_argument("--min-interval-ms", default=None, metavar="M",
                   help="shortest switching interval the relay/drive reproduces (report violations)")
    g.add_argument("--params", metavar="FILE", help="emulator parameter file (see emulator/default_params.toml)")
    g = p.add_argument_group("plant")
    g.add_argument("--plant", default="none", metavar="|".join(PLANTS), help="none, lab rig or crane (default none)")
    g.add_argument("--length", default=None, metavar="M",
                   help=f"crane hoisting length (default {default('emulator:crane.hoisting_length_m')}); "
                        "with --plant lab the pendulum length")
    g.add_argument("--offset", default=None, metavar="M",
                   help=f"crane offset R (default {default('emulator:crane.offset_m')})")
    g.add_argument("--speed", default=None, metavar="M/S",
                   help=f"crane trolley speed (default {default('emulator:crane.speed_m_s')})")
    g.add_argument("--model", default=default("payload.model"), metavar="MODEL",
                   help="crane payload model: multibody (default) | masoud | masoud-articulated")
    g.add_argument("--hoist-profile", default=None, metavar="CSV",
                   help="crane: hoist during the move (CSV time_s,hoisting_length_m, or FROM:TO metres "
                        "while the joystick is held; rope models only)")
    add_crane_options(p)
    add_s7_hoist_options(p)
    g = p.add_argument_group("Monte Carlo and output")
    g.add_argument("--runs", default="1", metavar="N", help="Monte Carlo runs (default 1)")
    g.add_argument("--seed", default="0", metavar="K", help="random seed (default 0)")
    add_executor_option(g)
    g.add_argument("--vcd", metavar="FILE", help="write a VCD trace (GTKWave)")
    g.add_argument("--plot", metavar="FILE", help="write a PNG of command, trolley and payload")
    g.add_argument("--trace", metavar="FILE",
                   help="write the plant's response as a CSV log (time_s, trolley_x_m, trolley_v_m_s, "
                        "sway_m; what `shapegen identify` reads); needs --plant lab|crane")
    p.add_argument("--serve", action="store_true", help="virtual bench controller on a pseudo-terminal")
    g = p.add_argument_group("virtual bench controller (--serve)")
    g.add_argument("--eeprom", metavar="FILE", help="file behind the controller's EEPROM (default: per tree/shaper)")
    g.add_argument("--baud", default=None, metavar="BIT/S", help="wire rate of the pty (default 115200)")
    add_force_option(p)
    add_standard_options(p)
    p.set_defaults(func=run)


def _choice(option: str, value, choices) -> str:
    if value not in choices:
        raise UserError(f"{option}: must be one of {', '.join(choices)}, got {value!r}")
    return value


def _int(option: str, value, minimum: int) -> int:
    try:
        v = int(str(value))
    except ValueError:
        raise UserError(f"{option}: {value!r} is not an integer") from None
    if v < minimum:
        raise UserError(f"{option}: must be ≥ {minimum}, got {v}")
    return v


def _delay_ms(option: str, value) -> float | None:
    if value is None:
        return None
    v = as_number(option, value)
    if not math.isfinite(v) or v < 0:
        raise UserError(f"{option}: a delay must be a non-negative number of ms, got {value!r}")
    return v


def parse_scan_ms(text: str, option: str = "--scan-ms") -> tuple[float, float]:
    """``MIN:MAX`` (or one number) in ms; 0 < MIN ≤ MAX."""
    parts = str(text).split(":")
    if len(parts) == 1:
        parts = parts * 2
    if len(parts) != 2:
        raise UserError(f"{option}: expected MIN:MAX in ms, got {text!r}")
    try:
        lo, hi = (float(x) for x in parts)
    except ValueError:
        raise UserError(f"{option}: expected MIN:MAX in ms, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo > 0):
        raise UserError(f"{option}: scan times must be positive finite numbers of ms, got {text!r}")
    if lo > hi:
        raise UserError(f"{option}: MIN {lo:g} ms is greater than MAX {hi:g} ms")
    return lo, hi


# Disturbance options that model one target's hardware: (option, dest, target, its no-op value).
TARGET_OPTIONS = (("--jitter-us", "jitter_us", "psoc5lp", None),
                  ("--scan-ms", "scan_ms", "s7-200", None),
                  ("--s7-timing", "s7_timing", "s7-200", "interrupt"))


def check_target_options(args, target: str) -> None:
    """A disturbance of the other target would be silently ignored: the user would believe
    they had tested, e.g., scan-time effects on the PSoC. Refuse it, naming the option."""
    if getattr(args, "cpu", "host") == "cortex-m3" and target != "psoc5lp":
        raise UserError(f"--cpu: cortex-m3 runs the PSoC 5LP image; --target {target} has no "
                        f"Cortex-M3 (use --cpu host or leave it out)")
    for option, dest, applies_to, noop in TARGET_OPTIONS:
        value = getattr(args, dest, None)
        if target != applies_to and value is not None and value != noop \
                and not from_config(args, option):
            raise UserError(f"{option}: applies to --target {applies_to} only")


def build(args):
    """Validate every option and resolve it: the target, Monte Carlo and CPU choices, the emulator
    parameters and the :class:`~emulator.setup.EmulationSettings` the Setup is built from once the
    controller's tick is known. Raises UserError."""
    from emulator import params as P
    from emulator.setup import EmulationSettings

    prm = P.load_params(args.params)
    target = _choice("--target", args.target, TARGETS) if args.target else None
    _choice("--s7-timing", args.s7_timing, S7_TIMINGS)
    plant = _choice("--plant", args.plant, PLANTS)
    hold_s = positive_float("--hold", args.hold)
    operate = _delay_ms("--relay-operate-ms", args.relay_operate_ms)
    release = _delay_ms("--relay-release-ms", args.relay_release_ms)
    min_iv = _delay_ms("--min-interval-ms", args.min_interval_ms)
    jitter_us = None if args.jitter_us is None else positive_float("--jitter-us", args.jitter_us, allow_zero=True)
    scan = parse_scan_ms(args.scan_ms) if args.scan_ms is not None else P.scan_range_ms(prm)
    if args.scan_ms is None:
        scan = parse_scan_ms(f"{scan[0]}:{scan[1]}", "[s7] scan_ms")
    cpu = _choice("--cpu", args.cpu, CPUS)
    cpu_clock_hz = float(default("psoc5lp.cpu_clock_hz")) if args.cpu_clock_hz is None else positive_float("--cpu-clock-hz", args.cpu_clock_hz)
    if not 1e6 <= cpu_clock_hz <= 1e9:
        raise UserError(f"--cpu-clock-hz: must be between 1e6 and 1e9 Hz, got {args.cpu_clock_hz}")
    runs = _int("--runs", args.runs, 1)
    check_budget(args, "monte_carlo_runs_lab" if plant == "lab" else "monte_carlo_runs", runs,
                 f"--runs (plant {plant})")
    from shapegen.executors import parse_executor
    parse_executor(args.executor, "--executor")
    seed = _int("--seed", args.seed, 0)
    c = prm["crane"]
    length = positive_float("--length", args.length) if args.length is not None else float(c["hoisting_length_m"])
    offset = positive_float("--offset", args.offset) if args.offset is not None else float(c["offset_m"])
    speed = positive_float("--speed", args.speed) if args.speed is not None else float(c["speed_m_s"])
    from shapegen.dynamics.masoud import check_geometry, check_model
    model = check_model(args.model, "--model")
    hoist = hoist_profile_option(args, model, lambda: hold_s)
    if hoist is not None and args.length is None:
        length = float(hoist.length_m[0])
    crane = crane_from_args(args, length, offset)
    if model != "multibody":
        check_geometry(crane, [length] if hoist is None else hoist.length_m)
    lab = {"pendulum_length_m": length} if plant == "lab" and args.length is not None else {}
    settings = EmulationSettings(
        hold_s=hold_s, crane=crane, shaped=not args.unshaped, plant=plant, model=model, hoist=hoist,
        s7_strategy=args.s7_timing, jitter_us=jitter_us, scan_ms=scan,
        relay_operate_ms=operate, relay_release_ms=release, min_interval_ms=min_iv, speed_m_s=speed,
        lab=lab)
    return dict(target=target, runs=runs, seed=seed, params=prm, settings=settings, cpu=cpu,
                cpu_clock_hz=cpu_clock_hz)


def run(args) -> int:
    if args.serve:
        from emulator.virtual_bench.serve import serve
        from emulator.setup import bench_models
        cfg = build(args)
        return serve(args, plant_models=bench_models(cfg["params"], cfg["settings"]))
    from shapegen.cli import emit_json
    from shapegen.shaping.document import load_shaper
    from emulator.setup import build_setup
    from emulator.targets.psoc5lp import PsocTarget, RenderedShaper
    from emulator.targets.s7200 import S7Target

    cfg = build(args)
    check_output_files(args, ("vcd", "plot", "trace"))   # before the run: never leave --vcd when --plot fails
    if args.trace and args.plant == "none":
        raise UserError("--trace: needs a plant (--plant lab or --plant crane) to record")
    given = [x for x in (args.shaper, args.firmware, args.schedule) if x is not None]
    if len(given) != 1:
        raise UserError("SHAPER: give exactly one of a shaper file, --firmware DIR or --schedule SCHEDULE")
    rendered = rendered_fixed = schedule_study = None
    try:
        if args.firmware is not None:
            from shapegen.firmware.render import load_manifest
            manifest = load_manifest(args.firmware, "--firmware")
            target = cfg["target"] or manifest.get("target")
            if target != manifest.get("target"):
                raise UserError(f"--target: {args.firmware} was rendered for {manifest.get('target')!r}, "
                                f"not {target!r}")
            if args.tick_us is not None and int(float(args.tick_us)) != int(manifest.get("tick_us", 0)):
                raise UserError(f"--tick-us: {args.firmware} was rendered for {manifest.get('tick_us')} us")
            check_target_options(args, target)
            _check_ticks(args, cfg, int(manifest["tick_us"]))
            directory = args.firmware
        elif args.schedule is not None:
            from shapegen.firmware.schedule import peek_schedule
            from shapegen.shaping.grid import parse_tick_us
            from emulator.targets.psoc5lp import RenderedSchedule
            target = cfg["target"] or "psoc5lp"
            check_target_options(args, target)
            if cfg["cpu"] != "host":
                raise UserError("--cpu: the hoist-encoder input is emulated on the host build "
                                "(--cpu host) only")
            if cfg["runs"] > 1 and args.hoist_profile:
                raise UserError("--hoist-profile: the Monte Carlo over a schedule draws the hoisting "
                                "length per run (constant during the move); drop --hoist-profile or use --runs 1")
            doc = peek_schedule(args.schedule, "--schedule")
            if doc is None:
                raise UserError(f"--schedule: {args.schedule} is not a shapegen.schedule/1 document")
            tick_us = parse_tick_us(args.tick_us if args.tick_us is not None else default("controller.tick_us"))
            _check_ticks(args, cfg, tick_us)
            opts = None
            if args.dead_time_ms is not None:
                from shapegen.firmware.psoc5lp import PsocOptions
                opts = PsocOptions(dead_time_ms=positive_float("--dead-time-ms", args.dead_time_ms,
                                                               allow_zero=True))
            if target == "s7-200":
                from emulator.targets.s7200 import RenderedS7Schedule
                rendered = RenderedS7Schedule(doc, tick_us, opts, s7_hoist_from_args(args),
                                              where=f"--schedule {args.schedule}",
                                              source=str(args.schedule))
            else:
                rendered = RenderedSchedule(doc, tick_us, opts, where=f"--schedule {args.schedule}",
                                            source=str(args.schedule))
            directory = rendered.directory
            if cfg["runs"] > 1 or args.hoist_profile:
                # the fixed full-envelope command alone (the schedule's fallback table), for
                # the scheduled-vs-fixed comparisons (over the envelope; while hoisting), on the
                # same target so that both make their moves through the same controller timing
                fb = doc["fallback"]
                rendered_fixed = RenderedShaper([i["time_s"] for i in fb["impulses"]],
                                                [i["amplitude"] for i in fb["impulses"]],
                                                {"bands_hz": fb["bands_hz"]}, target, tick_us,
                                                opts if target == "psoc5lp" else None,
                                                where=f"--schedule {args.schedule}: fallback",
                                                source=str(args.schedule))
                schedule_study = {"doc": doc, "fixed_dir": rendered_fixed.directory}
        else:
            from shapegen.shaping.grid import parse_tick_us
            target = cfg["target"] or "psoc5lp"
            check_target_options(args, target)
            tick_us = parse_tick_us(args.tick_us if args.tick_us is not None else default("controller.tick_us"))
            _check_ticks(args, cfg, tick_us)
            times, amps, meta = load_shaper(args.shaper)
            opts = None
            if target == "psoc5lp" and args.dead_time_ms is not None:
                from shapegen.firmware.psoc5lp import PsocOptions
                opts = PsocOptions(dead_time_ms=positive_float("--dead-time-ms", args.dead_time_ms,
                                                               allow_zero=True))
            rendered = RenderedShaper(times, amps, meta, target, tick_us, opts,
                                      where=f"SHAPER {args.shaper}", source=str(args.shaper))
            directory = rendered.directory
        if cfg["cpu"] == "cortex-m3":
            from emulator.targets.cortexm3 import Cm3Target
            controller = Cm3Target(directory, cpu_clock_hz=cfg["cpu_clock_hz"])
        else:
            controller = PsocTarget(directory) if target == "psoc5lp" else S7Target(directory)
        if target == "s7-200":
            controller.check(args.s7_timing)
        if getattr(controller, "schedule", None) is not None and cfg["cpu"] == "host":
            if cfg["runs"] > 1 and schedule_study is None:
                raise UserError("--runs: the Monte Carlo over a schedule needs the schedule document "
                                "(--schedule FILE), not a rendered tree")
            if target == "s7-200":
                controller.set_hoist(cfg["settings"].crane.hoisting_length_m, args.hoist_fault,
                                     changes=_hoist_changes(cfg["settings"].hoist))
            else:
                controller.set_hoist(cfg["settings"].crane.hoisting_length_m, args.hoist_fault)
        elif args.hoist_fault != "none":
            raise UserError("--hoist-fault: needs a hoist-length-scheduled controller (--schedule, "
                            "or --firmware of a rendered schedule)")
        setup = build_setup(cfg["params"], cfg["settings"], controller.tick_s)
        result, em = _emulate(controller, setup, cfg, directory, target, args, schedule_study)
    finally:
        for r in (rendered, rendered_fixed):
            if r is not None:
                r.cleanup()
    if args.json:
        emit_json(result)
    else:
        _print_human(result, target, setup)
    return 0


def _hoist_changes(hoist, period_s: float = 0.1) -> list:
    """A hoist profile as the analog input sees it: (time from the press, length) every
    ``period_s`` until its last knot (the press latched the length at t = 0)."""
    if hoist is None:
        return []
    import numpy as np
    t = np.arange(period_s, float(hoist.t_s[-1]) + period_s, period_s)
    return [(float(x), float(v)) for x, v in zip(t, np.interp(t, hoist.t_s, hoist.length_m))]


def _check_ticks(args, cfg, tick_us: int) -> None:
    """The ticks one run steps through (press, hold, release, observation), before any build."""
    window_s = float(cfg["params"]["residual"]["window_s"])
    check_budget(args, "emulated_ticks", (cfg["settings"].hold_s + window_s) / (tick_us * 1e-6),
                 "--hold / --tick-us")


def _emulate(controller, setup, cfg, directory, target, args, schedule_study=None):
    from emulator.montecarlo import ControllerSpec, run_monte_carlo
    from emulator.run import emulate
    from emulator import trace

    em = emulate(controller, setup, seed=cfg["seed"], keep_response=bool(args.plot or args.trace))
    result = {"target": target, **em.summary()}
    if schedule_study is not None and setup.hoist is not None:
        from emulator.schedule_study import Controllers, hoist_latch_cost
        fixed = ControllerSpec(target, str(schedule_study["fixed_dir"])).load()
        result["hoist_latch"] = hoist_latch_cost(Controllers(controller, fixed), setup, setup.hoist)
    if cfg["runs"] > 1 and schedule_study is not None:
        from shapegen.executors import open_executor
        from shapegen.progress import Counter
        from emulator.montecarlo import Envelope
        from emulator.schedule_study import envelope_monte_carlo
        env = schedule_study["doc"]["envelope"]
        envelope = Envelope(tuple(env["hoisting_length_m"]), tuple(env["offset_m"]), args.hoist_fault)
        progress = Counter("emulate: Monte Carlo over the envelope (scheduled, fixed)", 2 * cfg["runs"]).update
        with open_executor(args.executor, "--executor") as ex:
            result["schedule_monte_carlo"] = envelope_monte_carlo(
                directory, schedule_study["fixed_dir"], setup, cfg["runs"], envelope, cfg["seed"],
                executor=ex, progress=lambda done, _total: progress(done), target=target)
    elif cfg["runs"] > 1:
        from shapegen.progress import Counter
        progress = Counter("emulate: Monte Carlo", cfg["runs"]).update
        spec = ControllerSpec(target, str(directory), getattr(controller, "cpu", "host"),
                              getattr(controller, "clock_hz", 64e6))
        from shapegen.executors import open_executor
        with open_executor(args.executor, "--executor") as ex:
            mc = run_monte_carlo(spec, setup, cfg["runs"], cfg["seed"], executor=ex,
                                 progress=lambda done, _total: progress(done))
        result["monte_carlo"] = mc.summary()
    if args.vcd:
        trace.write_vcd(args.vcd, em)
    if args.plot:
        trace.plot_png(args.plot, em, title=f"shapegen emulate: {target}, plant {setup.plant}")
    if args.trace:
        trace.write_plant_csv(args.trace, em)
    return result, em


def _print_human(r: dict, target: str, setup) -> None:
    out = sys.stdout.write
    out(f"target {target}: {len(r['edges'])} run-output edges, timing error max "
        f"{r['timing_error_s']['max'] * 1e3:.3f} ms, rms {r['timing_error_s']['rms'] * 1e3:.3f} ms\n")
    if r.get("edge_count_mismatch"):
        out("  THE RUN OUTPUT DOES NOT SWITCH AS THE IDEAL COMMAND DOES (edge count or order "
            "differs); timing errors pair the nearest edges\n")
    if r["lost_ticks"]:
        out(f"  lost ticks (masked interrupts): {r['lost_ticks']}\n")
    v = r["interval_violations"]
    out(f"  switching-interval violations: {len(v)}\n")
    for x in v:
        out(f"    at {x['time_s']:.3f} s: {x['interval_s'] * 1e3:.1f} ms < {x['limit_s'] * 1e3:.1f} ms\n")
    out(f"  relay operations: {r['relay_operations']}\n")
    cpu = r.get("cpu")
    if cpu:
        out(f"  Cortex-M3 at {cpu['clock_hz'] / 1e6:g} MHz: {cpu['isr_entries']} tick ISR entries for "
            f"{cpu['timer_interrupts']} timer interrupts, ISR {cpu['isr_instructions']['max']} "
            f"instructions / {cpu['isr_time_us']['max']:.2f} us worst, main loop "
            f"{cpu['main_loop_share'] * 100:.2f} % of the CPU, lost interrupts {cpu['lost_interrupts']}\n")
        if cpu.get("problem"):
            out(f"  CPU PROBLEM: {cpu['problem']}\n")
    if "segment" in r:
        seg = r["segment"]
        source = "analog hoist input" if target == "s7-200" else "hoist encoder"
        out(f"  hoist-length schedule: {source} {r['hoist_mm']} mm (fault {r['hoist_fault']}), "
            f"the press latched {'the fallback' if seg == 0 else f'segment {seg}'}\n")
    if r["residual_pp_m"] is not None:
        out(f"  residual sway ({setup.plant}): {r['residual_pp_m']:.4g} m pp emulated, "
            f"{r['ideal_residual_pp_m']:.4g} m pp ideal actuator\n")
    hl = r.get("hoist_latch")
    if hl:
        out(f"  hoisting during the move ({hl['model']}): ℓ {hl['press_length_m']:g} m at the press → "
            f"{hl['final_length_m']:g} m; judged at a {hl['hold_s']:g} s hold (no controller stretches it)\n")
        out(f"    latched segment {hl['latched_segment']}: {hl['latched_pp_m']:.4g} m pp "
            f"(rope held at {hl['press_length_m']:g} m: {hl['static_latched_pp_m']:.4g} m)\n")
        out(f"    segment {hl['final_segment']} of the final length: {hl['final_segment_pp_m']:.4g} m pp; "
            f"fixed command: {hl['fixed_pp_m']:.4g} m pp\n")
    smc = r.get("schedule_monte_carlo")
    if smc:
        env = smc["envelope"]
        out(f"  Monte Carlo over the envelope: {smc['runs']} runs (seed {smc['seed']}), ℓ "
            f"{env['hoisting_length_m'][0]:g}-{env['hoisting_length_m'][1]:g} m, R {env['offset_m'][0]:g}-"
            f"{env['offset_m'][1]:g} m uniform, hold {smc['hold_s']:g} s\n")
        for key in ("scheduled", "fixed"):
            p = smc[key]["residual_pp_m"]
            out(f"    residual {key:9s}: p5 {p['p5']:.4g}, p50 {p['p50']:.4g}, p95 {p['p95']:.4g}, "
                f"max {p['max']:.4g} m\n")
        if smc["hold_s"] < smc["common_hold_s"] - 1e-9:
            out(f"    NOTE: the fixed command releases at {smc['fixed_release_s']:g} s (its minimum safe hold), "
                f"not at {smc['hold_s']:g} s: the two make different moves; --hold {smc['common_hold_s']:g} "
                f"compares them at one release instant\n")
        q = smc["ratio_scheduled_to_fixed"]
        out(f"    scheduled / fixed: p5 {q['p5']:.3g}, p50 {q['p50']:.3g}, p95 {q['p95']:.3g}; worse than "
            f"fixed by more than {100 * smc['criterion_margin']:g} % in {smc['criterion_failures']} of "
            f"{smc['runs']} runs\n")
    mc = r.get("monte_carlo")
    if mc:
        out(f"  Monte Carlo: {mc['runs']} runs (seed {mc['seed']})\n")
        for key, unit, k in (("timing_error_max_s", "ms", 1e3), ("residual_pp_m", "m", 1.0)):
            p = mc[key]
            if p:
                out(f"    {key}: p5 {p['p5'] * k:.4g}, p50 {p['p50'] * k:.4g}, p95 {p['p95'] * k:.4g} {unit}\n")
