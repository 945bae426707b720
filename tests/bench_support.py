"""Shared helpers of the bench-link tests (tests/test_bench_*.py)."""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np

from emulator.virtual_bench.controller import VirtualController
from shapegen.bench import protocol as P
from shapegen.bench.client import BenchClient
from shapegen.crc import table_crc
from shapegen.firmware.render import render_tree
from shapegen.firmware.table import build_table
from shapegen.shaping.document import load_shaper
from shapegen.shaping.grid import maneuver_toggles


def reference_ticks(shaper_csv, tick_us: int = 1000) -> list[int]:
    """The toggle ticks the generator renders for a shaper file (its table at ``tick_us``)."""
    t, a, m = load_shaper(shaper_csv)
    return list(build_table(t, a, m, tick_us).toggle_ticks)


def time_compressed_shaper(shaper_csv, factor: int, out_csv, tick_us: int = 1000):
    """``shaper_csv`` with every toggle time divided by ``factor`` (on the ``tick_us`` grid):
    the same number of toggles and amplitudes, a maneuver ``factor`` times shorter. The
    real-time bench tests run a maneuver on the wall clock; the link, the commit, the release
    and the trace behave the same for any table, so they need not wait out the paper's 7.8 s
    Table 4 command twice (press and release copies)."""
    t, a, _ = load_shaper(shaper_csv)
    ticks = np.round(np.asarray(t) / (tick_us * 1e-6) / factor).astype(int)
    assert np.all(np.diff(ticks) > 0), "toggles merge at this factor"
    rows = "".join(f"{amp:g},{k * tick_us * 1e-6:.6f}\n" for amp, k in zip(a, ticks))
    Path(out_csv).write_text("amplitude,time_s\n" + rows)
    return Path(out_csv)


def render(shaper_csv, out_dir, tick_us: int = 1000):
    times, amps, meta = load_shaper(shaper_csv)
    render_tree(times, amps, meta, "psoc5lp", tick_us, out_dir)
    return out_dir


UART_CONTROLLER_C = Path(__file__).with_name("drivers") / "uart_controller.c"


def build_uart_controller(fw: Path, d: Path, sanitize: bool, driver: Path = UART_CONTROLLER_C) -> Path | None:
    """The rendered firmware ``fw`` + ``driver`` (drivers/uart_controller.c; a scheduled tree:
    drivers/schedule_controller.c) as one executable in ``d``; with ``sanitize`` under
    AddressSanitizer and UBSan, where any UB aborts the process (-fno-sanitize-recover). None
    when the sanitizer runtime cannot be linked.

    ``d`` is a ``tmp_path_factory.mktemp`` directory: the executable is built once per test
    session for the same sources and flags, even across xdist workers and modules (the
    security, sanitizer and schedule tests build Table 4's and the schedule's), in the
    session's shared-fixtures directory under a lock; ``d`` keeps a copy."""
    import hashlib

    from conftest import session_dir, session_lock
    san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"] if sanitize else []
    sources = sorted(fw.glob("*.c")) + sorted((fw / "host").glob("*.c")) + [driver]
    key = hashlib.sha256(repr(san).encode())
    for where, files in (("fw", sorted(fw.glob("*.[ch]"))), ("host", sorted((fw / "host").glob("*.[ch]"))),
                         ("driver", [driver, *sorted(driver.parent.glob("*.h"))])):
        for f in files:
            key.update(f"{where}/{f.name}:{f.stat().st_size}:".encode() + f.read_bytes())
    shared = session_dir(d.parent, "shared-fixtures")
    built = shared / f"uart-controller-{key.hexdigest()[:24]}"
    with session_lock(built.with_suffix(".lock")):
        if not built.is_dir():
            tmp = shared / f"{built.name}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir()
            exe = _compile_uart_controller(fw, tmp, san, sources)
            if exe is None:
                (tmp / "link-failed").write_text("the sanitizer runtime cannot be linked\n")
            tmp.replace(built)
    if (built / "link-failed").exists():
        return None
    exe = d / "controller"
    shutil.copy2(built / "controller", exe)
    return exe


