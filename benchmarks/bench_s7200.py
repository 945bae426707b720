"""S7-200 interpreter figures: wall time of emulated maneuvers (Table 4 at 1 ms, press held 8 s).

Run: python benchmarks/bench_s7200.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from emulator.s7200 import run_listing
from shapegen.firmware.s7200 import render_listing
from _reference import reference_dir as _reference  # noqa: E402


def main() -> None:
    data = np.loadtxt(_reference() / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    ticks = np.rint(data[:, 1] * 1000).astype(int)
    events = [(1.0, "joy_fwd", 1), (9.0, "joy_fwd", 0)]
    cases = [("interrupt", (1.0, 1.0), 0.0), ("interrupt", (8.0, 12.0), 0.0),
             ("interrupt", (1.0, 1.0), 1.0), ("scan", (8.0, 12.0), 0.0), ("scan", (1.0, 1.0), 0.0)]
    t_end = 20.0
    print(f"S7-200 interpreter, Table 4 at 1 ms, press held 8 s, {t_end:.0f} s emulated")
    print(f"{'strategy':10s} {'scan ms':>10s} {'instr us':>9s} {'scans':>7s} {'ints':>7s} "
          f"{'wall s':>8s} {'cpu s':>7s} {'x real time':>12s}")
    for strategy, scan, cost in cases:
        text = render_listing(ticks, 1000, {}, strategy)
        best, best_cpu = np.inf, np.inf
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            r = run_listing(text, events, t_end, scan_ms=scan, instruction_us=cost)
            best = min(best, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        print(f"{strategy:10s} {f'{scan[0]:g}-{scan[1]:g}':>10s} {cost:9.1f} {r.scans:7d} "
              f"{r.interrupts:7d} {best:8.3f} {best_cpu:7.3f} {t_end / best:12.0f}")


if __name__ == "__main__":
    main()
