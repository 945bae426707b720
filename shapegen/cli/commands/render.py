"""``shapegen render SHAPER|SCHEDULE --target psoc5lp|s7-200 [--tick-us 1000] --out DIR``.

A ``shapegen.schedule/1`` document (``shapegen design --schedule hoist``) renders the
hoist-length-scheduled controller (psoc5lp, s7-200): one table per segment and the fallback."""

from __future__ import annotations

import argparse
import sys

from shapegen.errors import UserError
from shapegen.firmware import psoc5lp
from shapegen.firmware.render import TARGETS, check_target, render_schedule_tree, render_tree
from shapegen.firmware.schedule import HoistEncoder, hoist_register_warning, peek_schedule, vtol_warning
from shapegen.shaping.grid import parse_tick_us
from shapegen.shaping.document import load_shaper
from shapegen.cli.commands._common import (add_s7_hoist_options, add_standard_options, positive_float,
                                           s7_hoist_from_args)
from shapegen.cli.parameters import default, keyed_option


def _pin(text: str) -> tuple[str, str]:
    role, sep, name = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected ROLE=INSTANCE, got {text!r}")
    return role.strip(), name.strip()


def register(subparsers) -> None:
    p = subparsers.add_parser("render", help="generate firmware sources for a target",
                              description=__doc__.splitlines()[0])
    p.add_argument("shaper", metavar="SHAPER", help="shaper document (JSON), CSV amplitude,time_s, "
                   "or a hoist-length schedule (shapegen.schedule/1)")
    p.add_argument("--target", default=None, metavar="|".join(TARGETS),
                   help="controller target (required unless the --config file sets [controller] target)")
    keyed_option(p, "--tick-us", "controller.tick_us", "timer tick period", metavar="US")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (replaced atomically)")
    g = p.add_argument_group("psoc5lp schematic")
    keyed_option(g, "--isr-name", "psoc5lp.isr_name", "interrupt instance isr_NAME")
    keyed_option(g, "--timer-name", "psoc5lp.timer_name", "timer instance Timer_NAME")
    keyed_option(g, "--timer-width", "psoc5lp.timer_width_bits", "8, 16, 24 or 32", type=int, metavar="BITS")
    keyed_option(g, "--timer-clock-hz", "psoc5lp.timer_clock_hz", "timer clock", type=int, metavar="HZ")
    keyed_option(g, "--dead-time-ms", "controller.dead_time_ms", "direction-change dead time after standstill",
                 metavar="MS")
    g.add_argument("--pin", action="append", type=_pin, default=[], metavar="ROLE=INSTANCE",
                   help=f"pin instance per role ({', '.join(psoc5lp.DEFAULT_PINS)})")
    m = p.add_argument_group("Modbus RTU slave (both targets; docs/modbus.md)")
    keyed_option(m, "--modbus-address", "controller.modbus_slave_address", "slave address 1..247", metavar="N")
    keyed_option(m, "--modbus-baud", "controller.modbus_baud", "baud", metavar="BAUD")
    keyed_option(m, "--modbus-uart", "psoc5lp.modbus_uart", "psoc5lp: the second UART's instance name",
                 metavar="INSTANCE")
    h = p.add_argument_group("hoist-length schedule (psoc5lp)")
    h.add_argument("--hoist-encoder", default=default("hoist_psoc5lp.encoder"), metavar="INSTANCE",
                   help="hoist encoder component instance (SPI Master reading an SSI absolute "
                        f"encoder; default {default('hoist_psoc5lp.encoder')})")
    h.add_argument("--hoist-read", default=None, metavar="FUNCTION",
                   help="call returning one frame: bits 0-23 mm, bit 31 error (default: "
                        "INSTANCE_ReadRxData)")
    keyed_option(h, "--hoist-max-age-ms", "hoist_psoc5lp.max_age_ms",
                 "a hoist reading older than this selects the fallback table", metavar="MS")
    add_s7_hoist_options(p)
    add_standard_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from shapegen.cli import emit_json

    if not args.target:
        raise UserError("--target: required (psoc5lp or s7-200), on the command line or as "
                        "[controller] target in the --config file")
    target = check_target(args.target)
    tick_us = parse_tick_us(args.tick_us)
    pins = dict(psoc5lp.DEFAULT_PINS)
    for role, name in args.pin:
        if role not in pins:
            raise UserError(f"--pin: unknown role {role!r} (roles: {', '.join(pins)})")
        pins[role] = name
    opts = psoc5lp.PsocOptions(isr_name=args.isr_name, timer_name=args.timer_name,
                               timer_width=args.timer_width, timer_clock_hz=args.timer_clock_hz,
                               dead_time_ms=positive_float("--dead-time-ms", args.dead_time_ms,
                                                           allow_zero=True),
                               pins=pins, modbus_uart=args.modbus_uart,
                               modbus_address=args.modbus_address, modbus_baud=args.modbus_baud)
    if target == "psoc5lp":
        opts.validate()
    else:
        from shapegen.firmware.modbus_map import check_options
        check_options(opts.modbus_address, opts.modbus_baud)
    schedule = peek_schedule(args.shaper, "SCHEDULE")
    if schedule is not None:
        return _render_schedule(args, schedule, target, tick_us, opts)
    times, amps, meta = load_shaper(args.shaper)
    manifest = render_tree(times, amps, meta, target, tick_us, args.out, opts,
                           where=f"SHAPER {args.shaper}", source=str(args.shaper))
    _warn_if_quantisation_breaks_vtol(args.shaper, meta, manifest, tick_us)
    if args.json:
        emit_json({"out": str(args.out), **manifest})
    else:
        rep = manifest["quantization"]
        print(f"rendered {target} into {args.out}: {manifest['count']} toggles at {tick_us} us, "
              f"last at tick {manifest['toggle_ticks'][-1]}, CRC 0x{manifest['crc']:04X}, "
              f"min safe hold {manifest['min_safe_hold_ticks']} ticks")
        print(f"quantisation: max rounding error {rep['max_abs_error_s'] * 1e6:.1f} us, "
              f"V max after quantisation {rep['v_max_quantised']:.4f} ({rep['basis']})")
    return 0