def _compile_uart_controller(fw: Path, d: Path, san: list, sources: list) -> Path | None:
    cmd = ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-g", "-O1", *san,
           f"-I{fw}", f"-I{fw / 'host'}", "-c"]
    objs = []
    for src in sources:
        obj = d / (src.stem + ".o")
        extra = ["-Dmain=sg_firmware_main"] if src.name == "main.c" else []
        proc = subprocess.run([*cmd, *extra, str(src), "-o", str(obj)], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        objs.append(obj)
    exe = d / "controller"
    proc = subprocess.run(["gcc", *san[:1], *map(str, objs), "-o", str(exe)], capture_output=True, text=True)
    if proc.returncode != 0:
        assert san, proc.stderr
        return None
    return exe


def uart_records(items) -> bytes:
    """uart_controller.c's stdin: (bytes, ticks) pairs as (u16 length, u8 ticks, bytes)."""
    return b"".join(struct.pack("<HB", len(d), t) + d for d, t in items)


def run_uart_controller(exe, eeprom, records=(), kill_after=-1, torn=0, timeout_s=120):
    """One run of a driver of build_uart_controller on the EEPROM file ``eeprom``, the power
    cut after ``kill_after`` row writes (``torn`` bytes of that row written)."""
    return subprocess.run([str(exe), str(eeprom), str(kill_after), str(torn)], input=uart_records(records),
                          capture_output=True, timeout=timeout_s)


def power_cuts(exe, base, records, rows: int, work: Path):
    """Every power cut of one commit of ``records`` over the EEPROM image ``base``: after n = 0
    … ``rows`` row writes, the last row written whole or torn (7 bytes). Yields (n, torn, the
    image after the cut), once the driver has shown that the cut really happened there (exit
    75: rows 0..n-1 landed, row n did not; 0 when the whole commit landed)."""
    for n in range(rows + 1):
        for torn in (0, 7):
            ee = work / f"cut{n}-{torn}.bin"
            shutil.copyfile(base, ee)
            proc = run_uart_controller(exe, ee, records, kill_after=n, torn=torn)
            assert proc.returncode == (75 if n < rows else 0), (n, proc.returncode, proc.stderr[-500:])
            yield n, torn, ee


def table_upload_records(ticks) -> list:
    """identify, upload_begin, the chunks, commit: the records of one table commit (a fresh
    process each time, so the session starts at seq 0)."""
    recs = [(command_frame(0, P.Op.IDENTIFY), 2),
            (command_frame(1, P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(len(ticks), table_crc(ticks))), 2)]
    seq = 2
    for i in range(0, len(ticks), P.CHUNK_TICKS):
        recs.append((command_frame(seq & 15, P.Op.UPLOAD_CHUNK, P.chunk_args(i, ticks[i:i + P.CHUNK_TICKS])), 2))
        seq += 1
    recs.append((command_frame(seq & 15, P.Op.COMMIT), 5))
    return recs


class BufferedPort:
    """The read side of a pyserial-like port over a byte buffer; a subclass fills ``buf`` (in
    ``write`` or ``in_waiting``)."""

    def __init__(self):
        self.buf = b""

    def flush(self):
        pass

    @property
    def in_waiting(self):
        return len(self.buf)

    def read(self, n):
        d, self.buf = self.buf[:n], self.buf[n:]
        return d

    def reset_input_buffer(self):
        self.buf = b""

    def close(self):
        pass


class VCSerial(BufferedPort):
    """A pyserial-like port wired straight to a VirtualController's UART: every look at the
    line advances the controller by one tick (tick ISR + main-loop pass)."""

    def __init__(self, vc: VirtualController, ticks_per_read: int = 1):
        super().__init__()
        self.vc = vc
        self.ticks_per_read = ticks_per_read
        self.drop_next_reply = 0      # fault injection: swallow the next N reply chunks

    def write(self, data):
        self.vc.receive(bytes(data))
        return len(data)

    @property
    def in_waiting(self):
        self.vc.tick(self.ticks_per_read)
        out = self.vc.transmit()
        if out and self.drop_next_reply:
            self.drop_next_reply -= 1
            out = b""
        self.buf += out
        return len(self.buf)


def client_for(vc: VirtualController, **kw) -> BenchClient:
    kw.setdefault("timeout_s", 0.05)
    return BenchClient("virtual", serial_port=VCSerial(vc), **kw)


def run_edges(edges):
    """(tick, run level) at each change of the run output, from trace entries (tick, bits)."""
    out, prev = [], 0
    for t, bits in edges:
        r = bits & P.OUT_RUN
        if r != prev:
            out.append((int(t), int(r)))
            prev = r
    return out


def ideal_run_edges(toggle_ticks, hold_ticks):
    """The ideal quantised maneuver command: press transition at 0 plus the release
    transition at ``hold_ticks`` (shapegen.shaping.grid superposition), as (tick, level) edges."""
    ticks = np.asarray(toggle_ticks, float)
    amps = np.where(np.arange(ticks.size) % 2 == 0, 1.0, -1.0)
    t, a = maneuver_toggles(ticks, amps, float(hold_ticks))
    level = np.cumsum(a)
    return [(int(round(x)), int(round(lv))) for x, lv in zip(t, level)]


def command_frame(seq: int, op: int, args: bytes = b"") -> bytes:
    return P.encode_command(seq, op, args)


def read_frames(vc: VirtualController, ticks: int = 3):
    dec = P.FrameDecoder()
    frames = []
    for _ in range(ticks):
        vc.tick(1)
        frames += dec.feed(vc.transmit())
    return frames
