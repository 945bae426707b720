"""``shapegen bench --port PORT ACTION``: talk to a bench controller (real or virtual).

Actions: ``identify``, ``upload SHAPER``, ``verify [SHAPER]``, ``arm [--off]``,
``press [--dir fwd|rev]``, ``release``, ``status``, ``trace [--vcd FILE] [--plot FILE]``,
``abort``. Every action opens the port, identifies the controller (protocol version
check, its tick and capacity), does its work and prints a summary (``--json``: one JSON
document). Link failures and refusals end with one line on stderr and exit status 2.

``upload SCHEDULE`` / ``verify SCHEDULE`` with a hoist-length schedule
(``shapegen.schedule/1``) upload and verify the whole schedule (every segment's table and the
fallback, staged and committed only when everything verifies). A bad schedule file is exit
status 2 (one line naming the file and the segment); a schedule the controller refuses is exit
status 1, one line with its reason - nothing is committed then, the schedule or table in use
stays.
"""

from __future__ import annotations

import argparse
import io
import math
import time

from shapegen.errors import UserError
from shapegen.cli.commands import _common
from shapegen.report.figures import styled

ACTIONS = ("identify", "upload", "verify", "arm", "press", "release", "status", "trace", "abort")


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="talk to a bench controller over a serial link",
                              description=__doc__.splitlines()[0])
    p.add_argument("--port", required=True, metavar="PORT",
                   help="device path or pyserial URL (socket://host:port, spy://PORT, loop://)")
    p.add_argument("--baud", type=int, default=115200, help="UART rate, 8N1 (default 115200)")
    p.add_argument("--timeout", type=float, default=0.25, metavar="S",
                   help="wait per attempt before retransmitting (default 0.25 s)")
    p.add_argument("--retries", type=int, default=4, help="retransmissions per command (default 4)")
    _common.add_standard_options(p)
    actions = p.add_subparsers(dest="action", metavar="ACTION", parser_class=type(p))
    actions.required = True

    def action(name, help_):
        a = actions.add_parser(name, help=help_)
        # --json and --config are accepted after the action too (shapegen bench --port P
        # status --json): every subcommand takes them, wherever a script puts them.
        a.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                       help="machine-readable result on stdout")
        a.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS,
                       help="crane/rig TOML file (options override it)")
        return a

    action("identify", "protocol and firmware version, tick, table capacity, active table")
    up = action("upload", "quantise SHAPER to the controller's tick, upload, commit, verify")
    up.add_argument("shaper", metavar="SHAPER", help="shaper document (JSON) or CSV amplitude,time_s, "
                                                     "or a hoist-length schedule (the whole schedule)")
    ve = action("verify", "read the active table (and schedule) back and check the CRCs (against "
                          "SHAPER or SCHEDULE if given)")
    ve.add_argument("shaper", metavar="SHAPER", nargs="?", help="expected shaper or schedule (optional)")
    ar = action("arm", "arm the bench press/release stand-ins (--off disarms)")
    ar.add_argument("--off", action="store_true", help="disarm")
    pr = action("press", "bench joystick press")
    pr.add_argument("--dir", choices=("fwd", "rev"), default="fwd", help="direction (default fwd)")
    action("release", "bench joystick release (the shaped release transition follows)")
    action("status", "state, tick count, learned maneuver time, remaining time to release")
    tr = action("trace", "output edges of the last maneuver")
    tr.add_argument("--vcd", metavar="FILE", help="write a VCD waveform (GTKWave)")
    tr.add_argument("--plot", metavar="FILE", help="write a PNG plot")
    action("abort", "run output off at once; locked out until the joystick is neutral")
    p.set_defaults(func=run)


def _validate(args) -> None:
    if args.baud <= 0:
        raise UserError(f"--baud: must be a positive number of bit/s, got {args.baud}")
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        raise UserError(f"--timeout: must be a positive number of seconds, got {args.timeout}")
    if args.retries < 0:
        raise UserError(f"--retries: must be 0 or more, got {args.retries}")
    # before talking to the controller, and so that a failing --plot never leaves the --vcd
    from shapegen.cli.commands._common import check_output_files
    check_output_files(args, ("vcd", "plot"))


