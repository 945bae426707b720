"""End to end over a real pseudo-terminal: the virtual bench controller (generated C, real
time, 115200-baud wire model) and ``shapegen bench`` as a user runs it; plus the CLI's
one-line errors against misbehaving peers."""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from bench_support import ideal_run_edges, reference_ticks, render, time_compressed_shaper
from proc_support import spawn, stop_process
from shapegen.bench import protocol as P
from shapegen.shaping.grid import min_safe_hold

pytestmark = pytest.mark.timeout(180)
ROOT = Path(__file__).resolve().parents[1]


class Server:
    """``shapegen emulate --serve --plant lab`` in a subprocess; ``port`` from its first stdout line."""

    def __init__(self, fw_dir: Path | None, eeprom: Path | None, argv=None, stdin=None):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        argv = argv or [sys.executable, "-m", "shapegen", "emulate", "--serve", "--plant", "lab", "--firmware", str(fw_dir),
                        "--eeprom", str(eeprom)]
        self.proc = spawn(argv, stdout=subprocess.PIPE, stdin=stdin, stderr=subprocess.PIPE, text=True,
                          cwd=ROOT, env=env)
        ready, _, _ = select.select([self.proc.stdout], [], [], 60)
        line = self.proc.stdout.readline() if ready else ""
        if not line.startswith("PORT "):
            self.stop()
            raise AssertionError(f"server did not print PORT first: {line!r} {self.proc.stderr.read()}")
        self.port = line.split(None, 1)[1].strip()
        self.log = ""

    def wait_log(self, text: str, timeout_s: float) -> str:
        """Read the server's stderr (raw, unbuffered) until a line contains ``text``."""
        fd = self.proc.stderr.fileno()
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            ready, _, _ = select.select([fd], [], [], 0.2)
            if ready:
                self.log += os.read(fd, 65536).decode(errors="replace")
                for line in self.log.splitlines():
                    if text in line:
                        return line
        raise AssertionError(f"the server never logged {text!r}: {self.log!r}")

    def stop(self) -> str:
        stop_process(self.proc)
        return self.proc.stderr.read()


class _Result:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def bench(port, *args, check=True):
    """``shapegen bench --port PORT ARGS --json`` through shapegen.cli.main, in process (the
    subprocess tests below cover the real entry point; the CLI's start-up time would
    otherwise dominate the maneuver timing)."""
    import contextlib
    import io

    from shapegen.cli import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["bench", "--port", port, *args, "--json"])
    if check:
        assert rc == 0, err.getvalue()
        return json.loads(out.getvalue())
    return _Result(rc, out.getvalue(), err.getvalue())


