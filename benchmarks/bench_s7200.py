"""S7-200 emulation figures, native engine vs the interpreter: CPU time of emulated maneuvers
(Table 4 at 1 ms, press held 8 s), x real time per run against the 1000x target of issue 11.

Run: python benchmarks/bench_s7200.py

CPU time (time.process_time), best of 3 per case; the native engine's library is built once
before timing (the build cache holds it afterwards, as for every later run).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # this checkout, not an installed copy

from emulator.s7200 import run_listing  # noqa: E402
from shapegen.firmware.s7200 import render_listing  # noqa: E402
from _reference import reference_dir as _reference  # noqa: E402

TARGET_X = 1000.0


def _best_cpu(fn, repeat=3):
    best = np.inf
    for _ in range(repeat):
        c0 = time.process_time()
        r = fn()
        best = min(best, time.process_time() - c0)
    return best, r


def main() -> None:
    data = np.loadtxt(_reference() / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    ticks = np.rint(data[:, 1] * 1000).astype(int)
    events = [(1.0, "joy_fwd", 1), (9.0, "joy_fwd", 0)]
    cases = [("interrupt", (1.0, 1.0), 0.0), ("interrupt", (8.0, 12.0), 0.0),
             ("interrupt", (1.0, 1.0), 1.0), ("scan", (8.0, 12.0), 0.0), ("scan", (1.0, 1.0), 0.0)]
    t_end = 20.0
    print(f"S7-200 emulation, Table 4 at 1 ms, press held 8 s, {t_end:.0f} s emulated; CPU s, best of 3")
    print(f"{'strategy':10s} {'scan ms':>10s} {'instr us':>9s} {'scans':>7s} {'ints':>7s} "
          f"{'interp s':>9s} {'native s':>9s} {'interp x':>9s} {'native x':>9s} {'speed-up':>9s}  target")
    for strategy, scan, cost in cases:
        text = render_listing(ticks, 1000, {}, strategy)
        run = lambda engine: run_listing(text, events, t_end, scan_ms=scan, instruction_us=cost,  # noqa: E731
                                         engine=engine)
        assert run("native").engine == "native"          # built (or fetched from the cache) here
        c_int, r_int = _best_cpu(lambda: run("compiled"))
        c_nat, r_nat = _best_cpu(lambda: run("native"))
        assert r_nat.edges == r_int.edges and r_nat.memory == r_int.memory
        x_int, x_nat = t_end / c_int, t_end / max(c_nat, 1e-9)
        print(f"{strategy:10s} {f'{scan[0]:g}-{scan[1]:g}':>10s} {cost:9.1f} {r_int.scans:7d} "
              f"{r_int.interrupts:7d} {c_int:9.3f} {c_nat:9.4f} {x_int:9.0f} {x_nat:9.0f} "
              f"{c_int / max(c_nat, 1e-9):8.0f}x  {'PASS' if x_nat >= TARGET_X else 'MISS'} (>= {TARGET_X:g}x)")


if __name__ == "__main__":
    main()
