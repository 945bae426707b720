"""The suite's in-process CLI runner (tests/inprocess_cli.py) gives what a ``python -m shapegen``
subprocess gives, and leaves the test process as it found it — else the tests that use it
would prove less than they say."""

from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest

from conftest import REFERENCE, run_cli
from inprocess_cli import run

T4 = REFERENCE / "table_4_convolved_command.csv"


@pytest.mark.parametrize("argv", [("--version",), ("no-such-command",), ("design", "--freq", "0.5",
                                  "--shaper", "um-zv", "--json"), ("modes", "--length", "-3")])
def test_the_same_result_as_a_subprocess(argv):
    inproc, proc = run(*argv), run_cli(*argv)
    assert (inproc.returncode, inproc.stdout, inproc.stderr) == (proc.returncode, proc.stdout, proc.stderr)


def test_output_below_python_and_an_escaping_exception_are_captured(monkeypatch):
    """A C library's or a child's write to fd 1, and a traceback, are in the result, as they
    would be in a subprocess's pipes."""
    import shapegen.cli as cli

    def noisy(argv):
        os.write(1, b"from fd 1\n")
        os.system("echo from a child >&2")
        raise RuntimeError("boom")
    monkeypatch.setattr(cli, "main", noisy)
    r = run("modes")
    assert r.returncode == 1 and r.stdout == "from fd 1\n"
    assert r.stderr.startswith("from a child\nTraceback") and "RuntimeError: boom" in r.stderr


def test_a_warning_reaches_stderr_and_system_exit_is_the_return_code(monkeypatch):
    import shapegen.cli as cli

    def warns(argv):
        np.float64(1.0) / np.float64(0.0)       # RuntimeWarning, shown once by default
        raise SystemExit(argv[0])
    monkeypatch.setattr(cli, "main", warns)
    r = run("bad news")
    assert r.returncode == 1 and r.stderr.endswith("bad news\n") and "RuntimeWarning" in r.stderr


def test_cwd_environment_umask_and_warning_filters_are_restored(tmp_path, monkeypatch):
    import shapegen.cli as cli
    before = (os.getcwd(), dict(os.environ), os.umask(0o022), list(warnings.filters))
    os.umask(before[2])
    seen = {}

    def meddles(argv):
        seen["cwd"] = os.getcwd()
        os.environ["SHAPEGEN_MEDDLED"] = "1"
        os.umask(0o077)
        warnings.simplefilter("error")
        os.chdir("/")
        return 0
    monkeypatch.setattr(cli, "main", meddles)
    assert run("modes", cwd=tmp_path).returncode == 0 and seen["cwd"] == str(tmp_path)
    after = (os.getcwd(), dict(os.environ), os.umask(0o022), list(warnings.filters))
    os.umask(after[2])
    assert after == before


def test_a_hang_is_a_timeout_and_the_process_is_usable_afterwards(monkeypatch):
    import subprocess
    import time

    import shapegen.cli as cli
    monkeypatch.setattr(cli, "main", lambda argv: time.sleep(30))
    with pytest.raises(subprocess.TimeoutExpired):
        run("modes", timeout=0.2)
    monkeypatch.undo()
    r = run("design", "--freq", "0.5", "--shaper", "um-zv", "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["format"]
