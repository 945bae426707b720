"""A serial line on a pseudo-terminal, paced at its baud rate, for the virtual controllers.

:class:`PtyWire` owns one pty pair: the controller side is driven once per controller tick
(:meth:`step`) and moves bytes between the pty and a UART model at ``baud / 10`` bytes per
second (8N1), both ways, so a client sees the timing of a real wire (a Modbus master's reply
time includes the bytes' time on the line). Idle time earns no credit: a line cannot deliver
a burst faster than its rate.

:class:`OperatorConsole` reads the virtual controller's physical inputs from a text stream
(stdin of ``shapegen emulate --serve``), one ``NAME LEVEL`` per line (``joy_fwd 1``,
``safety 0``, ...), so that a test or a person at the terminal can press the joystick or open
the safety input of the emulated machine while a panel watches it.
"""

from __future__ import annotations

import errno
import os
import queue
import threading
import tty


FIFO_BYTES = 256          # one whole RTU frame
READS_PER_TICK = 16       # of at most 64 KiB each: a burst is bounded per tick



def read_pty(master: int, max_bytes: int) -> bytes:
    """Everything the host has written to the pty, up to ``max_bytes`` (non-blocking; b"" when
    nothing is there or no client has the pty open)."""
    chunks, got = [], 0
    while got < max_bytes:
        try:
            data = os.read(master, 65536)
        except BlockingIOError:
            break
        except OSError as exc:
            if exc.errno != errno.EIO:         # EIO: no client has the pty open
                raise
            break
        if not data:
            break
        chunks.append(data)
        got += len(data)
    return b"".join(chunks)

class PtyWire:
    def __init__(self, receive, rx_room, transmit, baud: int, tick_s: float):
        self._receive, self._rx_room, self._transmit = receive, rx_room, transmit
        self.bytes_per_tick = baud / 10.0 * tick_s
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.rx_pending = bytearray()
        self.tx_pending = bytearray()
        self.rx_credit = self.tx_credit = 0.0
        self.dropped = 0

    def step(self) -> None:
        """Before the controller's tick: host -> controller bytes earned by one tick. The
        line holds at most FIFO_BYTES in flight (a USB-serial adapter's FIFO): a burst a pty
        accepts at memory speed but no wire could carry is lost beyond that, as on a real
        line, instead of queueing for minutes (the slave drops the mangled frame)."""
        data = read_pty(self.master, READS_PER_TICK * 65536)
        if data:
            room = max(0, FIFO_BYTES - len(self.rx_pending))
            self.rx_pending += data[:room]
            self.dropped += max(0, len(data) - room)
        self.rx_credit = self.rx_credit + self.bytes_per_tick if self.rx_pending else 0.0
        take = min(int(self.rx_credit), len(self.rx_pending), self._rx_room())
        if take > 0:
            self._receive(bytes(self.rx_pending[:take]))
            del self.rx_pending[:take]
            self.rx_credit -= take

    def flush(self) -> bytes:
        """After the controller's tick: controller -> host bytes; returns what it transmitted
        in this tick (for the callers that watch replies)."""
        new = self._transmit()
        self.tx_pending += new
        self.tx_credit = min(self.tx_credit + self.bytes_per_tick, 64.0) if self.tx_pending else 0.0
        give = min(int(self.tx_credit), len(self.tx_pending))
        if give:
            try:
                written = os.write(self.master, bytes(self.tx_pending[:give]))
            except BlockingIOError:
                written = 0
            del self.tx_pending[:written]
            self.tx_credit -= written
        return new

    def close(self) -> None:
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


INPUT_NAMES = {"joy_fwd": "joy_fwd", "joy_rev": "joy_rev", "mode": "mode", "shaped": "mode",
               "safety": "safety", "safety_ok": "safety"}


