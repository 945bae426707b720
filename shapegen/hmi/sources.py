"""Where the operator page's figures come from: the controller's Modbus slave (the register
map of docs/modbus.md, read with pymodbus) or the bench link (shapegen's own protocol).

Both give the same view, a dict the page renders as it is:

``state``          idle | pressing | holding | releasing | lockout | fault (bench: "pressed"
                   for pressing/holding, which the bench status does not tell apart)
``learned_s``      learned hold time (0: nothing learned)
``release_cue_s``  seconds until the operator should release; ``release_now`` when it is now
``remaining_s``    seconds until the command ends (Modbus only; None otherwise)
``safety_ok``      the safety input (Modbus only; None when unknown)
``edges``          the last maneuver: press, release and standstill instants from the observed
                   state changes (Modbus), or the controller's trace of output edges (bench)

A read that fails marks the view ``connected: false`` with the reason; the poller keeps trying.
"""

from __future__ import annotations

import time

from shapegen.errors import UserError
from shapegen.firmware import modbus_map as M


class _EdgeTracker:
    """The last maneuver's instants from successive states (times relative to the press)."""

    def __init__(self):
        self.press_t = None
        self.edges: list[dict] = []
        self.prev = None

    def update(self, state: str, t: float, last_hold_s: float | None = None) -> list[dict]:
        moving = state in ("pressing", "holding", "pressed", "releasing")
        was_moving = self.prev in ("pressing", "holding", "pressed", "releasing")
        if moving and not was_moving:
            self.press_t = t
            self.edges = [{"time_s": 0.0, "event": "press"}]
        elif self.press_t is not None and state != self.prev and was_moving:
            rel = round(t - self.press_t, 3)
            if state == "releasing":
                self.edges.append({"time_s": rel, "event": "release"})
            elif state == "lockout":
                self.edges.append({"time_s": rel, "event": "lockout"})
            elif state == "idle":
                self.edges.append({"time_s": rel, "event": "standstill"})
                if last_hold_s:
                    self.edges.append({"time_s": round(last_hold_s, 3), "event": "effective release"})
                    self.edges.sort(key=lambda e: e["time_s"])
        self.prev = state
        return list(self.edges)


class ModbusSource:
    """Reads the status block (one function 03 request) with pymodbus."""

    protocol = "modbus"

    def __init__(self, port: str, slave_address: int = M.DEFAULT_SLAVE_ADDRESS,
                 baud: int = M.DEFAULT_BAUD, timeout_s: float = 0.3):
        import logging

        import serial
        try:
            from pymodbus.client import ModbusSerialClient
        except ImportError:
            raise UserError("protocol modbus: needs pymodbus (pip install 'shapegen[hmi]')", param="protocol") from None
        # pymodbus logs every failed read; the page shows them, stderr stays one line or none
        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
        try:
            serial.serial_for_url(port, baudrate=int(baud)).close()
        except (serial.SerialException, ValueError, OSError) as exc:
            raise UserError(f"port: cannot open {port} ({exc.__class__.__name__})", param="port") from None
        self.address = int(slave_address)
        self.client = ModbusSerialClient(port=port, baudrate=int(baud), timeout=timeout_s, retries=0)
        if not self.client.connect():
            raise UserError(f"port: cannot open {port}", param="port")
        self.edges = _EdgeTracker()

    def read(self) -> dict:
        r = self.client.read_holding_registers(0, count=M.STATUS_COUNT, device_id=self.address)
        t = time.time()
        if r.isError():
            code = getattr(r, "exception_code", None)
            raise IOError(f"Modbus exception {code}" if code else f"no answer ({r})")
        v = M.decode(r.registers)
        flags = set(v["flag_names"])
        return {"connected": True, "protocol": self.protocol, "t": t, "state": v["state_name"],
                "learned_s": v["learned_s"], "release_cue_s": v["release_cue"],
                "release_now": bool(v["release_now"]), "remaining_s": v["remaining_s"],
                "last_hold_s": v["last_hold_s"], "safety_ok": "safety_ok" in flags,
                "run": "run" in flags, "maneuvers": v["maneuvers"], "estops": v["estops"],
                "table_crc": v["table_crc"], "shaped": "maneuver_shaped" in flags,
                **_schedule_view(v.get("segment", M.NO_SEGMENT),
                                 *M.hoist_length_m(v.get("hoist_mm", M.NO_HOIST_READING)),
                                 bool(v.get("fallback_in_use", 0))),
                "edges": self.edges.update(v["state_name"], t, v["last_hold_s"])}

    def close(self) -> None:
        self.client.close()