def run(args) -> int:
    import sys

    from shapegen.bench import protocol as P
    from shapegen.bench.client import BenchClient, ScheduleRefused
    from shapegen.cli import emit_json
    _validate(args)
    # Read the shaper before touching the port: a bad file must not half-do anything.
    shaper = _load(args.shaper) if getattr(args, "shaper", None) else None
    with BenchClient(args.port, baud=args.baud, timeout_s=args.timeout, retries=args.retries) as client:
        t_start = time.perf_counter()
        ident = client.identify()
        tick_s = ident.tick_us * 1e-6
        name = args.action
        if isinstance(shaper, _Schedule) and name in ("upload", "verify"):
            name += "_schedule"
        handler = globals()[f"_do_{name}"]
        try:
            result, text = handler(client, ident, tick_s, shaper, args, P)
        except ScheduleRefused as exc:
            # the file was good, the controller said no: exit 1 (a bad file is 2)
            sys.stderr.write(f"shapegen bench: error: {' '.join(str(exc).split())}\n")
            return 1
        result["elapsed_s"] = round(time.perf_counter() - t_start, 6)
        result["port"] = args.port
    if args.json:
        emit_json(result)
    else:
        print(text)
    return 0


class _Schedule(dict):
    """A checked schedule document read from ``path``."""

    def __init__(self, doc: dict, path: str):
        super().__init__(doc)
        self.path = path


def _load(path: str):
    from shapegen.firmware.schedule import peek_schedule
    from shapegen.shaping.document import load_shaper
    doc = peek_schedule(path, "SCHEDULE")
    if doc is not None:
        return _Schedule(doc, str(path))
    times, amps, meta = load_shaper(path, "SHAPER")
    return times, amps, meta, str(path)


def _schedule_info(client, what: str) -> dict:
    from shapegen.bench.client import ScheduleRefused
    from shapegen.bench import protocol as P
    info = client.sched_info()
    if info["max_tables"] == 0:
        raise ScheduleRefused(f"{what}: refused by the controller: {P.RESULT_TEXT[P.Result.NO_SCHEDULE]}",
                              P.Result.NO_SCHEDULE, None)
    return info


def _schedule_tables(doc: "_Schedule", ident, info: dict) -> list:
    """The schedule quantised to the controller's tick (the rules of ``render``), as
    ``[(lo_mm, hi_mm, ticks)]`` with the fallback first; a schedule the controller cannot
    hold (more tables, more instants than its schedule memory) is a bad file here."""
    from shapegen.firmware.schedule import schedule_tables
    where = f"SCHEDULE {doc.path}"
    fallback, tables, bounds = schedule_tables(doc, ident.tick_us, ident.table_capacity,
                                               info["max_tables"], where, source=doc.path)
    out = [(0, 0, list(fallback.toggle_ticks))]
    out += [(bounds[i], bounds[i + 1], list(t.toggle_ticks)) for i, t in enumerate(tables)]
    total = 0
    for i, (_lo, _hi, ticks) in enumerate(out):
        total += len(ticks)
        if total > info["pool"]:
            name = "the fallback" if i == 0 else f"segment {i}"
            raise UserError(f"{where}: {name}: the schedule's tables hold {sum(len(t[2]) for t in out)} "
                            f"toggles together, the controller's schedule memory {info['pool']}")
    return out


def _segments_json(tables, tick_s: float, readback=None) -> list:
    rows = []
    for i, (lo, hi, ticks) in enumerate(tables):
        from shapegen.crc import table_crc
        row = {"table": i, "segment": i, "fallback": i == 0,
               "hoisting_length_m": None if i == 0 else [lo / 1000.0, hi / 1000.0],
               "count": len(ticks), "crc": table_crc(ticks), "crc_hex": f"0x{table_crc(ticks):04X}"}
        if readback is not None:
            row["min_safe_hold_s"] = readback[i]["min_safe_hold_ticks"] * tick_s
        rows.append(row)
    return rows


