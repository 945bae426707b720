"""``shapegen bench --port PORT ACTION``: talk to a bench controller (real or virtual).

Actions: ``identify``, ``upload SHAPER``, ``verify [SHAPER]``, ``arm [--off]``,
``press [--dir fwd|rev]``, ``release``, ``status``, ``trace [--vcd FILE] [--plot FILE]``,
``abort``. Every action opens the port, identifies the controller (protocol version
check, its tick and capacity), does its work and prints a summary (``--json``: one JSON
document). Link failures and refusals end with one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import io
import math
import time

from shapegen.errors import UserError
from shapegen.cli.commands import _common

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
    up.add_argument("shaper", metavar="SHAPER", help="shaper document (JSON) or CSV amplitude,time_s")
    ve = action("verify", "read the active table back and check its CRC (against SHAPER if given)")
    ve.add_argument("shaper", metavar="SHAPER", nargs="?", help="expected shaper (optional)")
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
    from shapegen.bench import protocol as P
    from shapegen.bench.client import BenchClient
    from shapegen.cli import emit_json
    _validate(args)
    # Read the shaper before touching the port: a bad file must not half-do anything.
    shaper = _load(args.shaper) if getattr(args, "shaper", None) else None
    with BenchClient(args.port, baud=args.baud, timeout_s=args.timeout, retries=args.retries) as client:
        t_start = time.perf_counter()
        ident = client.identify()
        tick_s = ident.tick_us * 1e-6
        handler = globals()[f"_do_{args.action}"]
        result, text = handler(client, ident, tick_s, shaper, args, P)
        result["elapsed_s"] = round(time.perf_counter() - t_start, 6)
        result["port"] = args.port
    if args.json:
        emit_json(result)
    else:
        print(text)
    return 0


def _load(path: str):
    from shapegen.shaping.document import load_shaper
    times, amps, meta = load_shaper(path, "SHAPER")
    return times, amps, meta, str(path)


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
    if shaper is not None:
        table = _table(shaper, ident)
        res["expected_crc"] = table.crc
        if table.crc != crc["crc"]:
            raise UserError(f"verify: CRC mismatch: the active table has CRC 0x{crc['crc']:04X}, "
                            f"SHAPER {args.shaper} at {ident.tick_us} us gives 0x{table.crc:04X}")
        text += f", equal to SHAPER {args.shaper}"
    res["ok"] = True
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
    return res, _status_text(P, st, tick_s)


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
            "frame_errors": st.frame_errors, "rx_overflows": st.rx_overflows, **_flags(P, st.flags)}


def _status_text(P, st, tick_s: float) -> str:
    d = _status_dict(P, st, tick_s)
    out = "+".join(k for k, v in d["outputs"].items() if v) or "all off"
    learned = f"{d['learned_hold_s']:.3f} s" if d["learned_hold_s"] else "nothing yet"
    release = ("" if d["remaining_to_release_s"] is None
               else f", release in {d['remaining_to_release_s']:.3f} s")
    return (f"{d['state']} at {d['time_s']:.3f} s, outputs {out}, learned hold {learned} "
            f"({d['maneuvers_learned']} maneuvers){release}{', armed' if d['armed'] else ''}")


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


def _write_plot(path: str, edges, tick_s: float, hold_s: float | None = None) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from shapegen.fileio import write_bytes_atomic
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
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue(), "--plot")
