"""``emulate --serve --cpu cortex-m3``: ``shapegen bench`` talks to the linked ARM image over
a pseudo-terminal (issue 12 item 3), and a main loop that never polls the bench link is a
bench timeout there while the host build answers (item 4)."""

from __future__ import annotations

import re
import shutil
import sys
import time

import pytest

from bench_support import ideal_run_edges, reference_ticks, render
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
    t4 = reference_dir / "table_4_convolved_command.csv"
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
        time.sleep(8.0)                                     # beyond the 7.802 s safe hold
        bench(srv.port, "release")
        wait_state(srv.port, {"idle", "dead_time"}, 30)
        tr = bench(srv.port, "trace")
        hold = round(tr["hold_s"] / 1e-3)
        assert min_safe_hold(ticks) <= hold < 14000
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
        # the host build runs main.c's main-loop pass (sg_app_poll) too, so it sees it as well
        r = bench(host.port, "identify", check=False)
        assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1
        assert re.search(r"no (answer|reply|response)|timed? ?out", r.stderr, re.I), r.stderr
    finally:
        host.stop()
    srv = arm_server(fw, tmp_path / "a.bin")
    try:
        r = bench(srv.port, "identify", check=False)
        assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1
        assert re.search(r"no (answer|reply|response)|timed? ?out", r.stderr, re.I), r.stderr
    finally:
        srv.stop()
