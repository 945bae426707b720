"""``shapegen emulate --serve`` takes the plant options of ``shapegen emulate`` and reports the same
residual sway for the maneuver the bench drove (interfaces.md: "the generated firmware, host
build, on a pseudo-terminal", the emulator's relay and plant attached).

Reference: ``shapegen emulate SHAPER --plant crane --hold H`` for the hold H the bench trace
reports, an independent run of the same C, relay and crane models without the pty.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import run_cli
from proc_support import spawn, stop_process
from shapegen.firmware.build.host import have_host_compiler

pytestmark = pytest.mark.skipif(not have_host_compiler(), reason="needs a host C compiler")


ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}


def test_serve_plant_crane_reports_the_emulate_figure(tmp_path, cli):
    # the served controller is a process of its own; the commands that talk to it and the
    # reference run through the conftest runner (in-process, a process's result)
    def sg_in(*args):
        return cli(*map(str, args), timeout=120)
    shaper = tmp_path / "umzv.json"
    assert sg_in("design", "--shaper", "um-zv", "--freq", 1.0, "--out", shaper).returncode == 0
    crane = ["--plant", "crane", "--length", 20, "--offset", 2]
    env_err = open(tmp_path / "serve.err", "w")
    srv = spawn([sys.executable, "-m", "shapegen", "emulate", str(shaper), "--serve",
                 "--target", "psoc5lp", *map(str, crane)],
                stdout=subprocess.PIPE, stderr=env_err, text=True, env=ENV)
    try:
        line = srv.stdout.readline()
        assert line.startswith("PORT "), line
        port = line.split()[1]
        for action in ("arm", "press"):
            assert sg_in("bench", "--port", port, action).returncode == 0
        time.sleep(1.0)
        assert sg_in("bench", "--port", port, "release").returncode == 0
        time.sleep(1.0)
        tr = json.loads(sg_in("bench", "--port", port, "trace", "--json").stdout)
        log = ""
        deadline = time.monotonic() + 60
        while "maneuver 1:" not in log and time.monotonic() < deadline:
            time.sleep(0.1)
            log = (tmp_path / "serve.err").read_text()
        m = re.search(r"maneuver 1: .*crane residual sway ([0-9.]+) m p-p", log)
        assert m, log
        served_pp_m = float(m.group(1))
    finally:
        stop_process(srv, grace_s=20)
        env_err.close()
    ref = json.loads(sg_in("emulate", shaper, *crane, "--hold", tr["hold_s"], "--json").stdout)
    assert served_pp_m == pytest.approx(ref["residual_pp_m"], abs=1.5e-3)   # printed to 1 mm


def test_serve_rejects_a_bad_plant_option_in_one_line(tmp_path, cli):
    shaper = tmp_path / "umzv.json"       # the input (in process); the refusal by a real serve process
    assert cli("design", "--shaper", "um-zv", "--freq", "1.0", "--out", str(shaper), timeout=120).returncode == 0
    p = run_cli("emulate", str(shaper), "--serve", "--target", "psoc5lp", "--plant", "crane", "--offset", "0.5",
                timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1 and "--offset" in p.stderr