def wait_state(port, states, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = bench(port, "status")
        if st["state"] in states:
            return st
        time.sleep(0.1)
    raise AssertionError(f"controller never reached {states}")


@pytest.fixture(scope="module")
def fw_umei(tmp_path_factory, reference_dir):
    return render(reference_dir / "um_ei_high_0.5070hz.csv", tmp_path_factory.mktemp("fwp") / "umei")


def test_identify_upload_verify_press_release_trace_over_a_pty(fw_umei, tmp_path, reference_dir):
    # Table 4's 25 toggles at a sixth of their times: the same two upload chunks and edge
    # pattern (toggles still >= 12 ticks apart), a 1.3 s safe hold instead of 7.8 s of wall
    # clock each way.
    t4 = time_compressed_shaper(reference_dir / "table_4_convolved_command.csv", 6, tmp_path / "t4s.csv")
    ticks = reference_ticks(t4)
    srv = Server(fw_umei, tmp_path / "ee.bin")
    try:
        ident = bench(srv.port, "identify")
        assert ident["protocol"] == f"{P.PROTOCOL_MAJOR}.{P.PROTOCOL_MINOR}" == "1.2" and ident["tick_us"] == 1000
        assert ident["table_source"] == "compiled-in" and ident["active_table"]["count"] == 5
        up = bench(srv.port, "upload", str(t4))
        assert up["count"] == 25 and up["verified"] and up["table_source"] == "eeprom"
        assert up["min_safe_hold_s"] == pytest.approx(min_safe_hold(ticks) * 1e-3)
        ver = bench(srv.port, "verify", str(t4))
        assert ver["ok"] and ver["crc"] == ver["readback_crc"] == up["crc"]
        assert bench(srv.port, "arm")["armed"]
        pressed = bench(srv.port, "press")
        assert pressed["outputs"]["dir_fwd"] and pressed["state"] == "pressed"
        time.sleep(1.6)                                     # beyond the 1.300 s safe hold
        bench(srv.port, "release")
        st = wait_state(srv.port, {"idle", "dead_time"}, 20)
        tr = bench(srv.port, "trace", "--vcd", str(tmp_path / "t.vcd"), "--plot", str(tmp_path / "t.png"))
        hold = round(tr["hold_s"] / 1e-3)
        # released after the 1.6 s sleep; the controller's clock may lag the wall clock a
        # little on a loaded machine (it catches up, but host events land late)
        assert min_safe_hold(ticks) == 1300 <= hold < 5600
        got = [(e["tick"], e["level"]) for i, e in enumerate(tr["edges"])
               if e["level"] != (tr["edges"][i - 1]["level"] if i else 0)]
        assert got == ideal_run_edges(ticks, hold)
        assert st["learned_hold_s"] == pytest.approx(tr["hold_s"]) and st["maneuvers_learned"] == 1
        assert (tmp_path / "t.png").read_bytes()[:4] == b"\x89PNG"
        vcd = (tmp_path / "t.vcd").read_text()
        assert "$var wire 1" in vcd and f"#{ticks[1] * 1000}" in vcd
        # the emulator's relay stage and lab rig are attached: the maneuver went through them
        line = srv.wait_log("maneuver 1:", 30)
        assert f"{len(tr['edges'])} output edges" in line and "relay operations" in line
    finally:
        srv.stop()


def test_abort_mid_sequence_and_the_table_survives_a_controller_reset(fw_umei, tmp_path, reference_dir):
    low = reference_dir / "um_ei_low_0.1160hz.csv"
    ee = tmp_path / "ee.bin"
    srv = Server(fw_umei, ee)
    try:
        up = bench(srv.port, "upload", str(low))
        bench(srv.port, "arm")
        bench(srv.port, "press", "--dir", "rev")
        time.sleep(0.2)                                     # inside the 0.822 s first pulse
        ab = bench(srv.port, "abort")
        assert ab["outputs"] == {"run": False, "dir_fwd": False, "dir_rev": False}
        assert ab["state"] in ("lockout", "dead_time", "idle") and not ab["armed"]
        tr = bench(srv.port, "trace")
        assert tr["edges"][0]["dir_rev"] == 1 and tr["edges"][-1] == {**tr["edges"][-1], "level": 0,
                                                                      "dir_rev": 0, "dir_fwd": 0}
        assert tr["edges"][-1]["time_s"] < 0.822            # cut before the pulse would end
        refused = bench(srv.port, "press", check=False)
        assert refused.returncode == 2 and "not armed" in refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1
    finally:
        srv.stop()
    srv = Server(fw_umei, ee)                               # reset: a new controller process
    try:
        ident = bench(srv.port, "identify")
        assert ident["active_table"]["crc"] == up["crc"] and ident["table_source"] == "eeprom"
    finally:
        srv.stop()


def test_shapegen_emulate_serve_renders_the_shaper_and_answers(tmp_path, reference_dir):
    shaper = reference_dir / "um_ei_high_0.5070hz.csv"
    srv = Server(None, None, [sys.executable, "-m", "shapegen", "emulate", "--serve", "--target", "psoc5lp",
                              str(shaper), "--tick-us", "1000"])
    try:
        ident = bench(srv.port, "identify")
        assert ident["active_table"]["count"] == 5 and ident["tick_us"] == 1000
        st = bench(srv.port, "status")
        assert st["state"] == "idle" and st["tick"] > 0
        srv.proc.send_signal(2)                              # SIGINT: stops cleanly
        assert srv.proc.wait(10) in (0, 130)
    finally:
        srv.stop()


# ---- the CLI against peers that misbehave ------------------------------------------------

class FakePeer:
    """A pty whose far end answers every frame with ``reply(frame) -> bytes``."""

    def __init__(self, reply):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.port = os.ttyname(self.slave)
        self.reply = reply
        self.stop_flag = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        dec = P.FrameDecoder()
        while not self.stop_flag:
            r, _, _ = select.select([self.master], [], [], 0.05)
            if r:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    continue
                for f in dec.feed(data):
                    out = self.reply(f)
                    if out:
                        os.write(self.master, out)

    def close(self):
        self.stop_flag = True
        self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)


def _identify_reply(major):
    def reply(f):
        body = P.IDENTIFY_REPLY.pack(major, 0, 0, 1, 0, 1000, 128, 264, 64, P.FLAG_TABLE_DEFAULT, 3, 0x1234)
        return P.encode_block(f.seq + 1, bytes([P.Op.IDENTIFY | 0x80, 0]) + body + b"fake")
    return reply


@pytest.mark.parametrize("name, reply, message", [
    ("silent", lambda f: b"", "no answer from"),
    ("nak", lambda f: P.encode_block(f.seq, bytes([P.NAK_CODE, P.NakReason.FRAME])), "NAKed identify"),
    ("crc", lambda f: bytearray(P.encode_block(f.seq + 1, bytes([0x81, 0]) + bytes(30)))[:-3] + b"\0\0\x7e",
     "fail their CRC"),
    ("version", _identify_reply(2), "speaks bench protocol 2.0"),
])
def test_link_failures_are_one_line_errors_with_exit_2(name, reply, message):
    peer = FakePeer(reply)
    try:
        if name == "silent":            # once through the real entry point
            proc = subprocess.run([sys.executable, "-m", "shapegen", "bench", "--port", peer.port,
                                   "--timeout", "0.05", "--retries", "2", "identify"],
                                  capture_output=True, text=True, cwd=ROOT, timeout=60)
        else:
            proc = bench(peer.port, "--timeout", "0.05", "--retries", "2", "identify", check=False)
    finally:
        peer.close()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr
    assert proc.stdout == ""


def test_missing_port_and_bad_options_exit_2(tmp_path):
    for args, message in ((["--port", "/dev/nonexistent-tty", "status"], "cannot open"),
                          (["--port", "loop://", "trace", "--vcd", str(tmp_path / "no" / "x.vcd")],
                           "--vcd: directory"),
                          (["--port", "loop://", "upload", str(tmp_path / "missing.csv")], "not found"),
                          (["--port", "loop://", "--timeout", "0.02", "--retries", "1", "identify"],
                           "echoes the host's own frames")):
        proc = bench(args[1], *args[2:], check=False)
        assert proc.returncode == 2 and message in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "no").exists()
