"""``emulate --serve --cpu cortex-m3``: ``shapegen bench`` talks to the linked ARM image over
a pseudo-terminal (issue 12 item 3), and a main loop that never polls the bench link is a
bench timeout there while the host build answers (item 4)."""

from __future__ import annotations

import re
import shutil
import sys
import time

import pytest

from bench_support import ideal_run_edges, reference_ticks, render, time_compressed_shaper
from shapegen.firmware.build import cortexm3
from shapegen.shaping.grid import min_safe_hold
from test_bench_pty import Server, bench, wait_state

pytestmark = [pytest.mark.timeout(240),
              pytest.mark.skipif(not cortexm3.have_toolchain(), reason="arm-none-eabi-gcc not installed")]


def arm_server(fw, eeprom, *extra):
    return Server(None, None, [sys.executable, "-m", "shapegen", "emulate", "--serve", "--firmware", str(fw),
                               "--eeprom", str(eeprom), "--cpu", "cortex-m3", "--plant", "none", *extra])


@pytest.fixture(scope="module")
def fw_umei(tmp_path_factory, reference_dir):
    return render(reference_dir / "um_ei_high_0.5070hz.csv", tmp_path_factory.mktemp("fwc") / "umei")


def test_bench_upload_verify_press_release_trace_and_eeprom_against_the_arm_image(
        fw_umei, tmp_path, reference_dir):
    # Table 4's 25 toggles at a sixth of their times (bench_support.time_compressed_shaper):
    # the same chunks and edge pattern (toggles still >= 12 ticks apart), 1.3 s of wall clock
    # each way instead of 7.8 s.
    t4 = time_compressed_shaper(reference_dir / "table_4_convolved_command.csv", 6, tmp_path / "t4s.csv")
    ticks = reference_ticks(t4)
    ee = tmp_path / "ee.bin"
    srv = arm_server(fw_umei, ee)
    try:
        ident = bench(srv.port, "identify")
        assert ident["table_source"] == "compiled-in" and ident["active_table"]["count"] == 5
        up = bench(srv.port, "upload", str(t4))
        assert up["count"] == 25 and up["verified"] and up["table_source"] == "eeprom"
        assert bench(srv.port, "verify", str(t4))["ok"]
        assert bench(srv.port, "arm")["armed"]
        assert bench(srv.port, "press")["state"] == "pressed"
        time.sleep(1.6)                                     # beyond the 1.300 s safe hold
        bench(srv.port, "release")
        wait_state(srv.port, {"idle", "dead_time"}, 30)
        tr = bench(srv.port, "trace")
        hold = round(tr["hold_s"] / 1e-3)
        assert min_safe_hold(ticks) == 1300 <= hold < 7600
        got = [(e["tick"], e["level"]) for i, e in enumerate(tr["edges"])
               if e["level"] != (tr["edges"][i - 1]["level"] if i else 0)]
        assert got == ideal_run_edges(ticks, hold)
    finally:
        log = srv.stop()
    assert "the linked Cortex-M3 image" in log and "CPU PROBLEM" not in log
    srv = arm_server(fw_umei, ee)                           # power cycle: a new process
    try:
        ident = bench(srv.port, "identify")
        assert ident["table_source"] == "eeprom" and ident["active_table"]["crc"] == up["crc"]
    finally:
        srv.stop()


def test_a_main_loop_without_bench_link_poll_is_a_bench_timeout(fw_umei, tmp_path):
    fw = tmp_path / "fw"
    shutil.copytree(fw_umei, fw)
    main = (fw / "main.c").read_text()
    sabotaged = re.sub(r"\n(\s*)bench_link_poll\(&g_core\);", r"\n\1/* poll removed */", main)
    assert sabotaged != main
    (fw / "main.c").write_text(sabotaged)
    host = Server(None, None, [sys.executable, "-m", "shapegen", "emulate", "--serve", "--firmware", str(fw),
                               "--eeprom", str(tmp_path / "h.bin"), "--plant", "none"])
    try:
        # the host build runs main.c's main-loop pass (sg_app_poll) too, so it sees it as well;
        # a controller that never polls never answers, so one retransmission proves it as
        # well as the default four
        r = bench(host.port, "--retries", "1", "identify", check=False)
        assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1
        assert re.search(r"no (answer|reply|response)|timed? ?out", r.stderr, re.I), r.stderr
    finally:
        host.stop()
    srv = arm_server(fw, tmp_path / "a.bin")
    try:
        r = bench(srv.port, "--retries", "1", "identify", check=False)
        assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1
        assert re.search(r"no (answer|reply|response)|timed? ?out", r.stderr, re.I), r.stderr
    finally:
        srv.stop()


# ---- the hoist encoder of a scheduled tree on the ARM image ---------------------------------

@pytest.fixture(scope="module")
def fw_sched(tmp_path_factory, hoist_schedule):
    """The 3-segment schedule rendered by ``shapegen render --hoist-max-age-ms 35``: one ARM
    image for every test below (each runs its own serve process on its own EEPROM file). The
    file is named sched3.json and given relative, so the tree is byte for byte the
    ``psoc_schedule_tree(doc, max_age_ms=35)`` of test_bench_schedule.py and the build cache
    holds its host build once."""
    import json

    from conftest import run_cli_inprocess
    doc = hoist_schedule(3)
    d = tmp_path_factory.mktemp("fws")
    (d / "sched3.json").write_text(json.dumps(doc))
    r = run_cli_inprocess("render", "sched3.json", "--target", "psoc5lp", "--out", "fw",
                          "--hoist-max-age-ms", "35", cwd=d)
    assert r.returncode == 0, r.stderr
    return doc, d / "fw"