def _check_readback(what: str, tables, back, info) -> None:
    """Every table read back equals what was meant, and both CRCs of the schedule agree."""
    from shapegen.bench import protocol as P
    from shapegen.crc import table_crc
    for i, ((lo, hi, ticks), got) in enumerate(zip(tables, back)):
        name = "the fallback" if i == 0 else f"segment {i}"
        if (got["lo_mm"], got["hi_mm"], got["ticks"]) != (lo, hi, list(ticks)) or \
                not (got["crc"] == got["computed_crc"] == table_crc(got["ticks"])):
            raise UserError(f"{what}: {name} read back from the controller differs (CRC 0x{got['crc']:04X}, "
                            f"in memory 0x{got['computed_crc']:04X}, read back 0x{table_crc(got['ticks']):04X}, "
                            f"expected 0x{table_crc(ticks):04X})")
    expected = P.schedule_crc(tables)
    if not (info["crc"] == info["computed_crc"] == expected) or info["tables"] != len(tables):
        raise UserError(f"{what}: the controller's schedule has {info['tables']} tables, CRC "
                        f"0x{info['crc']:04X} (in memory 0x{info['computed_crc']:04X}), expected "
                        f"{len(tables)} tables, CRC 0x{expected:04X}")


def _max_age(info: dict, tick_s: float) -> dict:
    """The staleness limit of the hoist reading in force. It is compiled into the firmware
    (``render --hoist-max-age-ms``: it belongs to the encoder's wiring and frame rate, not to
    the tables), so an uploaded schedule keeps it; the controller reports it in sched_info."""
    return {"max_age_ticks": info["max_age_ticks"], "hoist_max_age_s": info["max_age_ticks"] * tick_s}


def _max_age_text(info: dict, tick_s: float) -> str:
    return (f"hoist reading max age {info['max_age_ticks']} ticks "
            f"({info['max_age_ticks'] * tick_s * 1e3:.3f} ms, compiled in)")


def _table(shaper, ident):
    from shapegen.firmware.table import build_table
    times, amps, meta, path = shaper
    return build_table(times, amps, meta, ident.tick_us, capacity=ident.table_capacity,
                       where=f"SHAPER {path}", param="the controller's tick", source=path)


def _flags(P, flags: int) -> dict:
    return {"armed": bool(flags & P.FLAG_ARMED),
            "table_source": "compiled-in" if flags & P.FLAG_TABLE_DEFAULT else
            ("eeprom" if flags & P.FLAG_TABLE_STORED else "ram (not stored)"),
            "stored_table_corrupt": bool(flags & P.FLAG_STORE_CORRUPT)}


def _do_identify(client, ident, tick_s, shaper, args, P):
    res = {"protocol": f"{ident.protocol[0]}.{ident.protocol[1]}",
           "firmware": ".".join(map(str, ident.firmware)), "name": ident.name,
           "tick_us": ident.tick_us, "table_capacity": ident.table_capacity,
           "trace_capacity": ident.trace_capacity,
           "active_table": {"count": ident.active_count, "crc": ident.active_crc,
                            "crc_hex": f"0x{ident.active_crc:04X}"},
           **_flags(P, ident.flags)}
    text = (f"{ident.name} {res['firmware']}, bench protocol {res['protocol']}, tick {ident.tick_us} us, "
            f"capacity {ident.table_capacity} toggles; active table {ident.active_count} toggles, "
            f"CRC 0x{ident.active_crc:04X} ({res['table_source']})")
    if ident.protocol[1] >= P.SCHEDULE_MINOR:
        info = client.sched_info()
        res["schedule"] = None if info["max_tables"] == 0 else {
            "max_tables": info["max_tables"], "pool": info["pool"], "tables": info["tables"],
            "segments": info["tables"] - 1, "crc": info["crc"], "crc_hex": f"0x{info['crc']:04X}",
            "source": info["source"], "suspended": info["suspended"], **_max_age(info, tick_s)}
        if res["schedule"] is not None:
            text += (f"; schedule of {info['tables'] - 1} segments + the fallback, CRC "
                     f"0x{info['crc']:04X} ({info['source']}{', suspended' if info['suspended'] else ''}), "
                     f"holds {info['max_tables']} tables / {info['pool']} toggles, {_max_age_text(info, tick_s)}")
    if res["stored_table_corrupt"]:
        text += "; WARNING: the stored table was corrupt, the compiled-in table is active"
    return res, text


