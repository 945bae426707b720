"""Schedule upload figures (docs/bench.md, "A hoist-length schedule"): a 3-segment schedule of
the default crane (5 %, >= 0.2 s, 1 ms) uploaded over a 2-segment one compiled in. Computed
from the protocol's byte counts at 115200 baud, measured against the virtual controller over a
real pty, and on the Cortex-M3 image (unicorn): the main-loop instructions of the commit's
checks, of the masked schedule switch (sg_schedule_poll adopting it, or refusing it during a
maneuver), of the store, and the tick ISR around it; the image sizes and the EEPROM rows.

    python benchmarks/bench_schedule_link.py [--repeats 10]
"""

from __future__ import annotations

import argparse
import json
import select
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shapegen.bench import protocol as P  # noqa: E402
from shapegen.bench.client import BenchClient  # noqa: E402
from shapegen.crc import table_crc  # noqa: E402
from shapegen.dynamics.crane import CraneParameters  # noqa: E402
from shapegen.firmware.render import render_schedule_tree  # noqa: E402
from shapegen.firmware.schedule import schedule_tables  # noqa: E402
from shapegen.shaping.schedule import design_schedule  # noqa: E402

BAUD = 115200
TICK_US = 1000


def wire_tables(doc) -> list:
    fallback, tables, bounds = schedule_tables(doc, TICK_US, 128, 16, "bench")
    return [(0, 0, list(fallback.toggle_ticks))] + \
        [(bounds[i], bounds[i + 1], list(t.toggle_ticks)) for i, t in enumerate(tables)]


# ---- computed -----------------------------------------------------------------------------

def transactions(tables) -> list[tuple[str, int, int]]:
    """(name, request bytes, response bytes) of `bench upload SCHEDULE`'s upload, commit and
    read-back: sched_begin, per table sched_table + chunks, sched_commit, sched_info,
    sched_read per 8 instants."""
    req = lambda n: 1 + P.MIN_BLOCK + 1 + n            # noqa: E731 - SYNC + block with opcode
    rsp = lambda n: P.MIN_BLOCK + 2 + n                # noqa: E731 - opcode|0x80, result, data
    out = [("sched_begin", req(P.SCHED_BEGIN_ARGS.size), rsp(P.SCHED_BEGIN_REPLY.size))]
    for i, (_lo, _hi, ticks) in enumerate(tables):
        out.append((f"sched_table[{i}]", req(P.SCHED_TABLE_ARGS.size), rsp(2)))
        for k in range(0, len(ticks), P.CHUNK_TICKS):
            out.append((f"sched_chunk[{i}:{k}]", req(2 + 4 * min(P.CHUNK_TICKS, len(ticks) - k)), rsp(2)))
    out.append(("sched_commit", req(0), rsp(P.SCHED_COMMIT_REPLY.size)))
    out.append(("sched_info", req(0), rsp(P.SCHED_INFO_REPLY.size)))
    for i, (_lo, _hi, ticks) in enumerate(tables):
        for k in range(0, len(ticks), P.SCHED_READ_CHUNK):
            n = min(P.SCHED_READ_CHUNK, len(ticks) - k)
            out.append((f"sched_read[{i}:{k}]", req(P.SCHED_READ_ARGS.size), rsp(P.SCHED_READ_HEAD.size + 4 * n)))
    return out