def _mid_lengths(doc) -> list[float]:
    """A hoisting length inside each segment of the document (segment i + 1 on the controller)."""
    return [round((lo + hi) / 2, 3) for lo, hi in (s["hoisting_length_m"] for s in doc["segments"])]


def _status_until(port, want, timeout_s: float = 20.0) -> dict:
    end = time.monotonic() + timeout_s
    while True:
        st = bench(port, "status")
        if want(st) or time.monotonic() > end:
            return st
        time.sleep(0.1)


def test_the_arm_image_reads_the_hoist_encoder_and_selects_the_segment_of_each_length(fw_sched, tmp_path):
    import subprocess
    doc, fw = fw_sched
    lengths = _mid_lengths(doc)
    assert len(lengths) == 3
    srv = Server(None, None, stdin=subprocess.PIPE,
                 argv=[sys.executable, "-m", "shapegen", "emulate", "--serve", "--firmware", str(fw),
                       "--eeprom", str(tmp_path / "ee.bin"), "--cpu", "cortex-m3", "--plant", "none",
                       "--length", str(lengths[0])])
    try:
        st = bench(srv.port, "status")
        assert (st["segment"], st["hoisting_length_m"]) == (1, lengths[0]), st
        assert st["schedule"]["segments"] == 3 and not st["schedule"]["fallback_in_use"]
        for seg, length in enumerate(lengths[1:], start=2):       # the operator console's lines
            srv.proc.stdin.write(f"hoist_mm {int(round(length * 1000))}\n")
            srv.proc.stdin.flush()
            st = _status_until(srv.port, lambda s, seg=seg: s["segment"] == seg)
            assert (st["segment"], st["hoisting_length_m"]) == (seg, length), st
        srv.proc.stdin.write("hoist_invalid\n")
        srv.proc.stdin.flush()
        st = _status_until(srv.port, lambda s: s["segment"] == 0)
        assert st["segment"] == 0 and st["schedule"]["fallback_in_use"], st
        assert st["schedule"]["fallback_reason"] == "invalid reading" and st["hoisting_length_m"] is None
        srv.proc.stdin.write(f"hoist_mm {int(round(lengths[1] * 1000))}\n")
        srv.proc.stdin.flush()
        assert _status_until(srv.port, lambda s: s["segment"] == 2)["segment"] == 2
        srv.proc.stdin.write("hoist_off\n")                        # no more frames: stale after 35 ms
        srv.proc.stdin.flush()
        st = _status_until(srv.port, lambda s: s["segment"] == 0)
        assert st["segment"] == 0 and st["schedule"]["fallback_reason"] == "stale reading", st
    finally:
        log = srv.stop()
    assert "the linked Cortex-M3 image" in log and f"{int(round(lengths[0] * 1000))} mm every tick" in log
    assert "CPU PROBLEM" not in log


@pytest.mark.parametrize("fault, reason", [("invalid", "invalid reading"), ("stale", "stale reading")])
def test_a_hoist_encoder_fault_on_the_arm_image_runs_the_fallback(fw_sched, tmp_path, fault, reason):
    doc, fw = fw_sched
    srv = arm_server(fw, tmp_path / "ee.bin", "--length", str(_mid_lengths(doc)[2]), "--hoist-fault", fault)
    try:
        from schedule_support import assert_runs_the_fallback
        assert_runs_the_fallback(bench(srv.port, "status"), reason)
    finally:
        srv.stop()


def test_the_arm_image_reports_its_compiled_in_max_age_before_and_after_a_schedule_upload(
        fw_sched, hoist_schedule, tmp_path):
    """The same C on the ARM image: identify, status and verify report the staleness limit the
    tree was rendered with (35 ms = 35 ticks); a schedule uploaded over the link keeps it; the
    encoder's silence turns the reading stale and the fallback takes over."""
    import json
    import subprocess
    doc3, fw = fw_sched
    sched2 = tmp_path / "s2.json"
    sched2.write_text(json.dumps(hoist_schedule(2)))
    length = _mid_lengths(doc3)[1]
    srv = Server(None, None, stdin=subprocess.PIPE,
                 argv=[sys.executable, "-m", "shapegen", "emulate", "--serve", "--firmware", str(fw),
                       "--eeprom", str(tmp_path / "ee.bin"), "--cpu", "cortex-m3", "--plant", "none",
                       "--length", str(length)])
    try:
        assert bench(srv.port, "identify")["schedule"]["max_age_ticks"] == 35
        st = bench(srv.port, "status")
        assert (st["segment"], st["schedule"]["max_age_ticks"], st["schedule"]["hoist_max_age_s"]) == (2, 35, 0.035)
        up = bench(srv.port, "upload", str(sched2))
        assert up["verified"] and up["segments"] == 2 and up["max_age_ticks"] == 35
        ver = bench(srv.port, "verify", str(sched2))
        assert ver["ok"] and ver["schedule"]["max_age_ticks"] == 35
        srv.proc.stdin.write("hoist_off\n")
        srv.proc.stdin.flush()
        st = _status_until(srv.port, lambda s: s["segment"] == 0)
        assert st["schedule"]["fallback_reason"] == "stale reading" and st["schedule"]["max_age_ticks"] == 35
    finally:
        log = srv.stop()
    assert "CPU PROBLEM" not in log
