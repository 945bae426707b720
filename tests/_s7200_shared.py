"""Shared helpers of the S7-200 tests: Table 4 ticks, rendering, the ideal maneuver command, and
the engine a test of a generated listing's behaviour runs it on."""

from __future__ import annotations

import numpy as np

from emulator.s7200 import run_listing
from shapegen.firmware.build.host import have_host_compiler
from shapegen.firmware.s7200 import render_listing
from shapegen.shaping.grid import maneuver_toggles

#: What a test of a generated listing's *behaviour* runs it on: the native engine, the one
#: ``shapegen emulate``, the Monte Carlo and the demo give users (``engine="auto"``), named
#: explicitly so that $SHAPEGEN_S7_ENGINE cannot change it; the interpreter where no host
#: compiler exists, as for users. Each distinct listing compiles once per build cache (about
#: 0.7 s of gcc) and then runs a maneuver in milliseconds, where the interpreter takes a second.
#: The interpreter's own tests, and the differential tests of tests/test_s7200_native.py and
#: test_s7200_interpreter.py, keep the Python engines on these listings.
LISTING_ENGINE = "native" if have_host_compiler() else "compiled"


def run_generated(text, input_events, t_end_s, **kw):
    """``run_listing`` on :data:`LISTING_ENGINE`."""
    result = run_listing(text, input_events, t_end_s, engine=LISTING_ENGINE, **kw)
    assert result.engine == LISTING_ENGINE, result.engine_note
    return result


class ListingCPU:
    """A generated listing on :data:`LISTING_ENGINE`, stepped in fixed scans between reads of its
    memory (the native runtime's or the interpreter's CPU: the same scan loop, bit-identical)."""

    def __init__(self, text, input_events=(), scan_ns=1_000_000):
        self.scan_ns = int(scan_ns)
        events = list(input_events)
        if LISTING_ENGINE == "native":
            from emulator.s7200 import native
            prog, note, _ = native.program(text)
            assert prog is not None, note
            self._cpu, self._native = prog.start(0, events, []), True
        else:
            from emulator.s7200.cpu import CPU
            from emulator.s7200.parser import parse
            self._cpu, self._native = CPU(parse(text), input_events=events), False

    @property
    def t(self) -> int:
        return self._cpu.t

    def run_until(self, t_ns: int) -> None:
        """Scans while the CPU's clock is before ``t_ns`` (``while cpu.t < t_ns: cpu.scan(...)``)."""
        if self.t >= t_ns:
            return
        if self._native:
            n = -(-(t_ns - self.t) // self.scan_ns) + 1
            self._cpu.run(np.full(n, self.scan_ns, dtype=np.int64), t_ns)
            assert self.t >= t_ns
        else:
            while self._cpu.t < t_ns:
                self._cpu.scan(self.scan_ns)

    def v(self) -> bytes:
        return self._cpu.memory()["V"] if self._native else bytes(self._cpu.mem["V"])


def table4_ticks(reference_dir, tick_s=1e-3):
    data = np.loadtxt(reference_dir / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    return np.rint(data[:, 1] / tick_s).astype(int), data[:, 0]


def listing(ticks, strategy, tick_us=1000, **prov):
    return render_listing([int(t) for t in ticks], tick_us, prov, strategy)


def ideal_edges(ticks, press_s, hold_s, tick_s=1e-3):
    """Edge times of the ideal quantised maneuver: press transition + release transition."""
    t = np.asarray(ticks, float) * tick_s
    amps = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)
    times, a = maneuver_toggles(t, amps, hold_s)
    return press_s + times, a


def run_edges(result, name="run"):
    return np.array([t for t, n, _ in result.edges if n == name]), \
        np.array([lv for t, n, lv in result.edges if n == name])


def level_at(result, name, t_s):
    lv = False
    for t, n, v in result.edges:
        if n == name and t <= t_s:
            lv = v
    return lv