def eeprom_rows(tables) -> int:
    total = 12 + 12 * len(tables) + 4 * sum(len(t) for _l, _h, t in tables) + 2
    return 1 + -(-total // 16)


# ---- virtual controller over a pty -------------------------------------------------------------

def virtual(fw: Path, tables, repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([sys.executable, "-m", "shapegen", "emulate", "--serve", "--firmware", str(fw),
                                 "--eeprom", str(Path(tmp) / "ee.bin"), "--length", "12"],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
        try:
            ready, _, _ = select.select([proc.stdout], [], [], 60)
            line = proc.stdout.readline() if ready else ""
            if not line.startswith("PORT "):
                raise SystemExit(f"the virtual controller did not start: {line!r}")
            c = BenchClient(line.split()[1], baud=BAUD)
            c.identify()
            times = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                c.upload_schedule(tables)
                info = c.sched_info()
                back = c.read_schedule(info["tables"])
                times.append(time.perf_counter() - t0)
                assert [(t["lo_mm"], t["hi_mm"], t["ticks"]) for t in back] == tables
            status = c.status()
            c.close()
        finally:
            proc.terminate()
            proc.wait(10)
    return {"upload_verify_median_s": statistics.median(times), "upload_verify_max_s": max(times),
            "runs": repeats, "status_segment_at_12m": status.segment}


# ---- Cortex-M3 ------------------------------------------------------------------------------------

def cortex_m3(fw: Path, manifest: dict, tables) -> dict | None:
    from shapegen.firmware.build import cortexm3 as M
    if not M.have_toolchain():
        return None
    work = Path(tempfile.mkdtemp(prefix="sg-bench-sched-"))
    sized = M.build_image(fw, manifest, work / "size")
    img = M.build_image(fw, manifest, work / "bench", name="bench",
                        keep=("sg_tick_isr", "bench_link_poll", "sg_schedule_poll"))
    m = M.Cm3Machine(img)
    m.call("sg_app_init", max_instructions=50_000_000)
    link = M.BenchLinkDriver(m, manifest)
    link.set_inputs()
    core, sched = img.symbols["g_core"], img.symbols["g_schedule"]

    def counted(fn, *args) -> int:
        before = m.instructions
        m.call(fn, *args, max_instructions=50_000_000)
        return m.instructions - before

    def stage() -> int:
        """Everything up to sched_commit; returns the worst main-loop pass of the staging."""
        worst = link.send(P.Op.SCHED_BEGIN, P.SCHED_BEGIN_ARGS.pack(
            len(tables), P.schedule_crc(tables), sum(len(t) for _l, _h, t in tables)))
        for i, (lo, hi, ticks) in enumerate(tables):
            worst = max(worst, link.send(P.Op.SCHED_TABLE, P.SCHED_TABLE_ARGS.pack(i, len(ticks), table_crc(ticks), lo, hi)))
            for k in range(0, len(ticks), P.CHUNK_TICKS):
                worst = max(worst, link.send(P.Op.SCHED_CHUNK, P.chunk_args(k, ticks[k:k + P.CHUNK_TICKS])))
        link.replies()
        return worst

    def commit() -> tuple[int, int, int, bytes]:
        checks = link.send(P.Op.SCHED_COMMIT)                  # the poll that parses it: the checks
        switch = counted("sg_schedule_poll", sched, core)      # main.c's masked section
        store = link.poll()                                    # answer + EEPROM rows
        got = [f for f in link.replies() if f.is_response]
        return checks, switch, store, got[-1].payload

    link.send(P.Op.IDENTIFY)
    link.replies()
    idle_isr = max(link.tick() for _ in range(20))
    idle_switch = max(counted("sg_schedule_poll", sched, core) for _ in range(5))
    out = {"text_bytes": sized.text_bytes, "bss_bytes": sized.bss_bytes, "idle_tick_isr": idle_isr,
           "sg_schedule_poll_idle": idle_switch}
    # refused: a maneuver runs
    link.command(P.Op.ARM, b"\x01")
    link.command(P.Op.PRESS, b"\x00")
    for _ in range(50):
        link.tick()
    out["staging_worst_main_loop_pass"] = stage()
    checks, switch, store, reply = commit()
    assert reply[1] == P.Result.NOT_IDLE, reply
    out["refused"] = {"checks_main_loop": checks, "sg_schedule_poll": switch, "answer": store}
    link.command(P.Op.RELEASE)
    isr_worst = 0
    for _ in range(25000):
        isr_worst = max(isr_worst, link.tick())
    out["maneuver_tick_isr_worst"] = isr_worst
    # accepted at standstill (the staged schedule is kept)
    checks, switch, store, reply = commit()
    assert reply[1] == P.Result.OK, reply
    out["accepted"] = {"checks_main_loop": checks, "sg_schedule_poll": switch, "answer_and_store": store}
    out["tick_isr_after"] = max(link.tick() for _ in range(20))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    a = ap.parse_args(argv)
    crane = CraneParameters()
    up = design_schedule(crane, (10, 30), (1.295, 3.295), 0.05, 0.2, segments=3)
    compiled = design_schedule(crane, (10, 30), (1.295, 3.295), 0.05, 0.2, segments=2)
    tables = wire_tables(up)
    tx = transactions(tables)
    wire_bytes = sum(q + r for _, q, r in tx)
    with tempfile.TemporaryDirectory() as tmp:
        fw = Path(tmp) / "fw"
        manifest = render_schedule_tree(compiled, "psoc5lp", TICK_US, fw, source="compiled.json")
        res = {"tables": len(tables), "toggles": [len(t) for _l, _h, t in tables],
               "computed": {"transactions": len(tx), "wire_bytes": wire_bytes,
                            "wire_s": P.wire_seconds(wire_bytes, BAUD), "eeprom_row_writes": eeprom_rows(tables)},
               "virtual": virtual(fw, tables, a.repeats),
               "cortex_m3": cortex_m3(fw, manifest, tables)}
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