def _render_schedule(args, doc: dict, target: str, tick_us: int, opts) -> int:
    from shapegen.cli import emit_json

    hoist = HoistEncoder(instance=args.hoist_encoder, read=args.hoist_read,
                         max_age_ms=positive_float("--hoist-max-age-ms", args.hoist_max_age_ms))
    hoist_input = s7_hoist_from_args(args) if target == "s7-200" else None
    manifest = render_schedule_tree(doc, target, tick_us, args.out, opts, hoist,
                                    where=f"SCHEDULE {args.shaper}", source=str(args.shaper),
                                    hoist_input=hoist_input)
    sched = manifest["schedule"]
    for warning in (vtol_warning(doc, manifest, f"SCHEDULE {args.shaper}"),
                    hoist_register_warning(manifest, f"SCHEDULE {args.shaper}")):
        if warning:
            sys.stderr.write(f"render: warning: {warning}\n")
    if args.json:
        emit_json({"out": str(args.out), **manifest})
        return 0
    if target == "s7-200":
        h = sched["hoist_input"]
        how = (f"hoisting length from {h['source']} (live {h['raw_min']}..{h['raw_max']} raw = "
               f"{h['mm_at_raw_min']}..{h['mm_at_raw_max']} mm), segment latched at the press in "
               f"{manifest['s7200_schedule']['words']['latched_segment']}")
    else:
        how = f"hoist reading max age {sched['max_age_ticks']} ticks"
    print(f"rendered {target} schedule into {args.out}: {len(sched['segments'])} segments + the "
          f"fallback ({manifest['count']} toggles) at {tick_us} us, {how}")
    for seg in sched["segments"]:
        print(f"  segment {seg['index']}: {seg['lo_mm']}-{seg['hi_mm']} mm, {seg['count']} toggles, "
              f"{seg['duration_s']:.3f} s, CRC 0x{seg['crc']:04X}, V max after quantisation "
              f"{seg['v_max_quantised']:.4f}")
    return 0


def _warn_if_quantisation_breaks_vtol(path, meta: dict, manifest: dict, tick_us: int) -> None:
    """One stderr line when the tick grid lifts V above the tolerance the shaper was designed for.

    Rounding each toggle to the tick moves the zeros of V(f); a design at exactly Vtol (the band
    designer's optimum sits on it) can end slightly above it. ``design --tick-us`` optimises on
    the grid itself and keeps the guarantee.
    """
    design = meta.get("design") if isinstance(meta.get("design"), dict) else {}
    vtol = design.get("vtol")
    v_q = manifest["quantization"].get("v_max_quantised")
    if not isinstance(vtol, (int, float)) or v_q is None or v_q <= vtol:
        return
    sys.stderr.write(f"render: warning: SHAPER {path}: V max after quantisation to {tick_us} us is "
                     f"{v_q:.4f}, above the design tolerance {vtol:g}; redesign on the grid with "
                     f"shapegen design ... --tick-us {tick_us}\n")
