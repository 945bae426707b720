"""``shapegen emulate --serve --target s7-200``: the generated STL listing on the interpreter in
real time, its port 0 (the Modbus Slave library's, :mod:`.modbus_lib`) on a pseudo-terminal.

The first stdout line is ``MODBUS <path>`` (the S7-200 has no bench link); lines ``NAME 0|1``
on stdin set the physical inputs (``joy_fwd``, ``joy_rev``, ``mode``/``shaped``,
``safety``/``safety_ok``). Scans run back to back on the CPU's clock, which follows the wall
clock in steps of 1 ms; each scan lasts a time drawn from ``--scan-ms`` (default 2:4 ms,
seeded). Runs until interrupted.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from shapegen.errors import UserError

from emulator.s7200.cpu import CPU
from emulator.s7200.parser import parse
from emulator.s7200.run import DEFAULT_INITIAL, DEFAULT_IO, INPUT_NAMES, _bit, _canon
from emulator.virtual_bench.ptywire import OperatorConsole, PtyWire

STEP_S = 1e-3
DEFAULT_SCAN_MS = (2.0, 4.0)
_CONSOLE_NAMES = {"joy_fwd": "joy_fwd", "joy_rev": "joy_rev", "mode": "shaped", "safety": "safety_ok",
                  "shaped": "shaped", "safety_ok": "safety_ok"}


def _log(msg: str) -> None:
    sys.stderr.write(f"shapegen emulate --serve: {msg}\n")
    sys.stderr.flush()


class S7Controller:
    """One listing on the interpreter, with live inputs and its Modbus port."""

    def __init__(self, listing_text: str, scan_ms=DEFAULT_SCAN_MS, seed: int = 0):
        listing = parse(listing_text)
        io = dict(DEFAULT_IO)
        io.update({_canon(k): v for k, v in listing.symbols.items() if _canon(k) in DEFAULT_IO})
        self.in_bits = {n: _bit(io[n], "I", f"io_map[{n}]") for n in INPUT_NAMES}
        self.cpu = CPU(listing)
        self.port = getattr(self.cpu, "port0", None)
        if self.port is None:
            raise UserError("firmware: the listing does not call MBUS_INIT / MBUS_SLAVE "
                            "(render it with this shapegen)", param="firmware")
        self.inputs = dict(DEFAULT_INITIAL)
        for name, level in self.inputs.items():
            self.set_input(name, level)
        self.rng = np.random.default_rng(seed)
        self.scan_ns = (int(scan_ms[0] * 1e6), int(scan_ms[1] * 1e6))

    def set_input(self, name: str, level: int) -> None:
        byte, mask = self.in_bits[name]
        pi = self.cpu.mem["PI"]
        new = (pi[byte] | mask) if level else (pi[byte] & ~mask)
        if new != pi[byte]:
            pi[byte] = new
            self.cpu.input_version += 1
        self.inputs[name] = int(bool(level))

    def run_until(self, t_ns: int) -> None:
        lo, hi = self.scan_ns
        while self.cpu.t < t_ns:
            self.cpu.scan(int(self.rng.integers(lo, hi + 1)) if hi > lo else lo)

    def v_words(self, base: int, n: int) -> list[int]:
        v = self.cpu.mem["V"]
        return [int.from_bytes(v[base + 2 * i: base + 2 * i + 2], "big") for i in range(n)]


def _listing(args, stack: contextlib.ExitStack) -> tuple[str, dict]:
    from shapegen.firmware.render import load_manifest, render_tree
    firmware = getattr(args, "firmware", None)
    if firmware:
        d = Path(firmware)
        manifest = load_manifest(d, "--firmware", target="s7-200")
    else:
        shaper = getattr(args, "shaper", None)
        if not shaper:
            raise UserError("serve: give a SHAPER file or firmware DIR", param=("serve", "firmware"))
        from shapegen.shaping.grid import parse_tick_us
        from shapegen.shaping.document import load_shaper
        times, amps, meta = load_shaper(shaper)
        d = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sg-serve-s7-"))) / "fw"
        manifest = render_tree(times, amps, meta, "s7-200", parse_tick_us(getattr(args, "tick_us", None) or 1000), d)
    strategy = getattr(args, "s7_timing", None) or manifest.get("default_strategy", "interrupt")
    files = manifest.get("strategies", {})
    if strategy not in files:
        raise UserError(f"s7_timing: {strategy!r} is not one of {', '.join(files)}", param="s7_timing")
    path = d / files[strategy]
    try:
        return path.read_text(encoding="utf-8"), manifest
    except OSError as exc:
        raise UserError(f"firmware: cannot read {path} ({exc.strerror})", param="firmware") from None


def _scan_ms(text) -> tuple[float, float]:
    """``--scan-ms MIN:MAX`` (ms), as ``shapegen emulate`` reads it."""
    import math
    lo, sep, hi = str(text).partition(":")
    try:
        a, b = float(lo), float(hi if sep else lo)
    except ValueError:
        raise UserError(f"scan_ms: expected MIN:MAX in ms, got {text!r}", param="scan_ms") from None
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0 or a > b:
        raise UserError(f"scan_ms: need 0 < MIN <= MAX (ms), got {text!r}", param="scan_ms")
    return a, b


def serve(args) -> int:
    scan = _scan_ms(args.scan_ms) if getattr(args, "scan_ms", None) else DEFAULT_SCAN_MS
    with contextlib.ExitStack() as stack:
        text, manifest = _listing(args, stack)
        ctl = S7Controller(text, scan, int(getattr(args, "seed", 0) or 0))
        baud = int((manifest.get("modbus") or {}).get("baud", 115200))
        port = ctl.port
        wire = PtyWire(lambda d: port.receive(ctl.cpu.t, d), lambda: 256, port.transmit, baud, STEP_S)
        stack.callback(wire.close)
        sys.stdout.write(f"MODBUS {wire.path}\n")
        sys.stdout.flush()
        _log(f"S7-200 listing ({len(text.splitlines())} lines), scan {scan[0]:g}-{scan[1]:g} ms, "
             f"Modbus {baud} baud")
        console = OperatorConsole(sys.stdin, _log)

        def _stop(_signum, _frame):
            raise KeyboardInterrupt
        for sig in (signal.SIGTERM, signal.SIGINT):
            stack.callback(signal.signal, sig, signal.signal(sig, _stop))
        try:
            run_real_time(ctl, wire, console)
        except KeyboardInterrupt:
            _log("stopped")
    return 0


def run_real_time(ctl: S7Controller, wire: PtyWire, console=None, stop=None, on_reply=None) -> None:
    t0 = time.perf_counter()
    n = 0
    while stop is None or not stop.is_set():
        due = int((time.perf_counter() - t0) / STEP_S)
        if due - n > 2000:
            t0 += (due - n - 1) * STEP_S          # the host stalled: the PLC's time does not jump
            due = n + 1
        while n < due:
            if console is not None:
                for name, level in console.pending().items():
                    ctl.set_input(_CONSOLE_NAMES[name], level)
            wire.step()
            n += 1
            ctl.run_until(int(n * STEP_S * 1e9))
            new = wire.flush()
            if new and on_reply is not None:
                on_reply(ctl, new)
        time.sleep(max(0.0, t0 + (n + 1) * STEP_S - time.perf_counter()))
