"""``shapegen emulate --serve --target psoc5lp``: the virtual bench controller on a pseudo-terminal.

The generated firmware (main.c's start-up and tick ISR, the core, the bench link; host
build) runs in real time: one tick-ISR call per ``tick_us`` of wall-clock time, each
followed by one main-loop pass (``bench_link_poll``). The UART is a pty: bytes move between
the pty and the UART host stub at the configured baud rate (10 bits per byte, 8N1), so
the link behaves like the real 115200-baud wire, not like an infinitely fast pipe. The
EEPROM is a file, so a committed table survives a restart of this process (a "controller
reset").

The first line on stdout is ``PORT <path>``; ``shapegen bench --port <path> ...`` (or any
serial terminal) then talks to it exactly as to hardware. The second, ``MODBUS <path>``, is
the Modbus RTU slave's own UART on a second pty (docs/modbus.md), paced at the baud the tree
was rendered for. Lines ``NAME 0|1`` on stdin set the physical inputs (joy_fwd, joy_rev, mode,
safety): the machine's joystick and safety relay for a panel to watch. It runs until
interrupted.

After every maneuver the output edges go, if the emulator's models are available, through
the relay stage (:mod:`emulator.relay`) and the plant that ``--plant`` names (``lab``:
:mod:`emulator.plants.lab`, ``crane``: :mod:`emulator.plants.crane`, built from the same options
as ``shapegen emulate``; ``none``: relays only) in a worker process, and one line on stderr
reports relay operations and the residual swing: the same C, the same plant as
``shapegen emulate`` (the lab rig of the parameter file without ``--plant``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import tempfile
import time
import tty
from pathlib import Path

from shapegen.errors import UserError, as_number

from emulator.virtual_bench.ptywire import OperatorConsole, PtyWire, read_pty
from emulator.virtual_bench.controller import VirtualController, check_controller_file, check_tree

MAX_CATCH_UP_TICKS = 2000     # behind by more (a stalled host): skip ahead, count an overrun


def _log(msg: str) -> None:
    sys.stderr.write(f"shapegen emulate --serve: {msg}\n")
    sys.stderr.flush()


def _firmware_dir(args, stack: contextlib.ExitStack) -> Path:
    """The rendered tree to run: ``--firmware DIR`` as it is, or SHAPER (``--schedule
    SCHEDULE``) rendered now."""
    firmware = getattr(args, "firmware", None)
    schedule = getattr(args, "schedule", None)
    shaper = getattr(args, "shaper", None)
    if sum(1 for x in (firmware, schedule, shaper) if x) > 1:
        raise UserError("serve: give one of a SHAPER file, firmware DIR or schedule SCHEDULE",
                        param=("serve", "firmware", "schedule"))
    if firmware:
        check_tree(Path(firmware), "--firmware")
        return Path(firmware)
    if not (shaper or schedule):
        raise UserError("serve: give a SHAPER file, firmware DIR or schedule SCHEDULE",
                        param=("serve", "firmware", "schedule"))
    from shapegen.shaping.grid import parse_tick_us
    tick_us = parse_tick_us(getattr(args, "tick_us", None) or 1000)
    tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sg-serve-")))
    if schedule:
        from shapegen.firmware.render import render_schedule_tree
        from shapegen.firmware.schedule import peek_schedule
        doc = peek_schedule(schedule, "schedule")
        if doc is None:
            raise UserError(f"schedule: {schedule} is not a shapegen.schedule/1 document", param="schedule")
        render_schedule_tree(doc, "psoc5lp", tick_us, tmp / "fw", where=f"schedule {schedule}",
                             source=str(schedule))
        return tmp / "fw"
    from shapegen.firmware.render import render_tree
    from shapegen.shaping.document import load_shaper
    times, amps, meta = load_shaper(shaper)
    render_tree(times, amps, meta, "psoc5lp", tick_us, tmp / "fw")
    return tmp / "fw"


def _hoist_input(args, vc) -> str | None:
    """A scheduled tree's hoist encoder: the crane's ``--length`` (1 mm resolution) before
    every main-loop pass; ``--hoist-fault invalid`` flags every reading as the encoder's error,
    ``stale`` (or no ``--length``) delivers none, so the fallback table runs. Returns what the
    start-up line says about it."""
    if not getattr(vc, "scheduled", False):
        return None
    fault = getattr(args, "hoist_fault", None) or "none"
    if fault not in ("none", "stale", "invalid"):
        raise UserError(f"hoist_fault: must be one of none, stale, invalid, got {fault!r}", param="hoist_fault")
    console = "stdin: hoist_mm N | hoist_invalid | hoist_off"
    length = getattr(args, "length", None)
    if fault == "stale" or (length is None and fault == "none"):
        return f"hoist encoder silent (fallback table; {console})"
    mm = 0
    if length is not None:
        import math
        length_m = as_number("hoisting_length_m", length)
        if not (math.isfinite(length_m) and length_m >= 0):
            raise UserError(f"hoisting_length_m: must be a non-negative hoisting length in metres, "
                            f"got {length!r}", param="hoisting_length_m")
        mm = int(round(length_m * 1000.0))
    vc.set_hoist(mm, valid=fault == "none")
    what = "readings flagged invalid (--hoist-fault invalid)" if fault == "invalid" else f"{mm} mm every tick"
    return f"hoist encoder {what} ({console})"


def _eeprom_path(args, fw_dir: Path) -> tuple[Path, str]:
    """The file behind the virtual EEPROM and the option that names it: ``--eeprom FILE``;
    with ``--firmware DIR`` DIR/bench_eeprom.bin; for an on-the-fly render one file per
    SHAPER path in the shapegen cache, so that restarting with the same SHAPER is a
    controller reset (the committed table survives) and another SHAPER starts with an
    erased EEPROM, as a freshly flashed part."""
    explicit = getattr(args, "eeprom", None)
    if explicit:
        p = Path(explicit)
        if not p.resolve().parent.is_dir():
            raise UserError(f"eeprom: directory {p.resolve().parent} does not exist", param="eeprom")
        return p, "--eeprom"
    if getattr(args, "firmware", None) and os.access(fw_dir, os.W_OK):
        return fw_dir / "bench_eeprom.bin", "--firmware"
    import hashlib
    from shapegen.firmware.build.cache import cache_root, private_dir
    base = private_dir(cache_root() / "eeprom")      # the user's private cache, never /tmp
    key = hashlib.sha256(str(Path(getattr(args, "shaper", "") or "").resolve()).encode()).hexdigest()[:16]
    return Path(base) / f"bench_eeprom-{key}.bin", "--eeprom"


def _input_files(args, fw_dir: Path) -> list[tuple[str, Path]]:
    """Every file this command reads, with the option that names it."""
    out = []
    for name, option in (("shaper", "SHAPER"), ("schedule", "--schedule"), ("config", "--config"),
                         ("params", "--params")):
        value = getattr(args, name, None)
        if value:
            out.append((option, Path(value)))
    if getattr(args, "firmware", None):
        out += [("--firmware", p) for p in sorted(Path(fw_dir).rglob("*"))
                if p.is_file() and p.name != "bench_eeprom.bin"]
    return out


def check_eeprom_file(path: Path, option: str, args, fw_dir: Path) -> None:
    """The EEPROM file is never one of the command's inputs (``--serve s.csv --eeprom s.csv``
    would overwrite the shaper at the first commit), never a symbolic link, FIFO or device."""
    check_controller_file(path, option, "EEPROM file")
    if not path.exists():
        return
    for input_option, p in _input_files(args, fw_dir):
        try:
            same = os.path.samefile(path, p)
        except OSError:
            same = False
        if same:
            what = "SHAPER file" if input_option == "SHAPER" else f"{input_option} input"
            raise UserError(f"{option}: {path} is the {what} {p}; the virtual EEPROM must be "
                            f"a file of its own", param=option)


class _PlantMonitor:
    """Collects output edges per maneuver and hands each finished one to the relay + rig models."""

    def __init__(self, tick_s: float, models: dict | None):
        self.tick_s = tick_s
        self.edges: list[tuple[int, int]] = []
        self.start = None
        self.count = 0
        self.pool = None
        self.futures = []
        self.overruns = 0
        from concurrent.futures import ProcessPoolExecutor
        self.models = models if models is not None else default_plant_models()
        import multiprocessing
        # spawn: the worker must not inherit the pty or the loaded firmware (fork would);
        # it ignores SIGINT, so Ctrl-C in a terminal stops the server cleanly.
        self.pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_ignore_sigint)

    def on_tick(self, tick: int, bits: int, prev: int) -> None:
        """A maneuver runs from the first output leaving all-off to all-off again (the run
        output toggles under a closed direction relay, so all-off means standstill or abort)."""
        if bits == prev:
            return
        if prev == 0:
            self.start = tick
            self.edges = []
        self.edges.append((tick - self.start, bits))
        if bits == 0:
            self._finish()

    def _finish(self) -> None:
        self.count += 1
        edges, self.start = self.edges, None
        if self.pool is not None and len(edges) >= 2:
            self.futures.append((self.count, self.pool.submit(_evaluate, edges, self.tick_s,
                                                              self.models)))

    def report(self) -> None:
        for item in list(self.futures):
            n, fut = item
            if fut.done():
                self.futures.remove(item)
                try:
                    _log(f"maneuver {n}: {fut.result()}")
                except Exception as exc:  # noqa: BLE001 - the plant is an optional add-on
                    _log(f"maneuver {n}: plant evaluation failed ({exc.__class__.__name__}: {exc})")

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def default_plant_models(params_file=None) -> dict:
    """Relay and plant models of the emulator parameter file: the lab rig behind the relays.

    ``shapegen emulate --serve`` passes the models it built from its own options instead, so
    ``--plant crane --length 30 --offset 1.5 --speed 2`` means what it means for ``shapegen emulate``.
    """
    from emulator.params import load_params
    from emulator.setup import EmulationSettings, bench_models
    return bench_models(load_params(params_file), EmulationSettings(hold_s=1.0, plant="lab"))


def _evaluate(edges, tick_s: float, models: dict) -> str:
    """Worker: controller edges -> relay contacts (with the interlock) -> plant; one line.

    The residual window starts when the drive has settled after the last contact edge, as in
    :func:`emulator.run.attach_plant`, so the figure is the one ``shapegen emulate`` reports.
    """
    import numpy as np

    from emulator import relay
    t = np.array([e[0] for e in edges], float) * tick_s
    bits = np.array([e[1] for e in edges], int)
    names = ("run", "dir_fwd", "dir_rev")
    commands = {name: (t, (bits >> k) & 1) for k, name in enumerate(names)}
    relays = {"run": models["run"], "dir_fwd": models["dir"], "dir_rev": models["dir"]}
    traces = relay.simulate_relays(commands, relays, np.random.default_rng(0),
                                   interlock=("dir_fwd", "dir_rev"))
    times, levels = relay.drive_level(traces)
    ops = sum(tr.operations for tr in traces.values())
    head = f"{len(edges)} output edges over {t[-1]:.3f} s; relay operations {ops}"
    plant, window = models["plant"], models["window_s"]
    last = float(times[-1]) if len(times) else float(t[-1])
    if plant == "crane":
        from emulator.plants import crane as plant_crane
        drive = models["drive"]
        t_stop = last + drive.settle_s()
        profile = drive.profile(times, levels, t_stop + window)
        batch = plant_crane.integrate_payload(models["crane"], [profile], models["max_step_s"])
        pp_m = float(batch.residual_pp_m(np.array([t_stop]))[0])
        return f"{head}; crane residual sway {pp_m:.3f} m p-p over the {window:g} s after standstill"
    if plant == "lab":
        from emulator.plants import lab as plant_lab
        rig = models["rig"]
        settle = (10.0 * rig.mechanical_time_constant_s
                  + 10.0 * rig.armature_inductance_h / rig.armature_resistance_ohm)
        t_stop = last + settle
        resp = plant_lab.simulate_rig(rig, times, levels, t_stop + window)
        return (f"{head}; lab rig residual swing {resp.residual_pp_m(t_stop) * 1e3:.1f} mm p-p "
                f"over the {window:g} s after standstill")
    return head


def serve(args, plant_models: dict | None = None) -> int:
    """Run the virtual bench controller until interrupted (SIGINT/SIGTERM); returns 0.

    ``plant_models``: the relay and plant models each maneuver is evaluated on (keys as
    :func:`default_plant_models` returns; None: that default, the lab rig)."""
    target = getattr(args, "target", None) or "psoc5lp"
    if target == "s7-200":
        from emulator.virtual_bench.s7200 import serve as serve_s7   # Modbus only: the S7-200 has no bench link
        return serve_s7(args)
    if target != "psoc5lp":
        raise UserError(f"target: the virtual bench controller runs psoc5lp firmware, not {target!r}", param="target")
    try:
        baud = int(getattr(args, "baud", None) or 115200)
    except ValueError:
        raise UserError(f"baud: {getattr(args, 'baud')!r} is not a whole number of bit/s", param="baud") from None
    if baud <= 0:
        raise UserError(f"baud: must be a positive number of bit/s, got {baud}", param="baud")
    with contextlib.ExitStack() as stack:
        fw_dir = _firmware_dir(args, stack)
        eeprom, eeprom_option = _eeprom_path(args, fw_dir)
        check_eeprom_file(eeprom, eeprom_option, args, fw_dir)
        cpu = getattr(args, "cpu", None) or "host"
        if cpu == "cortex-m3":
            from emulator.targets.cortexm3 import Cm3BenchController
            clock = getattr(args, "cpu_clock_hz", None)
            clock_hz = 64e6 if clock is None else as_number("cpu_clock_hz", clock)
            if not 1e6 <= clock_hz <= 1e9:
                raise UserError(f"cpu_clock_hz: must be between 1e6 and 1e9 Hz, got {clock}", param="cpu_clock_hz")
            vc = Cm3BenchController(fw_dir, eeprom_path=eeprom, eeprom_param=eeprom_option, baud=baud,
                                    cpu_clock_hz=clock_hz)
        elif cpu == "host":
            vc = VirtualController(fw_dir, eeprom_path=eeprom, eeprom_option=eeprom_option)
        else:
            raise UserError(f"cpu: must be one of host, cortex-m3, got {cpu!r}", param="cpu")
        stack.callback(vc.close)
        # The physical inputs: joystick neutral, safety relay closed, mode switch as asked.
        vc.set_inputs(joy_fwd=0, joy_rev=0, safety=1, mode=0 if getattr(args, "unshaped", False) else 1)
        tick_s = vc.tick_us * 1e-6
        # Everything slow (the plant models import scipy) before PORT: once PORT is printed
        # the controller answers.
        monitor = _PlantMonitor(tick_s, plant_models)
        stack.callback(monitor.close)
        master, slave = os.openpty()
        stack.callback(os.close, master)
        stack.callback(os.close, slave)      # kept open: the pty survives clients closing it
        tty.setraw(slave)
        os.set_blocking(master, False)
        path = os.ttyname(slave)
        modbus = _modbus_wire(vc, tick_s)
        if modbus is not None:
            stack.callback(modbus.close)
        sys.stdout.write(f"PORT {path}\n" + (f"MODBUS {modbus.path}\n" if modbus else ""))
        sys.stdout.flush()
        console = OperatorConsole(sys.stdin, _log, hoist=getattr(vc, "scheduled", False))
        what = "the linked Cortex-M3 image" if cpu == "cortex-m3" else "host build"
        hoist = _hoist_input(args, vc)
        _log(f"firmware {fw_dir} ({what}), tick {vc.tick_us} us, {baud} baud, EEPROM file {eeprom}, "
             f"mode input {'unshaped' if getattr(args, 'unshaped', False) else 'shaped'}"
             + (f", {hoist}" if hoist else ""))

        def _stop(_signum, _frame):
            raise KeyboardInterrupt
        for sig in (signal.SIGTERM, signal.SIGINT):   # SIGINT too: a background job ignores it
            stack.callback(signal.signal, sig, signal.signal(sig, _stop))
        try:
            _run(vc, master, tick_s, baud, monitor, modbus, console)
        except KeyboardInterrupt:
            _log("stopped")
    return 0


# What the line in front of the controller's UART holds at most: a USB-serial adapter's
# FIFO. A pty accepts a burst as fast as a writer can make it, a 115200-baud line cannot
# carry it: what does not fit is lost (as on a real line whose sender overruns), counted,
# and reported to the firmware as a UART overrun, so that a 20 MB burst costs milliseconds
# of wire time instead of half an hour of draining.
WIRE_FIFO_BYTES = 128
PTY_READ_MAX_PER_TICK = 1 << 20   # a tick reads at most this much of a burst from the pty


class Wire:
    """The RX line between the pty and the UART: bounded, at the wire's byte rate.

    :meth:`arrive` takes what the pty delivered (keeps at most ``fifo_bytes`` in flight,
    returns how many bytes were lost); :meth:`deliver` hands the UART what the line
    carried in one tick (``bytes_per_tick`` while the host sends; idle time earns no
    credit: a real line cannot deliver a burst faster than its rate).
    """

    def __init__(self, bytes_per_tick: float, fifo_bytes: int = WIRE_FIFO_BYTES):
        self.bytes_per_tick = float(bytes_per_tick)
        self.fifo_bytes = int(fifo_bytes)
        self.pending = bytearray()
        self.credit = 0.0
        self.dropped = 0

    def arrive(self, data: bytes) -> int:
        room = max(0, self.fifo_bytes - len(self.pending))
        self.pending += data[:room]
        lost = max(0, len(data) - room)
        self.dropped += lost
        return lost

    def deliver(self, room: int) -> bytes:
        self.credit = self.credit + self.bytes_per_tick if self.pending else 0.0
        take = min(int(self.credit), len(self.pending), max(0, room))
        out = bytes(self.pending[:take])
        del self.pending[:take]
        self.credit -= take
        return out


def _read_pty(master: int) -> bytes:
    return read_pty(master, PTY_READ_MAX_PER_TICK)


def _modbus_wire(vc: VirtualController, tick_s: float):
    """The Modbus slave's pty at the baud the tree was rendered for (None: a tree without it)."""
    if not getattr(vc, "has_modbus", False):   # --cpu cortex-m3: bench UART only (one UART modelled)
        return None
    block = vc.manifest.get("modbus")
    if not block:
        return None
    return PtyWire(vc.modbus_receive, vc.modbus_rx_room, vc.modbus_transmit, int(block["baud"]), tick_s)