def _schedule_view(segment: int, length_m: float | None, out_of_range: bool, fallback: bool) -> dict:
    """The page's hoist-schedule fields: ``segment`` (0 the fallback, 1..n; None without a
    schedule), ``hoist_length_m`` (None without a valid, fresh reading, and when the Modbus
    register cannot show it), ``hoist_out_of_range`` (the register's saturation code: 65.534 m
    or longer) and ``fallback_in_use``."""
    scheduled = segment != M.NO_SEGMENT
    return {"segment": segment if scheduled else None,
            "hoist_length_m": length_m if scheduled else None,
            "hoist_out_of_range": bool(out_of_range) if scheduled else None,
            "fallback_in_use": bool(fallback) if scheduled else None}


class BenchSource:
    """Reads ``status`` (and, after a maneuver, ``trace``) over the bench link."""

    protocol = "bench"
    _STATES = {0: "idle", 1: "idle", 2: "pressed", 3: "releasing", 4: "lockout"}

    def __init__(self, port: str, baud: int = 115200):
        from shapegen.bench.client import BenchClient
        self.client = BenchClient(port, baud=baud)
        self.identity = self.client.identify()
        self.tick_s = self.identity.tick_us * 1e-6
        self.edges = _EdgeTracker()
        self.trace_edges: list[dict] = []
        self._prev = None

    def read(self) -> dict:
        st = self.client.status()
        t = time.time()
        state = self._STATES.get(int(st.state), "fault")
        if state == "idle" and self._prev not in (None, "idle"):
            tr = self.client.trace()
            self.trace_edges = [{"time_s": round(k * self.tick_s, 3), "event": f"outputs {b:03b}"}
                                for k, b in tr["edges"]]
        self._prev = state
        cue = st.remaining_ticks * self.tick_s
        learned = st.learned_hold_ticks * self.tick_s
        return {"connected": True, "protocol": self.protocol, "t": t, "state": state,
                "learned_s": learned, "release_cue_s": cue,
                "release_now": state == "pressed" and learned > 0 and cue == 0,
                "remaining_s": None, "last_hold_s": st.last_hold_ticks * self.tick_s,
                "safety_ok": None, "run": bool(st.outputs & 1), "maneuvers": st.maneuvers_learned,
                "estops": None, "table_crc": self.identity.active_crc, "shaped": None,
                **self._schedule(st),
                "edges": self.trace_edges or self.edges.update(state, t)}

    @staticmethod
    def _schedule(st) -> dict:
        from shapegen.bench import protocol as P
        if not st.tables or st.segment is None or st.segment == P.SEGMENT_NONE:
            return _schedule_view(M.NO_SEGMENT, None, False, False)
        fresh = (st.hoist_flags or 0) & (P.HOIST_VALID | P.HOIST_FRESH) == P.HOIST_VALID | P.HOIST_FRESH
        # the bench link carries the encoder's 24 bits: every length is shown, none saturates
        return _schedule_view(st.segment, st.hoist_mm / 1000.0 if fresh else None, False, st.segment == 0)

    def close(self) -> None:
        self.client.close()


def open_source(protocol: str, port: str, slave_address: int, baud: int):
    if protocol == "modbus":
        return ModbusSource(port, slave_address, baud)
    if protocol == "bench":
        return BenchSource(port, baud)
    raise UserError(f"protocol: {protocol!r} is not modbus or bench", param="protocol")