def _do_upload(client, ident, tick_s, shaper, args, P):
    table = _table(shaper, ident)
    t0 = time.perf_counter()
    sent0 = client.stats.bytes_sent
    up = client.upload(table.toggle_ticks)
    crc = client.table_crc()
    elapsed = time.perf_counter() - t0
    if crc["crc"] != table.crc or crc["computed_crc"] != table.crc:
        raise UserError(f"upload: after commit the controller's active table has CRC "
                        f"0x{crc['computed_crc']:04X}, expected 0x{table.crc:04X}")
    res = {"count": table.count, "crc": table.crc, "crc_hex": f"0x{table.crc:04X}",
           "tick_us": ident.tick_us, "min_safe_hold_s": up["min_safe_hold_ticks"] * tick_s,
           "upload_and_verify_s": round(elapsed, 6),
           "bytes_sent": client.stats.bytes_sent - sent0, "retransmissions": client.stats.retransmissions,
           "verified": True, **_flags(P, crc["flags"])}
    text = (f"uploaded {table.count} toggles at {ident.tick_us} us, CRC 0x{table.crc:04X} verified, "
            f"committed ({res['table_source']}); minimum safe hold {res['min_safe_hold_s']:.3f} s; "
            f"{elapsed * 1e3:.1f} ms")
    return res, text


def _do_verify(client, ident, tick_s, shaper, args, P):
    from shapegen.crc import table_crc
    crc = client.table_crc()
    ticks = client.read_table()
    readback = table_crc(ticks)
    res = {"count": crc["count"], "crc": crc["crc"], "crc_hex": f"0x{crc['crc']:04X}",
           "computed_crc": crc["computed_crc"], "readback_crc": readback, **_flags(P, crc["flags"])}
    if not (crc["crc"] == crc["computed_crc"] == readback and len(ticks) == crc["count"]):
        raise UserError(f"verify: CRC mismatch: the controller's table declares 0x{crc['crc']:04X}, "
                        f"its memory gives 0x{crc['computed_crc']:04X}, the read-back 0x{readback:04X}")
    text = f"active table {crc['count']} toggles, CRC 0x{crc['crc']:04X} verified (memory and read-back)"
    if ident.protocol[1] >= P.SCHEDULE_MINOR:
        sched, _tables = _verify_schedule(client, tick_s)
        if sched is not None:
            res["schedule"] = sched
            text += (f"; schedule of {sched['tables'] - 1} segments + the fallback, CRC "
                     f"{sched['crc_hex']} verified"
                     + (" (suspended: this table is active at every length)" if sched["suspended"] else "")
                     + f", {_max_age_text(sched, tick_s)}")
    if shaper is not None:
        table = _table(shaper, ident)
        res["expected_crc"] = table.crc
        if table.crc != crc["crc"]:
            raise UserError(f"verify: CRC mismatch: the active table has CRC 0x{crc['crc']:04X}, "
                            f"SHAPER {args.shaper} at {ident.tick_us} us gives 0x{table.crc:04X}")
        text += f", equal to SHAPER {args.shaper}"
    res["ok"] = True
    return res, text