def _run(vc: VirtualController, master: int, tick_s: float, baud: int, monitor: _PlantMonitor,
         modbus: PtyWire | None = None, console: OperatorConsole | None = None) -> None:
    bytes_per_tick = baud / 10.0 * tick_s
    wire = Wire(bytes_per_tick)
    tx_pending = bytearray()
    tx_credit = 0.0
    t0 = time.perf_counter()
    n = 0
    prev_bits = vc.output_bits()
    next_report = 500
    reported = False
    while True:
        due = int((time.perf_counter() - t0) / tick_s)
        if due - n > MAX_CATCH_UP_TICKS:
            monitor.overruns += 1
            if modbus is not None:
                vc.modbus_add_lost_ticks(due - n - 1)
            _log(f"real time slipped by {(due - n) * tick_s:.1f} s (host stalled); ticks resume from here")
            t0 += (due - n - 1) * tick_s          # real time slipped; the controller's ticks do not
            due = n + 1
        while n < due:
            data = _read_pty(master)
            if data:
                vc.drop_rx(wire.arrive(data))
            take = wire.deliver(vc.rx_room())
            if take:
                vc.receive(take)
            if modbus is not None:
                modbus.step()
            if console is not None:
                changes = console.pending()
                hoist = changes.pop("hoist", None)
                if hoist is not None and getattr(vc, "scheduled", False):
                    vc.set_hoist(*hoist)
                if changes:
                    vc.set_inputs(**changes)
            vc.tick(1)
            n += 1
            if modbus is not None:
                modbus.flush()
            if getattr(vc, "problem", None) and not reported:
                _log(f"CPU PROBLEM: {vc.problem}")
                reported = True
            bits = vc.output_bits()
            monitor.on_tick(n, bits, prev_bits)
            prev_bits = bits
            tx_pending += vc.transmit()
            tx_credit = min(tx_credit + bytes_per_tick, 64.0) if tx_pending else 0.0
            give = min(int(tx_credit), len(tx_pending))
            if give:
                try:
                    written = os.write(master, bytes(tx_pending[:give]))
                except BlockingIOError:
                    written = 0
                del tx_pending[:written]
                tx_credit -= written
        if n >= next_report:
            monitor.report()
            next_report = n + 500
        time.sleep(max(0.0, t0 + (n + 1) * tick_s - time.perf_counter()))
