"""Host end of the bench link: one request/response transaction at a time over pyserial.

``port`` is anything :func:`serial.serial_for_url` opens: a device path (``/dev/ttyUSB0``,
the virtual controller's ``/dev/pts/N``) or a URL — ``socket://host:port`` (a serial server),
``spy://PORT?file=log.txt`` (a hex log of every byte, for debugging), ``loop://`` (the
port echoes what is written: framing self-tests; a client there sees only its own frames
and says so).

Reliability (docs/protocol.md): each command carries a 4-bit sequence number. The host
waits ``timeout_s`` for the response, retransmits the same block (same sequence number)
on a timeout or a NAK, at most ``retries`` times. The controller answers a retransmission
of a command it already executed with its cached reply, so a lost reply never executes a
command twice (an upload chunk, a press). Every failure is a :class:`BenchError`, a
:class:`UserError` with one line naming the port.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

import serial

from shapegen.errors import UserError
from shapegen.bench import protocol as P


class BenchError(UserError):
    """A bench-link failure (exit status 2, one line)."""


class NoAnswer(BenchError):
    pass


class NakError(BenchError):
    pass


class CrcError(BenchError):
    pass


class VersionMismatch(BenchError):
    pass


class Refused(BenchError):
    """The controller executed the command and refused it (a result code other than OK)."""

    def __init__(self, message: str, result: int):
        super().__init__(message)
        self.result = result


class ScheduleRefused(Refused):
    """The controller refused a schedule upload or commit; nothing of it was committed and the
    schedule (or table) in use before stays. ``table``: the table the refusal concerns
    (0 the fallback, i segment i), or None."""

    def __init__(self, message: str, result: int, table: int | None):
        super().__init__(message, result)
        self.table = table


@dataclass
class LinkStats:
    frames_sent: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    retransmissions: int = 0
    naks: int = 0
    bad_frames: int = 0


def open_port(port: str, baud: int = 115200, option: str = "port") -> serial.SerialBase:
    """Open a device path or pyserial URL; a port that cannot be opened is a UserError."""
    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=2.0)
    except (serial.SerialException, ValueError, OSError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        raise BenchError(f"{option}: cannot open {port!r} ({reason})", param=option) from None


class BenchClient:
    """A session with one bench controller.

    Parameters
    ----------
    port : str
        Device path or pyserial URL.
    baud : int
        UART rate (8N1), 115200 by default.
    timeout_s : float
        How long to wait for each response before retransmitting.
    retries : int
        Retransmissions per command before giving up.
    """

    COMMIT_TIMEOUT_S = 3.0     # commit writes the EEPROM (tens of ms per 16-byte row on the target)

    def __init__(self, port: str, baud: int = 115200, timeout_s: float = 0.25, retries: int = 4,
                 serial_port: serial.SerialBase | None = None):
        self.port_name = port
        self.baud = baud
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.ser = serial_port if serial_port is not None else open_port(port, baud)
        self.seq = 0
        self.decoder = P.FrameDecoder()
        self.stats = LinkStats()
        self.identity: P.Identity | None = None

    # -- plumbing -----------------------------------------------------------------------

    def close(self) -> None:
        try:
            self.ser.close()
        except Exception:  # noqa: BLE001 - closing a dead port must not mask the real error
            pass

    def __enter__(self) -> "BenchClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _write(self, data: bytes) -> None:
        try:
            self.ser.write(data)
            self.ser.flush()
        except (serial.SerialException, OSError) as exc:
            raise BenchError(f"port: writing to {self.port_name!r} failed ({exc})", param="port") from None
        self.stats.bytes_sent += len(data)
        self.stats.frames_sent += 1

    def _read_frames(self, deadline: float) -> list[P.Frame]:
        """Whatever complete frames arrive before ``deadline`` (returns as soon as any do)."""
        while True:
            try:
                waiting = self.ser.in_waiting
                data = self.ser.read(waiting) if waiting else b""
            except (serial.SerialException, OSError) as exc:
                raise BenchError(f"port: reading from {self.port_name!r} failed ({exc})", param="port") from None
            if data:
                self.stats.bytes_received += len(data)
                errors_before = self.decoder.errors
                frames = self.decoder.feed(data)
                self.stats.bad_frames += self.decoder.errors - errors_before
                if frames:
                    return frames
            now = time.monotonic()
            if now >= deadline:
                return []
            time.sleep(min(0.0005, deadline - now))

    def transact(self, op: int, args: bytes = b"", timeout_s: float | None = None) -> tuple[int, bytes]:
        """Send one command and return ``(result, data)`` of its response."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        name = P.Op(op).name.lower() if op in P.Op._value2member_map_ else f"0x{op:02x}"
        try:
            self.ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self.decoder.reset()
        naks = echoes = 0
        last_nak = None
        bad_before = self.stats.bad_frames
        for attempt in range(self.retries + 1):
            block = P.encode_command(self.seq, op, args)
            if attempt:
                self.stats.retransmissions += 1
            self._write(block)
            deadline = time.monotonic() + timeout_s
            resend = False
            while not resend:
                frames = self._read_frames(deadline)
                if not frames:
                    break                                   # timeout: retransmit
                for f in frames:
                    if f.is_response and f.payload[0] == (op | P.RESPONSE_BIT) \
                            and f.seq == ((self.seq + 1) & P.SEQ_MASK):
                        self.seq = (self.seq + 1) & P.SEQ_MASK
                        return f.payload[1], f.payload[2:]
                    if f.is_nak:
                        naks += 1
                        self.stats.naks += 1
                        last_nak = f
                        # The controller expects f.seq. seq + 1 means it executed this command
                        # already (the reply was lost): resend unchanged and get the cached
                        # reply. Anything else: it did not, so adopt its number.
                        # REUSED: our number was its last command's and this block is not
                        # that command (not executed): renumber.
                        if f.seq != ((self.seq + 1) & P.SEQ_MASK) or \
                                f.payload[1:2] == bytes([P.NakReason.REUSED]):
                            self.seq = f.seq
                        resend = True
                        break
                    if f.payload[:1] == bytes([op]) and f.payload == bytes([op]) + args:
                        echoes += 1                          # our own block came back
                    # anything else: a stale reply to an earlier attempt; ignore it
        if echoes and not naks:
            raise NoAnswer(f"port: {self.port_name!r} echoes the host's own frames back "
                           f"(a loopback such as loop://?); no bench controller answered {name}", param="port")
        if naks:
            reason = "bad frame" if last_nak is not None and last_nak.payload[1:2] == bytes(
                [P.NakReason.FRAME]) else "unexpected sequence number"
            raise NakError(f"port: the controller on {self.port_name!r} NAKed {name} "
                           f"{naks} times ({reason}); the link is noisy or another host is talking", param="port")
        if self.stats.bad_frames > bad_before:
            raise CrcError(f"port: replies from {self.port_name!r} fail their CRC "
                           f"({self.stats.bad_frames - bad_before} corrupt frames): check the baud "
                           f"rate ({self.baud}) and the wiring", param="port")
        raise NoAnswer(f"port: no answer from {self.port_name!r} to {name} after "
                       f"{self.retries + 1} attempts of {timeout_s:g} s (is the controller "
                       f"powered and running the bench firmware, at {self.baud} baud?)", param="port")

    def command(self, op: int, args: bytes = b"", timeout_s: float | None = None,
                allow: tuple[int, ...] = (P.Result.OK,)) -> bytes:
        """:meth:`transact`, then a refusal (result not in ``allow``) is a :class:`Refused`."""
        result, data = self.transact(op, args, timeout_s)
        if result not in allow:
            text = P.RESULT_TEXT.get(result, f"result code {result}")
            raise Refused(f"{P.Op(op).name.lower()}: refused by the controller: {text}", result)
        return data

    # -- what the controller says is data from outside: checked field by field ------------

    def _nonsense(self, what: str, detail: str) -> BenchError:
        return BenchError(f"port: the controller on {self.port_name!r} sent a {what} reply "
                          f"that makes no sense ({detail}); a broken or foreign controller", param="port")

    def _fields(self, what: str, layout: struct.Struct, data: bytes, extra: int = 0) -> tuple:
        """``layout`` unpacked from ``data``, which must hold it plus ``extra`` bytes."""
        if len(data) < layout.size + extra:
            raise self._nonsense(what, f"{len(data)} bytes of data, at least "
                                       f"{layout.size + extra} expected")
        return layout.unpack_from(data)

    def _trace_capacity(self) -> int:
        return self.identity.trace_capacity if self.identity is not None else 0xFFFF

    def _table_capacity(self) -> int:
        return self.identity.table_capacity if self.identity is not None else 0xFFFF

    # -- commands -----------------------------------------------------------------------

    def identify(self) -> P.Identity:
        data = self.command(P.Op.IDENTIFY)
        self._fields("identify", P.IDENTIFY_REPLY, data)
        ident = P.Identity.unpack(data)
        if ident.protocol[0] != P.PROTOCOL_MAJOR:
            raise VersionMismatch(
                f"port: the controller speaks bench protocol {ident.protocol[0]}.{ident.protocol[1]}, "
                f"this shapegen speaks {P.PROTOCOL_MAJOR}.{P.PROTOCOL_MINOR}: render and flash "
                f"matching firmware", param="port")
        # tick_us scales every time the host reports and quantises to; the capacities
        # bound every read loop (a controller claiming 65 535 trace edges is not believed)
        checks = ((1 <= ident.tick_us <= P.MAX_TICK_US, f"tick_us {ident.tick_us}, not 1..{P.MAX_TICK_US}"),
                  (1 <= ident.table_capacity <= P.MAX_TABLE_CAPACITY,
                   f"table capacity {ident.table_capacity}, not 1..{P.MAX_TABLE_CAPACITY}"),
                  (1 <= ident.trace_capacity <= P.MAX_TRACE_CAPACITY,
                   f"trace capacity {ident.trace_capacity}, not 1..{P.MAX_TRACE_CAPACITY}"),
                  (P.MIN_BLOCK <= ident.max_block <= P.MAX_BLOCK,
                   f"max block {ident.max_block}, not {P.MIN_BLOCK}..{P.MAX_BLOCK}"),
                  (1 <= ident.active_count <= ident.table_capacity,
                   f"active table of {ident.active_count} toggles, capacity {ident.table_capacity}"))
        for ok, detail in checks:
            if not ok:
                raise self._nonsense("identify", detail)
        self.identity = ident
        return ident

    def status(self) -> P.Status:
        data = self.command(P.Op.STATUS)
        self._fields("status", P.STATUS_REPLY, data)
        st = P.Status.unpack(data)
        if not isinstance(st.state, P.State):
            raise self._nonsense("status", f"state {st.state}, not 0..{max(P.State)}")
        if st.outputs & ~(P.OUT_RUN | P.OUT_DIR_FWD | P.OUT_DIR_REV):
            raise self._nonsense("status", f"output bits 0x{st.outputs:02X}")
        if (st.outputs & P.OUT_DIR_FWD) and (st.outputs & P.OUT_DIR_REV):
            raise self._nonsense("status", "both direction relays on")
        if st.tables and st.segment != P.SEGMENT_NONE and not (0 <= st.segment < st.tables):
            raise self._nonsense("status", f"segment {st.segment} of {st.tables} tables")
        return st

    def upload(self, ticks, commit: bool = True) -> dict:
        """Stage the table in chunks and (by default) commit it; returns the commit figures."""
        ticks = [int(t) for t in ticks]
        from shapegen.crc import table_crc
        crc = table_crc(ticks)
        self.command(P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(len(ticks), crc))
        for i in range(0, len(ticks), P.CHUNK_TICKS):
            data = self.command(P.Op.UPLOAD_CHUNK, P.chunk_args(i, ticks[i:i + P.CHUNK_TICKS]))
            (filled,) = self._fields("upload_chunk", P.UPLOAD_CHUNK_HEAD, data)
            if filled != min(i + P.CHUNK_TICKS, len(ticks)):
                raise BenchError(f"upload: the controller holds {filled} instants after chunk {i}")
        out = {"count": len(ticks), "crc": crc}
        if commit:
            c = self.commit()
            if (c["active_count"], c["active_crc"]) != (len(ticks), crc):
                raise self._nonsense("commit", f"active table {c['active_count']} toggles CRC "
                                               f"0x{c['active_crc']:04X} after committing "
                                               f"{len(ticks)} toggles CRC 0x{crc:04X}")
            out.update(c)
        return out

    def commit(self) -> dict:
        data = self.command(P.Op.COMMIT, timeout_s=max(self.COMMIT_TIMEOUT_S, self.timeout_s))
        count, crc, hold = self._fields("commit", P.COMMIT_REPLY, data)
        if hold > P.MAX_SPAN_TICKS:
            raise self._nonsense("commit", f"minimum safe hold {hold} ticks")
        return {"active_count": count, "active_crc": crc, "min_safe_hold_ticks": hold}

    def table_crc(self) -> dict:
        count, stored, computed, flags = self._fields("table_crc", P.TABLE_CRC_REPLY,
                                                      self.command(P.Op.TABLE_CRC))
        if count > self._table_capacity():
            raise self._nonsense("table_crc", f"{count} toggles, capacity {self._table_capacity()}")
        return {"count": count, "crc": stored, "computed_crc": computed, "flags": flags}

    def read_table(self) -> list[int]:
        out: list[int] = []
        while True:
            data = self.command(P.Op.TABLE_READ, struct.pack("<H", len(out)))
            index, n = self._fields("table_read", P.TABLE_READ_HEAD, data)
            if index != len(out):
                raise BenchError(f"verify: table read answered index {index} for {len(out)}")
            if n > P.TABLE_READ_CHUNK or len(out) + n > self._table_capacity():
                raise self._nonsense("table_read", f"{n} instants at index {index}, capacity "
                                                   f"{self._table_capacity()}")
            self._fields("table_read", P.TABLE_READ_HEAD, data, 4 * n)
            out += list(struct.unpack_from(f"<{n}I", data, P.TABLE_READ_HEAD.size))
            if n == 0:
                return out

    # -- hoist-length schedules (protocol 1.2) --------------------------------------------

    def _needs_schedule_protocol(self, what: str) -> None:
        ident = self.identity
        if ident is not None and ident.protocol[1] < P.SCHEDULE_MINOR:
            raise ScheduleRefused(f"{what}: the controller speaks bench protocol {ident.protocol[0]}."
                                  f"{ident.protocol[1]}, which has no schedule upload (1."
                                  f"{P.SCHEDULE_MINOR}); render and flash current firmware",
                                  P.Result.UNKNOWN_OPCODE, None)

    def sched_info(self) -> dict:
        """What the controller holds: ``max_tables`` (0: its firmware has no schedule),
        ``pool`` (instants over all tables), ``tables`` in use, their declared and computed
        ``crc``/``computed_crc``, ``source``, ``suspended`` (a single table was committed over
        it), ``max_age_ticks``."""
        self._needs_schedule_protocol("schedule")
        f = self._fields("sched_info", P.SCHED_INFO_REPLY, self.command(P.Op.SCHED_INFO))
        max_tables, pool, tables, crc, computed, source, suspended, max_age = f
        if tables > max_tables or (max_tables == 0) != (pool == 0) or source not in P.SCHED_SOURCES:
            raise self._nonsense("sched_info", f"{tables} tables of at most {max_tables}, pool "
                                               f"{pool}, source {source}")
        return {"max_tables": max_tables, "pool": pool, "tables": tables, "crc": crc,
                "computed_crc": computed, "source": P.SCHED_SOURCES[source],
                "suspended": bool(suspended), "max_age_ticks": max_age}

    def _sched_command(self, op: int, args: bytes = b"", timeout_s: float | None = None,
                       table: int | None = None) -> bytes:
        result, data = self.transact(op, args, timeout_s)
        if result != P.Result.OK:
            if op == P.Op.SCHED_COMMIT and len(data) >= 1 and data[0] != P.SCHED_NO_TABLE:
                table = data[0]
            text = P.RESULT_TEXT.get(result, f"result code {result}")
            where = "" if table is None else (" (the fallback table)" if table == 0
                                              else f" (segment {table})")
            raise ScheduleRefused(f"{P.Op(op).name.lower()}: refused by the controller{where}: "
                                  f"{text}; nothing was committed, the schedule in use stays",
                                  result, table)
        return data

    def upload_schedule(self, tables, commit: bool = True) -> dict:
        """Stage a whole schedule and (by default) commit it.

        ``tables``: ``[(lo_mm, hi_mm, ticks), ...]``, the fallback first (its lo, hi 0, 0),
        then the segments in order. Nothing is checked here beyond what the wire needs: the
        controller judges every table, the boundaries and both CRCs, and commits only if all
        pass (a refusal is a :class:`ScheduleRefused`)."""
        self._needs_schedule_protocol("upload")
        from shapegen.crc import table_crc
        tables = [(int(lo), int(hi), [int(t) for t in ticks]) for lo, hi, ticks in tables]
        crc = P.schedule_crc(tables)
        total = sum(len(t[2]) for t in tables)
        self._sched_command(P.Op.SCHED_BEGIN, P.SCHED_BEGIN_ARGS.pack(len(tables) & 0xFF, crc,
                                                                     total & 0xFFFF))
        used = 0
        for i, (lo, hi, ticks) in enumerate(tables):
            data = self._sched_command(P.Op.SCHED_TABLE, P.SCHED_TABLE_ARGS.pack(
                i, len(ticks) & 0xFFFF, table_crc(ticks), lo & 0xFFFFFFFF, hi & 0xFFFFFFFF), table=i)
            used += len(ticks)
            (got,) = self._fields("sched_table", struct.Struct("<H"), data)
            if got != used:
                raise self._nonsense("sched_table", f"{got} instants staged after table {i}, "
                                                    f"{used} sent")
            for k in range(0, len(ticks), P.CHUNK_TICKS):
                data = self._sched_command(P.Op.SCHED_CHUNK, P.chunk_args(k, ticks[k:k + P.CHUNK_TICKS]),
                                           table=i)
                (filled,) = self._fields("sched_chunk", P.UPLOAD_CHUNK_HEAD, data)
                if filled != min(k + P.CHUNK_TICKS, len(ticks)):
                    raise BenchError(f"upload: the controller holds {filled} instants of table {i} "
                                     f"after chunk {k}")
        out = {"tables": len(tables), "crc": crc, "instants": total}
        if commit:
            out.update(self.commit_schedule())
            if (out["committed_tables"], out["committed_crc"]) != (len(tables), crc):
                raise self._nonsense("sched_commit", f"{out['committed_tables']} tables CRC "
                                                     f"0x{out['committed_crc']:04X} after committing "
                                                     f"{len(tables)} tables CRC 0x{crc:04X}")
        return out

    def commit_schedule(self) -> dict:
        data = self._sched_command(P.Op.SCHED_COMMIT,
                                   timeout_s=max(self.COMMIT_TIMEOUT_S, self.timeout_s))
        _bad, tables, crc, used = self._fields("sched_commit", P.SCHED_COMMIT_REPLY, data)
        return {"committed_tables": tables, "committed_crc": crc, "committed_instants": used}

    def read_schedule(self, tables: int) -> list[dict]:
        """Every table of the schedule in use, read back: ``[{"table", "lo_mm", "hi_mm",
        "count", "crc", "computed_crc", "min_safe_hold_ticks", "ticks"}, ...]``."""
        out = []
        for i in range(tables):
            ticks: list[int] = []
            while True:
                data = self._sched_command(P.Op.SCHED_READ, P.SCHED_READ_ARGS.pack(i, len(ticks)), table=i)
                t, lo, hi, count, crc, computed, hold, index, k = self._fields(
                    "sched_read", P.SCHED_READ_HEAD, data)
                if t != i or index != len(ticks) or k > P.SCHED_READ_CHUNK or \
                        count > self._table_capacity() or len(ticks) + k > count:
                    raise self._nonsense("sched_read", f"table {t} index {index}, {k} of {count} "
                                                       f"instants, asked for table {i} index {len(ticks)}")
                self._fields("sched_read", P.SCHED_READ_HEAD, data, 4 * k)
                ticks += list(struct.unpack_from(f"<{k}I", data, P.SCHED_READ_HEAD.size))
                if len(ticks) == count:
                    break
                if k == 0:
                    raise self._nonsense("sched_read", f"table {i}: {len(ticks)} instants of {count}")
            out.append({"table": i, "lo_mm": lo, "hi_mm": hi, "count": count, "crc": crc,
                        "computed_crc": computed, "min_safe_hold_ticks": hold, "ticks": ticks})
        return out

    def _flags_reply(self, op: int, args: bytes = b"") -> int:
        data = self.command(op, args)
        if len(data) < 1:
            raise self._nonsense(P.Op(op).name.lower(), "no flags byte")
        return data[0]

    def arm(self, on: bool = True) -> int:
        return self._flags_reply(P.Op.ARM, bytes([1 if on else 0]))

    def press(self, direction: str = "fwd") -> int:
        return self._flags_reply(P.Op.PRESS, bytes([P.DIRECTIONS[direction]]))

    def release(self) -> int:
        return self._flags_reply(P.Op.RELEASE)

    def abort(self) -> int:
        return self._flags_reply(P.Op.ABORT)

    def trace(self, attempts: int = 3) -> dict:
        """The edges of the last maneuver: ``{"generation", "press_tick", "hold_ticks",
        "pressed", "dropped", "edges": [(ticks_from_press, bits), ...]}``; ``hold_ticks`` is
        the effective release instant from the press (None before a release)."""
        for _ in range(attempts):
            gen, count, dropped, press, release, mflags = self._fields(
                "trace_info", P.TRACE_INFO_REPLY, self.command(P.Op.TRACE_INFO))
            if count > self._trace_capacity():
                raise self._nonsense("trace_info", f"{count} edges, trace capacity "
                                                   f"{self._trace_capacity()}")
            edges: list[tuple[int, int]] = []
            consistent = True
            while len(edges) < count:
                data = self.command(P.Op.TRACE_READ, struct.pack("<H", len(edges)))
                rgen, index, n = self._fields("trace_read", P.TRACE_READ_HEAD, data)
                if rgen != gen or index != len(edges) or n == 0:
                    consistent = False     # a new maneuver started while reading
                    break
                if n > P.TRACE_CHUNK or len(edges) + n > count:
                    raise self._nonsense("trace_read", f"{n} entries at index {index} of {count}")
                self._fields("trace_read", P.TRACE_READ_HEAD, data, P.TRACE_ENTRY.size * n)
                for k in range(n):
                    tick, bits = P.TRACE_ENTRY.unpack_from(data, P.TRACE_READ_HEAD.size + k * 5)
                    # edges in time order, run only under one closed direction relay: what
                    # the VCD, the plot and the relay model take for granted
                    if bits & ~0x07 or (bits & 0x06) == 0x06 or (edges and tick < edges[-1][0]):
                        raise self._nonsense("trace_read", f"entry {len(edges)}: tick {tick}, "
                                                           f"output bits 0x{bits:02X}")
                    edges.append((tick, bits))
            if consistent:
                return {"generation": gen, "press_tick": press,
                        "hold_ticks": release if mflags & 2 else None,
                        "pressed": bool(mflags & 1), "dropped": dropped, "edges": edges}
        raise BenchError("trace: the trace kept changing while it was read (a maneuver is "
                         "starting repeatedly); read it when the controller is idle")