def _do_upload_schedule(client, ident, tick_s, doc, args, P):
    info = _schedule_info(client, "upload")
    tables = _schedule_tables(doc, ident, info)
    t0 = time.perf_counter()
    sent0 = client.stats.bytes_sent
    up = client.upload_schedule(tables)
    info = client.sched_info()
    back = client.read_schedule(info["tables"])
    _check_readback("upload", tables, back, info)
    elapsed = time.perf_counter() - t0
    res = {"schedule": True, "tables": len(tables), "segments": len(tables) - 1,
           "instants": up["instants"], "crc": up["crc"], "crc_hex": f"0x{up['crc']:04X}",
           "tick_us": ident.tick_us, "upload_and_verify_s": round(elapsed, 6),
           "bytes_sent": client.stats.bytes_sent - sent0, "retransmissions": client.stats.retransmissions,
           "verified": True, "schedule_source": info["source"], **_max_age(info, tick_s),
           "segment_tables": _segments_json(tables, tick_s, back)}
    text = (f"uploaded a schedule of {len(tables) - 1} segments + the fallback ({up['instants']} "
            f"toggles at {ident.tick_us} us), CRC 0x{up['crc']:04X}, every table verified, committed "
            f"({info['source']}); {_max_age_text(info, tick_s)}; {elapsed * 1e3:.1f} ms")
    for row in res["segment_tables"][1:]:
        lo, hi = row["hoisting_length_m"]
        text += f"\n  segment {row['table']}: {lo:.3f}-{hi:.3f} m, {row['count']} toggles, CRC {row['crc_hex']}"
    return res, text


def _verify_schedule(client, tick_s: float) -> tuple[dict | None, list]:
    """The controller's schedule read back and checked (None: it has none in use)."""
    info = client.sched_info()
    if info["max_tables"] == 0 or info["tables"] == 0:
        return None, []
    back = client.read_schedule(info["tables"])
    tables = [(t["lo_mm"], t["hi_mm"], t["ticks"]) for t in back]
    _check_readback("verify", tables, back, info)
    return {"tables": info["tables"], "crc": info["crc"], "crc_hex": f"0x{info['crc']:04X}",
            "computed_crc": info["computed_crc"], "source": info["source"],
            "suspended": info["suspended"], **_max_age(info, tick_s),
            "segment_tables": _segments_json(tables, tick_s, back)}, tables


def _do_verify_schedule(client, ident, tick_s, doc, args, P):
    info = _schedule_info(client, "verify")
    expected = _schedule_tables(doc, ident, info)
    sched, tables = _verify_schedule(client, tick_s)
    want = P.schedule_crc(expected)
    if sched is None or tables != [(lo, hi, list(t)) for lo, hi, t in expected]:
        got = "no schedule" if sched is None else f"{sched['tables']} tables, CRC {sched['crc_hex']}"
        raise UserError(f"verify: the controller's schedule ({got}) is not SCHEDULE {doc.path} at "
                        f"{ident.tick_us} us ({len(expected)} tables, CRC 0x{want:04X})")
    res = {"schedule": sched, "expected_crc": want, "ok": True}
    text = (f"schedule of {sched['tables'] - 1} segments + the fallback, CRC {sched['crc_hex']} verified "
            f"(memory and read-back, every table), equal to SCHEDULE {doc.path}; {_max_age_text(sched, tick_s)}"
            + ("; SUSPENDED: a single table committed over it is active" if sched["suspended"] else ""))
    return res, text


def _do_arm(client, ident, tick_s, shaper, args, P):
    flags = client.arm(not args.off)
    return {"armed": bool(flags & P.FLAG_ARMED), **_flags(P, flags)}, \
        ("armed" if flags & P.FLAG_ARMED else "disarmed")


def _do_press(client, ident, tick_s, shaper, args, P):
    client.press(args.dir)
    st = client.status()
    return {"direction": args.dir, **_status_dict(P, st, tick_s)}, \
        f"pressed {args.dir}: {_status_text(P, st, tick_s)}"


def _do_release(client, ident, tick_s, shaper, args, P):
    client.release()
    st = client.status()
    return _status_dict(P, st, tick_s), f"released: {_status_text(P, st, tick_s)}"