def _hoist_line(parts):
    """``hoist_mm N`` (a valid reading of N mm every tick), ``hoist_invalid`` (readings with
    the encoder's error flag), ``hoist_off`` (no readings: stale): (mm, valid) or (None, True);
    None if the line is not about the hoist encoder."""
    word = parts[0].lower()
    if word == "hoist_mm" and len(parts) == 2 and parts[1].isdigit() and int(parts[1]) <= 0xFFFFFF:
        return int(parts[1]), True
    if word == "hoist_invalid" and len(parts) == 1:
        return 0, False
    if word == "hoist_off" and len(parts) == 1:
        return None, True
    return None


class OperatorConsole:
    """Lines ``NAME LEVEL`` from ``stream`` (a reader thread), applied by :meth:`pending`;
    with ``hoist`` also the hoist encoder's lines (:func:`_hoist_line`), as ``"hoist": (mm, valid)``."""

    def __init__(self, stream, log=None, hoist: bool = False):
        self._q: queue.Queue = queue.Queue()
        self._log = log
        self._hoist = hoist          # a scheduled controller: hoist_mm / hoist_invalid / hoist_off lines
        self._stream = stream
        if stream is None:
            return
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        try:
            for line in self._stream:
                parts = line.split()
                if not parts or parts[0].startswith("#"):
                    continue
                hoist = _hoist_line(parts) if self._hoist else None
                if hoist is not None:
                    self._q.put(("hoist", hoist))
                    continue
                name = INPUT_NAMES.get(parts[0].lower())
                if name is None or len(parts) != 2 or parts[1] not in ("0", "1"):
                    if self._log:
                        self._log(f"stdin: ignored {line.strip()!r} (expected NAME 0|1, NAME one of "
                                  f"joy_fwd joy_rev mode safety)")
                    continue
                self._q.put((name, int(parts[1])))
        except (OSError, ValueError):
            return                              # stdin closed or not readable: no console

    def pending(self) -> dict:
        """Input changes that arrived since the last call (the last level per input)."""
        out = {}
        while True:
            try:
                name, level = self._q.get_nowait()
            except queue.Empty:
                return out
            out[name] = level


class RealTimeLoop:
    """A virtual PSoC controller in real time in a background thread, its Modbus UART on a
    :class:`PtyWire` (tests and benchmarks; ``emulate --serve`` has its own loop).

    ``on_reply(tick, reply_bytes)`` is called in the loop thread, in the very tick whose
    main-loop pass produced the reply, so that a caller can record the controller's ground
    truth at that instant; :meth:`call` runs a function between two ticks.
    """

    def __init__(self, vc, on_reply=None, speed: float = 1.0):
        import time
        self.vc, self.on_reply = vc, on_reply
        tick_s = vc.tick_us * 1e-6
        self.tick_s = tick_s / speed
        self.wire = PtyWire(vc.modbus_receive, vc.modbus_rx_room, vc.modbus_transmit,
                            int(vc.manifest["modbus"]["baud"]), tick_s)
        self.path = self.wire.path
        self._calls: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._time = time
        self.ticks = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = self._time.perf_counter()
        while not self._stop.is_set():
            due = int((self._time.perf_counter() - t0) / self.tick_s)
            while self.ticks < due:
                while True:
                    try:
                        fn, done, box = self._calls.get_nowait()
                    except queue.Empty:
                        break
                    try:
                        box.append(fn())
                    except BaseException as exc:  # noqa: BLE001 - handed to the caller
                        box.append(exc)
                    done.set()
                self.wire.step()
                self.vc.tick(1)
                self.ticks += 1
                new = self.wire.flush()
                if new and self.on_reply is not None:
                    self.on_reply(self.ticks, new)
            self._time.sleep(max(0.0, t0 + (self.ticks + 1) * self.tick_s - self._time.perf_counter()))

    def call(self, fn):
        """Run ``fn()`` in the loop thread between two ticks; returns its result."""
        done, box = threading.Event(), []
        self._calls.put((fn, done, box))
        if not done.wait(10.0):
            raise TimeoutError("the controller loop did not run the call")
        if isinstance(box[0], BaseException):
            raise box[0]
        return box[0]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.wire.close()
