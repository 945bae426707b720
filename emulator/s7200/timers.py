"""S7-200 timers: TON, TONR, TOF with the update rule of their resolution.

S7-200 System Manual, timer instructions:

* resolution by number — TONR: 1 ms T0/T64, 10 ms T1–T4/T65–T68, 100 ms T5–T31/T69–T95;
  TON/TOF: 1 ms T32/T96, 10 ms T33–T36/T97–T100, 100 ms T37–T63/T101–T255;
* 1 ms timers: bit and current value are updated asynchronously to the scan, every 1 ms
  (modelled exactly and lazily: the value is the number of 1 ms time-base ticks since the start,
  so a timer started inside a millisecond may time up to 1 ms short, as the manual warns);
* 10 ms timers: updated at the beginning of each scan by the accumulated 10 ms intervals —
  constant during the scan;
* 100 ms timers: updated when their instruction executes, by the 100 ms intervals accumulated
  since the beginning of the previous scan — a timer whose instruction is not executed every
  scan loses time;
* current values stop at 32767 (TOF stops at its preset).

Times are integer nanoseconds; the time base of every resolution is aligned to t = 0.
"""

from __future__ import annotations

MAX_COUNT = 32767
_NS_PER_MS = 1_000_000


def timer_resolution_ms(number: int) -> int:
    if number in (0, 32, 64, 96):
        return 1
    if 1 <= number <= 4 or 33 <= number <= 36 or 65 <= number <= 68 or 97 <= number <= 100:
        return 10
    return 100


def timer_is_retentive(number: int) -> bool:
    """TONR numbers: T0–T31 and T64–T95."""
    return number < 32 or 64 <= number < 96