def _do_abort(client, ident, tick_s, shaper, args, P):
    client.abort()
    st = client.status()
    return _status_dict(P, st, tick_s), f"aborted: {_status_text(P, st, tick_s)}"


def _do_status(client, ident, tick_s, shaper, args, P):
    t0 = time.perf_counter()
    st = client.status()
    res = _status_dict(P, st, tick_s)
    res["round_trip_s"] = round(time.perf_counter() - t0, 6)
    text = _status_text(P, st, tick_s)
    if res["schedule"] is not None:
        # what "fresh" means in this status: one more request (status itself is unchanged, so a
        # 1.2 controller answers it as before)
        info = client.sched_info()
        res["schedule"].update(_max_age(info, tick_s))
        text += f" ({_max_age_text(info, tick_s)})"
    return res, text


def _status_dict(P, st, tick_s: float) -> dict:
    state = st.state.name.lower() if isinstance(st.state, P.State) else int(st.state)
    return {"state": state, "tick": st.now_ticks, "time_s": st.now_ticks * tick_s,
            "outputs": {"run": bool(st.outputs & P.OUT_RUN), "dir_fwd": bool(st.outputs & P.OUT_DIR_FWD),
                        "dir_rev": bool(st.outputs & P.OUT_DIR_REV)},
            "learned_hold_s": st.learned_hold_ticks * tick_s if st.learned_hold_ticks else None,
            "maneuvers_learned": st.maneuvers_learned,
            "last_hold_s": st.last_hold_ticks * tick_s if st.last_hold_ticks else None,
            # The controller's HMI figure (paper sec. 4.3) exists only while a shaped press is
            # held and a hold has been learned; the wire's 0 otherwise means "no figure", not
            # "release now".
            "remaining_to_release_s": (st.remaining_ticks * tick_s
                                       if st.learned_hold_ticks and st.state == P.State.PRESSED
                                       else None),
            "bench_press": "fwd" if st.flags & P.FLAG_BENCH_FWD else ("rev" if st.flags & P.FLAG_BENCH_REV
                                                                       else None),
            "frame_errors": st.frame_errors, "rx_overflows": st.rx_overflows, **_flags(P, st.flags),
            **_schedule_status(P, st)}


def _schedule_status(P, st) -> dict:
    """The segment the running maneuver latched (or a press takes now) and the hoist reading;
    ``segment`` 0 is the fallback; nulls when the firmware has no schedule."""
    if not st.tables:
        return {"segment": None, "hoisting_length_m": None, "schedule": None}
    valid, fresh = bool(st.hoist_flags & P.HOIST_VALID), bool(st.hoist_flags & P.HOIST_FRESH)
    reading = "valid" if valid and fresh else ("invalid" if fresh else "stale")
    suspended = st.segment == P.SEGMENT_NONE
    segment = None if suspended else st.segment
    why = None
    if segment == 0:
        why = "stale reading" if not fresh else ("invalid reading" if not valid else "outside the envelope")
    length = st.hoist_mm / 1000.0 if valid else None   # stale: the last reading, flagged
    return {"segment": segment, "hoisting_length_m": length,
            "schedule": {"segment": segment, "segments": st.tables - 1, "fallback_in_use": segment == 0,
                         "fallback_reason": why, "suspended": suspended,
                         "hoisting_length_m": length, "hoist_mm": st.hoist_mm, "hoist_reading": reading}}


def _status_text(P, st, tick_s: float) -> str:
    d = _status_dict(P, st, tick_s)
    out = "+".join(k for k, v in d["outputs"].items() if v) or "all off"
    learned = f"{d['learned_hold_s']:.3f} s" if d["learned_hold_s"] else "nothing yet"
    release = ("" if d["remaining_to_release_s"] is None
               else f", release in {d['remaining_to_release_s']:.3f} s")
    text = (f"{d['state']} at {d['time_s']:.3f} s, outputs {out}, learned hold {learned} "
            f"({d['maneuvers_learned']} maneuvers){release}{', armed' if d['armed'] else ''}")
    s = d["schedule"]
    if s is not None:
        length = "no valid reading" if s["hoisting_length_m"] is None else f"{s['hoisting_length_m']:.3f} m"
        if s["suspended"]:
            text += f"; hoist {length}, schedule suspended (a single table is active)"
        elif s["fallback_in_use"]:
            text += f"; hoist {length}, fallback table ({s['fallback_reason']})"
        else:
            text += f"; hoist {length}, segment {s['segment']} of {s['segments']}"
    return text


