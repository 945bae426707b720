"""``shapegen convolve FILE FILE [...] [--out FILE]``: the convolved shaper document.

Each FILE is a shaper document (JSON) or a CSV with columns amplitude,time_s. The result says
truthfully whether it is still unity magnitude, and if not, what to do instead.
"""

from __future__ import annotations

import math

import numpy as np

from shapegen.shaping.convolution import convolve, unity_magnitude_report
from shapegen.errors import UserError
from shapegen.cli.parameters import keyed_option
from shapegen.shaping.sensitivity import residual_vibration
from shapegen.shaping.document import load_shaper, save_shaper, shaper_document
from shapegen.shaping.grid import min_safe_hold
from shapegen.cli.commands._common import add_force_option, add_standard_options, check_budget


def register(subparsers) -> None:
    p = subparsers.add_parser("convolve", help="convolve shaper files into one command",
                              description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", metavar="FILE", help="shaper document (JSON) or CSV")
    keyed_option(p, "--damping", "shaper.damping", "damping ratio for the eq. (20) product check", type=float,
                 metavar="Z")
    p.add_argument("--out", metavar="FILE", help="write the convolved shaper document")
    add_force_option(p)
    add_standard_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from shapegen.shaping import shapers
    if len(args.files) < 2:
        # A convolution of one factor is that factor: most likely an argument was forgotten.
        raise UserError(f"FILE: convolve needs at least two shaper files, got one "
                        f"({args.files[0]}); for one shaper use it directly")
    damping = shapers.check_damping(args.damping)
    factors = [load_shaper(path, option=f"FILE {k + 1}") for k, path in enumerate(args.files)]
    check_budget(args, "convolution_impulse_products", math.prod(ft.size for ft, _, _ in factors),
                 f"FILE: convolving {len(factors)} shapers")
    t, a = convolve(*[(ft, fa) for ft, fa, _ in factors])
    um = unity_magnitude_report(a)
    extra = {k: v for k, v in um.items() if k != "unity_magnitude"}
    extra["factors"] = [{"source": str(path), "impulses": int(ft.size),
                         "duration_s": float(ft[-1] - ft[0])}
                        for path, (ft, _, _) in zip(args.files, factors)]
    if um["unity_magnitude"]:
        extra["maneuver"] = {"min_safe_hold_s": min_safe_hold(t)}
    # Paper eq. (20): V of the convolution is the product of the factors' V. Record the check
    # on a grid spanning every factor's frequencies of interest (up to 3 Hz).
    f = np.linspace(0.01, 3.0, 3000)
    product = np.prod([residual_vibration(ft, fa, f, damping) for ft, fa, _ in factors], axis=0)
    extra["eq20_max_abs_error"] = float(np.max(np.abs(residual_vibration(t, a, f, damping) - product)))
    doc = shaper_document(t, a, **extra)
    if args.out:
        save_shaper(args.out, doc)
    if args.json:
        from shapegen.cli import emit_json
        emit_json(doc)
    else:
        print(f"convolved {len(factors)} shapers: {len(doc['impulses'])} impulses, duration "
              f"{doc['duration_s']:.4f} s, min interval {doc['min_interval_s'] or 0:.4f} s, "
              f"unity magnitude: {doc['unity_magnitude']}")
        for imp in doc["impulses"]:
            print(f"    {imp['amplitude']:+.6g} at {imp['time_s']:.4f} s")
        if "non_unity_note" in doc:
            print("  note: " + doc["non_unity_note"])
        if "maneuver" in doc:
            print(f"  shortest safe hold (press to release): {doc['maneuver']['min_safe_hold_s']:.3f} s")
        if args.out:
            print(f"wrote {args.out}")
    return 0
