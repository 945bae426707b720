"""``shapegen simulate [SHAPER] --length L1,... --offset R1,...``: residual sway of the test maneuver
on the nonlinear multibody model, unshaped and shaped."""

from __future__ import annotations

from shapegen.errors import UserError
from shapegen.cli.parameters import default, keyed_option
from shapegen.cli.commands._common import (add_force_option, add_crane_options, add_executor_option, add_standard_options, check_output_files,
                      hoist_profile_option, positive_float)
from shapegen.cli.commands.sweep import grid_from_args

COLUMNS = ("length_m", "offset_m", "unshaped_pp_m", "shaped_pp_m", "reduction_pct")


def register(subparsers) -> None:
    p = subparsers.add_parser("simulate", help="press/release maneuver on the multibody model over a grid",
                              description=__doc__.splitlines()[0])
    p.add_argument("shaper", nargs="?", metavar="SHAPER",
                   help="shaper document (JSON) or CSV amplitude,time_s; omitted: unshaped only")
    p.add_argument("--length", metavar="L1,L2,...", help="hoisting lengths ℓ (m), comma-separated")
    p.add_argument("--offset", metavar="R1,R2,...", help="offsets R (m), comma-separated")
    keyed_option(p, "--distance", "maneuver.distance_m", "travel distance", suffix=" m", metavar="M")
    keyed_option(p, "--speed", "maneuver.trolley_speed_m_s", "trolley speed", suffix=" m/s", metavar="M/S")
    keyed_option(p, "--hold", "maneuver.settle_s", "observation window after the trolley stops", suffix=" s",
                 metavar="S")
    p.add_argument("--model", default=default("payload.model"), metavar="MODEL",
                   help="multibody (double pendulum, default) | masoud | masoud-articulated "
                        "(the rope-pair models of §2.4)")
    p.add_argument("--hoist-profile", default=None, metavar="CSV",
                   help="hoist during the move: CSV time_s,hoisting_length_m (time from the press; "
                        "rope models only), or FROM:TO metres at constant speed while the joystick "
                        "is held. The grid is then over --offset; ℓ is the profile's")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="processes (default: 2 cores)")
    add_executor_option(p)
    p.add_argument("--csv", metavar="FILE", help="also write the rows as a CSV table")
    p.add_argument("--plot", metavar="FILE", help="also write the residual maps as a PNG (paper Figure 11)")
    add_crane_options(p)
    add_force_option(p)
    add_standard_options(p)
    p.set_defaults(func=run)


def _check_hold(times, amps, hold_s: float) -> None:
    """A unity-magnitude press and release overlap into reverse motion for some short holds
    (s(t) − s(t − T0) reaches −1: the trolley would be driven backwards at full speed). No
    ON/OFF controller executes that (the generated firmware defers the release), so the
    maneuver the figure would describe does not exist: refuse it, as ``design --hold`` does."""
    import numpy as np

    from shapegen.shaping.grid import hold_is_safe, min_safe_hold
    a = np.asarray(amps, float)
    alternating = np.allclose(a, np.where(np.arange(a.size) % 2 == 0, 1.0, -1.0))
    if alternating and not hold_is_safe(times, hold_s):
        raise UserError(f"--distance/--speed: the joystick is held {hold_s:.3f} s, and with this "
                        f"unity-magnitude SHAPER the press and release transitions overlap into "
                        f"reverse motion; every hold of at least {min_safe_hold(times):.3f} s "
                        f"is safe (--distance ≥ {min_safe_hold(times):.3f} s × --speed)")


def run(args) -> int:
    from shapegen.dynamics.envelope import rope_simulate_sweep, simulate_sweep
    from shapegen.dynamics.masoud import check_model
    model = check_model(args.model, "--model")
    hoist = hoist_profile_option(args, model, lambda: positive_float("--distance", args.distance)
                                 / positive_float("--speed", args.speed))
    if hoist is not None and args.length is None:
        args.length = str(float(hoist.length_m[0]))
    base, lengths, offsets = grid_from_args(args, "simulate_rows")
    distance = positive_float("--distance", args.distance)
    speed = positive_float("--speed", args.speed)
    hold = positive_float("--hold", args.hold)
    # Each in range, the two can still ask for a press of days (5000 m at 1 mm/s): the press
    # time is a joystick hold and has that range.
    from shapegen.settings.config import check_range
    check_range("press_hold_s", distance / speed, f"--distance / --speed (a press of {distance / speed:g} s)")
    from shapegen.executors import open_executor, parse_executor
    parse_executor(args.executor, "--executor")
    check_output_files(args)
    times = amps = None
    if args.shaper:
        from shapegen.shaping.document import load_shaper
        times, amps, _meta = load_shaper(args.shaper, "SHAPER")
        # A shaper must leave the commanded speed unchanged (sum of amplitudes 1, the
        # constraint of every shaper in the paper); otherwise the "shaped" maneuver travels
        # another distance at another speed and its residual is no comparison at all.
        total = float(sum(amps))
        if abs(total - 1.0) > 1e-6:
            raise UserError(f"SHAPER {args.shaper}: the amplitudes sum to {total:g}, not 1 "
                            f"(the shaped command would not reach the commanded speed)")
        _check_hold(times, amps, distance / speed)
    with open_executor(args.executor, "--executor") as ex:
        if model == "multibody":
            rows = simulate_sweep(base, lengths, offsets, times, amps, distance, speed, hold,
                                  workers=args.workers, progress=True, executor=ex)
        else:
            rows = rope_simulate_sweep(base, lengths, offsets, model, times, amps, distance, speed,
                                       hold, hoist, workers=args.workers, progress=True, executor=ex)
    if args.csv:
        from shapegen.dynamics.envelope import write_rows_csv
        write_rows_csv(args.csv, rows, COLUMNS)
    if args.plot:
        from shapegen.report.dynamics_plots import plot_residual_maps
        plot_residual_maps(rows, args.plot)
    if args.json:
        from shapegen.cli import emit_json
        emit_json({"rows": rows})
    else:
        print(f"maneuver: {distance:g} m at {speed:g} m/s, {hold:g} s observed after the stop"
              + (f", shaper {args.shaper}" if args.shaper else ", unshaped") + f"; model {model}"
              + (f", hoisting per {args.hoist_profile}" if hoist is not None else ""))
        print(f"{'ℓ [m]':>8} {'R [m]':>8} {'unshaped pp [m]':>16} {'shaped pp [m]':>14} {'reduction':>10}")
        for r in rows:
            s = "" if r["shaped_pp_m"] is None else f"{r['shaped_pp_m']:14.5f}"
            red = "" if r["reduction_pct"] is None else f"{r['reduction_pct']:9.2f}%"
            print(f"{r['length_m']:8.3f} {r['offset_m']:8.3f} {r['unshaped_pp_m']:16.5f} {s:>14} {red:>10}")
            if "hoisting_length_m" in r:
                f2 = r["f2_hz"]
                print(f"{'':17} during the move ℓ {r['hoisting_length_m'][0]:.2f}…{r['hoisting_length_m'][1]:.2f} m: "
                      f"f1 {r['f1_hz'][0]:.4f}…{r['f1_hz'][1]:.4f} Hz"
                      + (f", f2 {f2[0]:.4f}…{f2[1]:.4f} Hz" if f2 else ""))
    return 0