def _do_trace(client, ident, tick_s, shaper, args, P):
    tr = client.trace()
    edges = [{"tick": int(t), "time_s": round(t * tick_s, 9), "level": bits & P.OUT_RUN,
              "dir_fwd": (bits >> 1) & 1, "dir_rev": (bits >> 2) & 1} for t, bits in tr["edges"]]
    res = {"tick_us": ident.tick_us, "generation": tr["generation"], "press_tick": tr["press_tick"],
           "hold_s": tr["hold_ticks"] * tick_s if tr["hold_ticks"] is not None else None,
           "dropped": tr["dropped"], "edges": edges}
    if args.vcd:
        _write_vcd(args.vcd, tr["edges"], ident.tick_us)
        res["vcd"] = args.vcd
    if args.plot:
        _write_plot(args.plot, tr["edges"], tick_s, res["hold_s"])
        res["plot"] = args.plot
    n_run = sum(1 for i, e in enumerate(edges) if i == 0 or e["level"] != edges[i - 1]["level"])
    hold = f"{res['hold_s']:.3f} s" if res["hold_s"] is not None else "not released"
    text = (f"last maneuver: {len(edges)} output edges ({n_run} of the run output), hold {hold}"
            + (f", {tr['dropped']} edges dropped (ring full)" if tr["dropped"] else ""))
    for e in edges:
        text += (f"\n  {e['time_s']:10.3f} s  run={e['level']} fwd={e['dir_fwd']} rev={e['dir_rev']}")
    return res, text


def _write_vcd(path: str, edges, tick_us: int) -> None:
    from vcd import VCDWriter

    from shapegen.fileio import write_text_atomic
    buf = io.StringIO()
    with VCDWriter(buf, timescale="1 us", date="today", version="shapegen bench trace") as w:
        sig = {name: w.register_var("controller", name, "wire", size=1, init=0)
               for name in ("run", "dir_fwd", "dir_rev")}
        for t, bits in edges:
            for k, name in enumerate(("run", "dir_fwd", "dir_rev")):
                w.change(sig[name], int(t) * tick_us, (bits >> k) & 1)
    write_text_atomic(path, buf.getvalue(), "--vcd")


@styled
def _write_plot(path: str, edges, tick_s: float, hold_s: float | None = None) -> None:
    import numpy as np

    from shapegen.report.figures import pyplot, save_png
    plt = pyplot()
    t = np.array([0.0] + [e[0] * tick_s for e in edges])
    bits = np.array([0] + [e[1] for e in edges])
    t_end = (t[-1] if t.size else 0.0) + 0.5
    fig, ax = plt.subplots(figsize=(9, 3.2))
    names = ("run", "dir fwd", "dir rev")
    for k, name in enumerate(names):
        level = (bits >> k) & 1
        off = 2.0 * (len(names) - 1 - k)
        ax.fill_between(np.append(t, t_end), off, off + 0.8 * np.append(level, level[-1]),
                        step="post", alpha=0.35)
        ax.step(np.append(t, t_end), off + 0.8 * np.append(level, level[-1]), where="post", lw=1.2)
    if hold_s is not None:
        ax.axvline(hold_s, color="k", ls="--", lw=0.8)
        ax.text(hold_s, 5.0, " release", va="top", fontsize=8)
    ax.set_yticks([2.0 * (len(names) - 1 - k) + 0.4 for k in range(len(names))], names)
    ax.set_xlabel("time from press [s]")
    ax.set_title("bench controller outputs, last maneuver")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    save_png(fig, path, "--plot")
