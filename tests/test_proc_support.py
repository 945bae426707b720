"""tests/proc_support.py: a spawned process ends with its whole tree — the children in its
process group, a stray that left the group but carries the tree's marker, and all of them when
the test process dies without cleaning up."""

from __future__ import annotations

import subprocess
import sys
import time
import uuid
from pathlib import Path

import proc_support
from proc_support import marked_processes, spawn, stop_process


def _gone(needle: str, timeout_s: float = 5.0) -> bool:
    return not proc_support.wait_gone(needle, timeout_s=timeout_s)


def test_stop_ends_the_group_and_the_marked_stray_that_left_it():
    n = uuid.uuid4().int % 10**9
    child, stray, leader = (f"{s}.{n:09d}" for s in (61, 62, 63))
    # a child in the group and one in a session of its own (as Chromium's crash handler), the
    # stray's command line (and the leader's) carrying the marker
    proc = spawn(["sh", "-c", f"sleep {child} & setsid sleep {stray} & sleep {leader}"], marker=stray)
    deadline = time.monotonic() + 5
    while not all(marked_processes(f"sleep\0{s}") for s in (child, stray, leader)) and time.monotonic() < deadline:
        time.sleep(0.02)
    assert all(marked_processes(f"sleep\0{s}") for s in (child, stray, leader))
    stop_process(proc)
    assert proc.returncode is not None and proc not in proc_support._LIVE
    assert all(_gone(f"sleep\0{s}") for s in (child, stray, leader))


def test_a_dying_test_process_takes_its_spawned_processes_along(tmp_path):
    """The test process killed outright (no finaliser runs): the kernel's parent-death signal."""
    if not proc_support._pdeathsig():
        import pytest
        pytest.skip("no setpriv --pdeathsig on this machine")
    tag = f"64.{uuid.uuid4().int % 10**9:09d}"
    # (it dies once the child runs the command: before, setpriv may not have armed the signal)
    script = ("import os, sys, time\nsys.path.insert(0, sys.argv[1])\nimport proc_support\n"
              f"p = proc_support.spawn(['sleep', '{tag}'])\n"
              "while not open(f'/proc/{p.pid}/cmdline', 'rb').read().startswith(b'sleep'):\n"
              "    time.sleep(0.01)\n"
              "os._exit(0)\n")
    r = subprocess.run([sys.executable, "-c", script, str(Path(__file__).parent)], timeout=60)
    assert r.returncode == 0
    assert _gone(f"sleep\0{tag}")