class Timer:
    """One timer's state; ``c`` is the CPU (time in ``c.t`` ns, flags ``c.dirty``/``c.timevar``)."""

    __slots__ = ("number", "res_ms", "res_ns", "retentive", "kind", "running", "val", "pt",
                 "start_idx", "bit_", "prev_en", "last_ns", "exec_scan")

    def __init__(self, number: int):
        self.number = number
        self.res_ms = timer_resolution_ms(number)
        self.res_ns = self.res_ms * _NS_PER_MS
        self.retentive = timer_is_retentive(number)
        self.kind = None            # "TON", "TONR" or "TOF": fixed by the program
        self.running = False
        self.val = 0                # value at start_idx (1 ms) / current value (10, 100 ms)
        self.pt = MAX_COUNT
        self.start_idx = 0
        self.bit_ = False
        self.prev_en = False
        self.last_ns = 0
        self.exec_scan = -1

    # -- current value ----------------------------------------------------------------------
    def _cap(self) -> int:
        return self.pt if self.kind == "TOF" else MAX_COUNT

    def value(self, c) -> int:
        if self.running:
            c.timevar = True
            if self.res_ms == 1:
                v = self.val + (c.t // _NS_PER_MS - self.start_idx)
                cap = self._cap()
                if v >= cap:
                    v = cap
                    if self.kind == "TOF":        # timed out: stops at the preset, bit off
                        self.running, self.val, self.bit_ = False, cap, False
                        c.dirty += 1
                return v
        return self.val

    def bit(self, c) -> bool:
        if self.kind == "TOF":
            if self.running:
                self.value(c)
            return self.bit_
        if self.kind in ("TON", "TONR"):
            if self.res_ms == 1 and self.running:
                return self.value(c) >= self.pt
            return self.bit_
        return False

    def _start(self, c, from_value: int) -> None:
        self.running = True
        self.val = from_value
        self.start_idx = c.t // self.res_ns
        self.last_ns = c.t
        c.dirty += 1

    def _freeze(self, c) -> None:
        """Stop timing, keeping the current value (1 ms: materialise the lazy value)."""
        if self.running:
            self.val = self.value(c)
            self.running = False
            c.dirty += 1

    def _update_bit(self) -> None:
        if self.kind == "TOF":
            if self.val >= self.pt:
                self.val, self.bit_, self.running = self.pt, False, False
        else:
            self.bit_ = self.val >= self.pt

    # -- scan-start rule (10 ms) ---------------------------------------------------------------
    def scan_start(self, c) -> None:
        if self.running and self.res_ms == 10:
            idx = c.t // self.res_ns
            n = idx - self.start_idx
            if n:
                self.start_idx = idx
                self.val = min(self._cap(), self.val + n)
                self._update_bit()
                c.dirty += 1

    def _exec_update(self, c) -> None:
        """100 ms rule: add the intervals since max(last update, start of the previous scan)."""
        if self.running and self.res_ms == 100:
            c.timevar = True
            since = max(self.last_ns, c.prev_scan_start)
            n = c.t // self.res_ns - since // self.res_ns
            self.last_ns = c.t
            if n > 0:
                self.val = min(self._cap(), self.val + n)
                self._update_bit()
                c.dirty += 1
        self.exec_scan = c.scan_no

    # -- instructions ------------------------------------------------------------------------
    def exec_ton(self, c, en: bool, pt: int) -> None:
        self.pt = pt
        if en:
            if self.running:
                self._exec_update(c)
                if self.res_ms != 1:
                    self._update_bit()
            else:                          # enabled after being off or reset: timing from 0
                self._start(c, 0)
                self.bit_ = pt <= 0
        elif self.running or self.val or self.bit_:
            self.running, self.val, self.bit_ = False, 0, False
            c.dirty += 1

    def exec_tonr(self, c, en: bool, pt: int) -> None:
        self.pt = pt
        if en:
            if not self.running:
                if self.val < MAX_COUNT:
                    self._start(c, self.val)
            else:
                self._exec_update(c)
                if self.res_ms != 1:
                    self._update_bit()
        else:
            self._freeze(c)
            self._update_bit()

    def exec_tof(self, c, en: bool, pt: int) -> None:
        self.pt = pt
        if en:
            if self.running or self.val or not self.bit_:
                self.running, self.val, self.bit_ = False, 0, True
                c.dirty += 1
        elif self.prev_en:
            self._start(c, 0)
        elif self.running:
            self._exec_update(c)
            if self.res_ms == 1:
                self.value(c)
        self.prev_en = en

    def reset(self, c) -> None:
        if self.running or self.val or self.bit_ or self.prev_en:
            self.running, self.val, self.bit_, self.prev_en = False, 0, False, False
            c.dirty += 1

    def set_value(self, c, v: int) -> None:
        """MOVW to a timer writes its current value."""
        v = max(0, min(MAX_COUNT, int(v)))
        if self.running:
            self.start_idx = c.t // self.res_ns
            self.last_ns = c.t
        if self.val != v or self.running:
            self.val = v
            c.dirty += 1


class Counter:
    """CTU / CTD counter: current value (INT, stops at 32767 / 0) and bit."""

    __slots__ = ("value", "bit", "prev_up", "prev_down")

    def __init__(self):
        self.value, self.bit, self.prev_up, self.prev_down = 0, False, False, False

    def count_up(self, c, cu: int, r: int, pv: int) -> None:
        before = (self.value, self.bit, self.prev_up)
        if r:
            self.value, self.bit = 0, False
        elif cu and not self.prev_up and self.value < MAX_COUNT:
            self.value += 1
        if not r:
            self.bit = self.value >= pv
        self.prev_up = bool(cu)
        if (self.value, self.bit, self.prev_up) != before:
            c.dirty += 1

    def count_down(self, c, cd: int, ld: int, pv: int) -> None:
        before = (self.value, self.bit, self.prev_down)
        if ld:
            self.value, self.bit = pv, False
        else:
            if cd and not self.prev_down and self.value > 0:
                self.value -= 1
            self.bit = self.value == 0
        self.prev_down = bool(cd)
        if (self.value, self.bit, self.prev_down) != before:
            c.dirty += 1

    def reset(self, c) -> None:
        if self.value or self.bit:
            self.value, self.bit = 0, False
            c.dirty += 1

    def set_value(self, c, v: int) -> None:
        if self.value != int(v):
            self.value = int(v)
            c.dirty += 1
