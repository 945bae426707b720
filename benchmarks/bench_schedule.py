"""Hoist-length schedule design (issue 15). Prints the measured figures and the targets.

    python benchmarks/bench_schedule.py [--max-segments 6] [--tick-us 1000] [--criterion]
                                        [--workers 2] [--ratio 1.0]

Default crane (ℓ 10–30 m, R 1.295–3.295 m), V ≤ 5 %, ≥ 0.2 s between toggles, segments auto:
targets worst segment duration ≤ 7.5 s, mean (over ℓ) ≤ 6.8 s with at most 6 segments, and
`design --schedule hoist --segments auto` ≤ 60 s on 2 cores: the wall time with the design's 2
workers on this 2-core machine is judged; the CPU time of the process and its workers is printed
beside it (it inflates too when the machine is shared, and ≤ 60 s of it would be a stricter
target: ≈ 30 s on 2 cores). Each design is single-threaded; a search step's designs run in
``--workers`` processes.

Every segment's command also keeps V ≤ the fixed command's V in its f₁ band (the dominance cap
that makes the scheduled-vs-fixed criterion hold); the same design without the cap is printed
beside it, to show what the cap costs. ``--criterion`` emulates the 25 demo configurations
(generated firmware, nonlinear crane; both controllers at the hold neither stretches) and prints
issue 15's criterion (scheduled ≤ 1.1 × fixed everywhere, lower on average) per drive model.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shapegen.dynamics.crane import CraneParameters  # noqa: E402
from shapegen.shaping.schedule import design_schedule  # noqa: E402


def _cpu() -> float:
    """User + system CPU of this process and its finished children (the design's workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _design(args, ratio):
    cpu0, wall0 = _cpu(), time.perf_counter()
    doc = design_schedule(CraneParameters(), (10.0, 30.0), (1.295, 3.295), 0.05, 0.2, segments="auto",
                          max_segments=args.max_segments, workers=args.workers,
                          dominance=None if ratio is None else (ratio, 0.0002),
                          tick_s=None if args.tick_us is None else args.tick_us * 1e-6)
    return doc, _cpu() - cpu0, time.perf_counter() - wall0


def _criterion(doc, tick_us: int) -> list[tuple[str, bool, str]]:
    import numpy as np
    from shapegen.dynamics.envelope import configurations
    from emulator import params as P
    from emulator.plants.crane import SpeedDrive
    from emulator.run import Setup
    from emulator.schedule_study import compare, render_pair
    configs = configurations(CraneParameters(), np.linspace(10, 30, 5), np.linspace(1.295, 3.295, 5))
    prm = P.load_params(None)
    out = []
    with render_pair(doc, tick_us) as pair:
        for name, drive in (("velocity-step actuator (the design's model)", SpeedDrive(2.0)),
                            ("emulator's default drive (10 m/s², 5 Hz)", P.speed_drive(prm, 2.0))):
            cpu0 = time.process_time()
            r = compare(pair, configs, Setup(plant="crane", drive=drive, hold_s=8.0), as_pressed=False)
            cpu = time.process_time() - cpu0     # 50 emulations, their plants in one batch
            sm = r["summary"]
            fails = ", ".join(f"ℓ {r['rows'][i]['length_m']:g} R {r['rows'][i]['offset_m']:g} "
                              f"({r['rows'][i]['scheduled_pp_m'] / r['rows'][i]['fixed_pp_m']:.2f}×)"
                              for i in sm["failing_rows"])
            out.append((f"criterion, {name}", sm["passes"],
                        f"{25 - sm['failures']}/25 points, mean {sm['mean_scheduled_pp_m']:.4f} m scheduled vs "
                        f"{sm['mean_fixed_pp_m']:.4f} m fixed at a {r['hold_s']:g} s hold "
                        f"({cpu:.2f} s CPU for the 50 emulations)"
                        + (f"; failing: {fails}" if fails else "")))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-segments", type=int, default=6)
    ap.add_argument("--tick-us", type=int, default=None)
    ap.add_argument("--criterion", action="store_true", help="emulate the 25 demo configurations")
    ap.add_argument("--workers", type=int, default=2, help="design processes (the result is the same)")
    ap.add_argument("--ratio", type=float, default=1.0,
                    help="the dominance cap's ratio (V ≤ ratio·V_fixed + 0.0002 in f1)")
    args = ap.parse_args()
    doc, cpu, wall = _design(args, args.ratio)
    print(f"fallback (full envelope): {doc['fallback']['toggles']} toggles, {doc['fallback']['duration_s']:.3f} s")
    for r in doc["pareto"]:
        print(f"  {r['segments']} segments, {r['boundaries'].split(' ')[0]}: worst {r['worst_duration_s']:.3f} s, "
              f"mean {r['mean_duration_s']:.3f} s, {r['toggles']} toggles incl. fallback; boundaries "
              + " ".join(f"{x:.2f}" for x in r["boundaries_m"]))
    n = len(doc["segments"])
    for i, s in enumerate(doc["segments"], 1):
        cap = s.get("fallback_dominance", {}).get("per_band", [{}])[0].get("worst_v_over_cap")
        print(f"  chosen segment {i}: ℓ {s['hoisting_length_m'][0]:.2f}-{s['hoisting_length_m'][1]:.2f} m, "
              f"{s['duration_s']:.3f} s, worst V " + " / ".join(f"{100 * w['worst_v']:.2f} %"
                                                               for w in s["worst_v_per_band"])
              + ("" if cap is None else f", worst V / cap in f1 {cap:.3f}"))
    plain, cpu_plain, _ = _design(args, None)
    print(f"  without the dominance cap: {len(plain['segments'])} segments, worst {plain['worst_duration_s']:.3f} s, "
          f"mean {plain['mean_duration_s']:.3f} s ({cpu_plain:.1f} s CPU)")
    checks = [("worst segment duration ≤ 7.5 s", doc["worst_duration_s"] <= 7.5, f"{doc['worst_duration_s']:.3f} s"),
              ("mean duration ≤ 6.8 s", doc["mean_duration_s"] <= 6.8, f"{doc['mean_duration_s']:.3f} s"),
              ("at most 6 segments", n <= 6, f"{n}"),
              (f"design ≤ 60 s on 2 cores (wall, {args.workers} workers, {os.cpu_count()} cores)",
               wall <= 60.0 and args.workers == 2 and (os.cpu_count() or 1) >= 2,
               f"{wall:.1f} s wall ({cpu:.1f} s CPU incl. the workers, load {os.getloadavg()[0]:.1f})")]
    if args.criterion:
        checks += _criterion(doc, args.tick_us or 1000)
    for what, ok, value in checks:
        print(f"{'PASS' if ok else 'MISS'}  {what}: {value}")
    print(f"saving vs the fixed command: worst {doc['saving_vs_fallback_pct']['worst']:.1f} %, "
          f"mean {doc['saving_vs_fallback_pct']['mean']:.1f} %")
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main())
