"""One quick demo per test session, shared by the demo tests even across xdist workers.

The first worker that needs it runs ``shapegen demo --quick --json`` into a directory next to
the session's base temp dir; the others wait on an flock and reuse it.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def quick_demo(tmp_path_factory):
    """(out dir, stdout JSON, stderr) of ``shapegen demo --quick`` on the default crane."""
    from conftest import demo_schedule_designs, session_dir, session_lock
    shared = session_dir(tmp_path_factory.getbasetemp(), "shapegen-quick-demo")
    out = shared / "out"
    with session_lock(shared / "lock"):
        done = shared / "done.json"
        if not done.exists():
            # not while another worker designs the demo schedule: its stored designs are most
            # of step 3c's (and the demo's designs are most of its, if this one goes first)
            with demo_schedule_designs(tmp_path_factory.getbasetemp()):
                proc = subprocess.run([sys.executable, "-m", "shapegen", "demo", "--quick", "--json",
                                       "--out", str(out)], capture_output=True, text=True, cwd=REPO,
                                      timeout=500)   # below the 600 s per-test timeout
            record = {"rc": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr}
            done.write_text(json.dumps(record))
        record = json.loads(done.read_text())
    assert record["rc"] == 0, record["stderr"][-3000:]
    return out, json.loads(record["stdout"]), record["stderr"]
