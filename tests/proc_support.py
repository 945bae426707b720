"""The processes a test starts (servers, the HMI, browsers), ended with the test whatever happens.

:func:`spawn` starts each one as the leader of a session of its own, so that everything it starts
in turn (a compiler, a browser's renderers and zygotes) is in its process group and one
``killpg`` ends them all; a process that leaves the group on purpose (Chromium's crash handler
daemonises into a session of its own) is found by a marker in its command line. Every spawned
process is registered: conftest's autouse fixture stops what a test started when the test ends
(passed, failed, timed out or broken in its setup) and a module's fixture stops its own server in
its finaliser; whatever is still registered at the end of the session is stopped then. And if
the test process itself dies without running any of that (a worker killed outright), the kernel
sends each spawned process SIGKILL (``setpriv --pdeathsig``, util-linux, where it exists).
"""

from __future__ import annotations

import functools
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

#: Processes spawned and not yet stopped, in start order: Popen → marker (or None).
_LIVE: dict[subprocess.Popen, str | None] = {}


def spawn(argv, *, marker: str | None = None, **popen_kw) -> subprocess.Popen:
    """``subprocess.Popen(argv, **popen_kw)`` as the leader of a new session (process group),
    registered to be stopped. ``marker``: a string only this process tree's command lines carry
    (a browser profile's directory), so that members which left the group are stopped too.
    Call it from the thread that lives as long as the process should (the test's main thread):
    the parent-death signal follows the spawning thread."""
    proc = subprocess.Popen([*_pdeathsig(), *argv], start_new_session=True, **popen_kw)
    _LIVE[proc] = marker
    return proc


@functools.lru_cache(maxsize=None)
def _pdeathsig() -> tuple[str, ...]:
    """The argv prefix that has the kernel kill the process when this one dies (setpriv execs
    the command in the same process, the death signal kept across exec), or () without it."""
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        return ()
    probe = subprocess.run([setpriv, "--pdeathsig", "KILL", "--", "true"], capture_output=True)
    return (setpriv, "--pdeathsig", "KILL", "--") if probe.returncode == 0 else ()


def mark() -> frozenset:
    """The processes registered now (for :func:`stop_started_since`). A set, not a count: a
    test may stop a process registered before its mark, which would shift positions."""
    return frozenset(_LIVE)


def stop_started_since(before: frozenset) -> None:
    """Stop every registered process not in ``before`` (a :func:`mark`), the newest first."""
    for proc in reversed([p for p in _LIVE if p not in before]):
        stop_process(proc)


def stop_all() -> None:
    stop_started_since(frozenset())


def _exited(pid: int) -> bool:
    """Whether ``pid`` (our child) has exited, without reaping it: while it is a zombie its
    process group id cannot be given to another process, so the group can still be signalled."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return True


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop_process(proc: subprocess.Popen, grace_s: float = 10.0) -> None:
    """SIGTERM to ``proc``'s process group, SIGKILL to what is left of it after ``grace_s`` (or
    as soon as ``proc`` itself has exited: a child that outlives its parent is a stray); then
    the processes outside the group that carry its marker; always reaped."""
    marker = _LIVE.pop(proc, None)
    own_group = proc.returncode is None and _group_of(proc.pid) == proc.pid
    if proc.returncode is None:
        if own_group:
            _killpg(proc.pid, signal.SIGTERM)
        else:                             # started without spawn(): only the process itself
            proc.terminate()
        deadline = time.monotonic() + grace_s
        while not _exited(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.02)
        if own_group:
            _killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
        proc.wait()
    if marker:
        kill_marked(marker)


def _group_of(pid: int) -> int | None:
    try:
        return os.getpgid(pid)
    except ProcessLookupError:
        return None


def marked_processes(marker: str, where: str = "cmdline") -> list[int]:
    """The pids (other than this process) whose ``/proc/PID/<where>`` (``cmdline`` or
    ``environ``) contains ``marker``."""
    needle = marker.encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / where).read_bytes():
                found.append(int(entry.name))
        except OSError:                   # gone meanwhile, or not ours to read
            pass
    return found


def wait_gone(marker: str, where: str = "cmdline", timeout_s: float = 5.0, poll_s: float = 0.05) -> list[int]:
    """Wait up to ``timeout_s`` for the processes :func:`marked_processes` finds to end; the
    pids still there (empty: all gone)."""
    deadline = time.monotonic() + timeout_s
    while (left := marked_processes(marker, where)) and time.monotonic() < deadline:
        time.sleep(poll_s)
    return left


def kill_marked(marker: str, grace_s: float = 5.0) -> None:
    """SIGTERM, then SIGKILL, to the processes whose command line contains ``marker``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in marked_processes(marker):
            try:
                os.kill(pid, sig)
            except (ProcessLookupError, PermissionError):
                pass
        if not wait_gone(marker, timeout_s=grace_s):
            return
