"""Emulator benchmarks (figures for docs/emulator.md).

1. One full emulated maneuver: Table 4 held 8 s, 1 ms ticks, the generated PSoC core (and the
   S7-200 listing on the native engine), run/direction relays with delays, spread and bounce, the
   speed drive, the nonlinear crane payload, and the ideal-actuator reference — ≈ 36 s of
   maneuver. Target: ≥ 200× real time.
2. A 1000-run Monte Carlo over the disturbance distributions on 2 worker processes.
   Target: ≤ 60 s.

Run: ``python3 benchmarks/bench_emulator.py`` from the repository root.
"""

from __future__ import annotations

import concurrent.futures as cf
import statistics
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from emulator.montecarlo import ControllerSpec, run_monte_carlo  # noqa: E402
from emulator.targets.psoc5lp import PsocTarget, RenderedShaper  # noqa: E402
from emulator.relay import RelayModel  # noqa: E402
from emulator.run import Setup, emulate  # noqa: E402
from emulator.targets.s7200 import S7Target  # noqa: E402
from emulator.plants.crane import SpeedDrive  # noqa: E402
from emulator.timer import TimerModel  # noqa: E402
from shapegen.shaping.document import load_shaper  # noqa: E402
from _reference import reference_dir as _reference  # noqa: E402


def realistic_setup(**kw) -> Setup:
    relay = RelayModel(operate_s=0.010, operate_spread_s=0.001, release_s=0.005, release_spread_s=0.001,
                       bounce_count=3, bounce_s=0.002)
    base = dict(hold_s=8.0, plant="crane", timer=TimerModel(1e-3, jitter_s=50e-6, crystal_ppm=30.0,
                                                           mask_interval_s=0.1, mask_duration_min_s=20e-6,
                                                           mask_duration_max_s=200e-6),
                relay_run=relay, relay_dir=relay, drive=SpeedDrive(2.0, 10.0, 5.0), scan_ms=(8.0, 12.0))
    base.update(kw)
    return Setup(**base)


def bench_single(controller, setup, label, repeats=7):
    emulate(controller, setup, seed=0, keep_response=False)               # warm-up (build, caches)
    times, cpu = [], []
    for i in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        em = emulate(controller, setup, seed=i, keep_response=False)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    t_med, c_med = statistics.median(times), statistics.median(cpu)
    sim_s = float(em.level_times_s[-1]) + setup.drive.settle_s() + setup.window_s
    # wall time is what counts; CPU time shows what a shared (busy) machine hides
    print(f"{label}: {sim_s:.1f} s maneuver in {t_med * 1e3:.1f} ms wall, {c_med * 1e3:.1f} ms CPU "
          f"(median of {repeats}) = {sim_s / t_med:.0f}x real time (CPU: {sim_s / c_med:.0f}x); "
          f"residual {em.residual_pp_m:.4f} m pp (ideal actuator {em.ideal_residual_pp_m:.4f} m)")
    return sim_s / t_med


def main() -> None:
    ref = _reference()
    t, a, meta = load_shaper(ref / "table_4_convolved_command.csv")
    with RenderedShaper(t, a, meta, "psoc5lp", 1000) as rp, RenderedShaper(t, a, meta, "s7-200", 1000) as rs:
        psoc = PsocTarget(rp.directory)
        s7 = S7Target(rs.directory)
        print("== one full emulated maneuver (Table 4, hold 8 s, 1 ms ticks, relays, drive, crane) ==")
        bench_single(psoc, realistic_setup(), "psoc5lp (generated C core)")
        bench_single(s7, realistic_setup(s7_strategy="interrupt"), "s7-200 interrupt (STL, native engine)",
                     repeats=3)
        bench_single(s7, realistic_setup(s7_strategy="scan"), "s7-200 scan (STL, native engine)", repeats=3)

        print("== Monte Carlo, 1000 runs, ProcessPoolExecutor(2) ==")
        spec = ControllerSpec("psoc5lp", str(rp.directory))
        setup = realistic_setup(timer=TimerModel(1e-3, jitter_s=1e-3))
        t0 = time.perf_counter()
        with cf.ProcessPoolExecutor(max_workers=2) as ex:
            mc = run_monte_carlo(spec, setup, 1000, seed=1, executor=ex, chunks=8)
        dt = time.perf_counter() - t0
        s = mc.summary()
        r, e = s["residual_pp_m"], s["timing_error_max_s"]
        print(f"psoc5lp, 1 ms jitter + relays: 1000 runs in {dt:.1f} s; residual p5/p50/p95 "
              f"{r['p5']:.4f}/{r['p50']:.4f}/{r['p95']:.4f} m (ideal {s['ideal_residual_pp_m']:.4f}); "
              f"timing error max p50/p95 {e['p50'] * 1e3:.3f}/{e['p95'] * 1e3:.3f} ms")
        spec = ControllerSpec("s7-200", str(rs.directory))
        n = 100
        t0 = time.perf_counter()
        with cf.ProcessPoolExecutor(max_workers=2) as ex:
            mc = run_monte_carlo(spec, realistic_setup(s7_strategy="scan"), n, seed=1, executor=ex, chunks=4)
        dt = time.perf_counter() - t0
        s = mc.summary()
        r, e = s["residual_pp_m"], s["timing_error_max_s"]
        print(f"s7-200 scan 8-12 ms: {n} runs in {dt:.1f} s ({dt / n * 1000:.0f} ms/run); residual p50 "
              f"{r['p50']:.4f} m; timing error max p50/p95 {e['p50'] * 1e3:.2f}/{e['p95'] * 1e3:.2f} ms")
        degradation_study(ControllerSpec("psoc5lp", str(rp.directory)))


def degradation_study(spec, runs=100):
    """Median residual vs disturbance (the trend the tests pin), two hoisting configurations."""
    from shapegen.dynamics.crane import CraneParameters
    print(f"== degradation study: median residual of {runs} runs, Table 4, hold 8 s ==")
    cases = {
        "no disturbance": {},
        "jitter U[0,1 ms]": dict(timer=TimerModel(1e-3, jitter_s=1e-3)),
        "relays 10/5 ms ±1, bounce": dict(relay_run=RelayModel(0.010, 0.001, 0.005, 0.001, 3, 0.002)),
        "relays 20/5 ms ±2/1": dict(relay_run=RelayModel(0.020, 0.002, 0.005, 0.001)),
        "relays 20/20 ms ±5": dict(relay_run=RelayModel(0.020, 0.005, 0.020, 0.005)),
        "drive 10 m/s^2, 5 Hz": dict(drive=SpeedDrive(2.0, 10.0, 5.0)),
        "drive 0.6 m/s^2, 2 Hz": dict(drive=SpeedDrive(2.0, 0.6, 2.0)),
    }
    for length, offset in ((30.0, 1.5), (10.0, 2.0)):
        crane = CraneParameters(hoisting_length_m=length, offset_m=offset)
        row = []
        for name, kw in cases.items():
            setup = Setup(hold_s=8.0, plant="crane", crane=crane, **kw)
            with cf.ProcessPoolExecutor(max_workers=2) as ex:
                mc = run_monte_carlo(spec, setup, runs, seed=1, executor=ex)
            row.append((name, mc.summary()["residual_pp_m"]["p50"], mc.ideal_residual_pp_m))
        ideal = row[0][2]
        print(f"l = {length:g} m, R = {offset:g} m (ideal actuator {ideal:.4f} m pp):")
        for name, p50, _ in row:
            print(f"  {name:28s} {p50:.4f} m  ({p50 / ideal:.3f}x ideal)")


if __name__ == "__main__":
    main()
