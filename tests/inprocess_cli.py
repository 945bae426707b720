"""``shapegen ARGS`` run inside the test process, with a subprocess's observable result.

A ``python -m shapegen`` subprocess costs 0.5–1.5 s CPU before the command does anything
(the interpreter, numpy, scipy, matplotlib); the suite runs well over a hundred of them. A test
about what a command *does* (its JSON, its files, its one-line refusals) learns the same from
:func:`run` at a fraction of that. A test about the *process* (the real interpreter's exit
status, signals, a hang cut by a timeout in another process, environment read at import, the
installed entry point, inherited file descriptors) keeps :func:`conftest.run_cli`.

What makes the two results the same:

* stdout and stderr are captured at the file-descriptor level, so output written by C code or
  by a child the command starts lands in ``stdout``/``stderr`` as it would from a subprocess,
  not in pytest's capture; neither is a terminal (progress lines are held, as in a pipe).
* ``SystemExit`` becomes the return code (argparse's usage errors, ``--help``, ``--version``);
  an exception that escapes ``main`` is printed as the interpreter would (a traceback on stderr)
  and is return code 1, so ``"Traceback" not in r.stderr`` can still fail.
* Warnings use the interpreter's default filters and are printed on the captured stderr (under
  pytest they would otherwise be recorded and never reach ``stderr``).
* ``cwd`` is entered for the run; ``timeout`` raises :class:`subprocess.TimeoutExpired` (SIGALRM,
  pytest-timeout's own timer is re-armed afterwards).

What cannot leak into the next test: the working directory, the environment (the CLI pins
the BLAS thread variables), the umask, signal handlers, warning filters, logging handlers,
matplotlib's rcParams and open figures, numpy's error state and the global random generators
are restored after every run.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback

#: The filters a fresh ``python`` starts with (no -W, no PYTHONWARNINGS, not a dev build).
_INTERPRETER_FILTERS = (("ignore", ResourceWarning), ("ignore", ImportWarning),
                        ("ignore", PendingDeprecationWarning), ("ignore", DeprecationWarning))
_SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM, signal.SIGPIPE,
                             signal.SIGHUP, signal.SIGCHLD, signal.SIGUSR1) if s is not None)


class _Expired(BaseException):
    """The run's time limit (a BaseException: a command's ``except Exception`` cannot eat it)."""


@contextlib.contextmanager
def _fd_capture():
    """fd 1 and 2 (and sys.stdout/sys.stderr on them) to two temporary files; yields a
    function returning what was written."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    out_f, err_f = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    streams = sys.stdout, sys.stderr
    os.dup2(out_f.fileno(), 1)
    os.dup2(err_f.fileno(), 2)
    # Own descriptors (closefd) so that closing the wrappers leaves fd 1/2 alone.
    new_out = io.TextIOWrapper(io.BufferedWriter(io.FileIO(os.dup(1), "w")), encoding="utf-8",
                               line_buffering=True)
    new_err = io.TextIOWrapper(io.BufferedWriter(io.FileIO(os.dup(2), "w")), encoding="utf-8",
                               line_buffering=True, errors="backslashreplace")
    sys.stdout, sys.stderr = new_out, new_err
    texts = {}

    def result():
        return texts.get("out", ""), texts.get("err", "")
    try:
        yield result
    finally:
        for s in (new_out, new_err):
            with contextlib.suppress(Exception):
                s.flush()
        sys.stdout, sys.stderr = streams
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)
        for s in (new_out, new_err):
            with contextlib.suppress(Exception):
                s.close()
        for key, f in (("out", out_f), ("err", err_f)):
            f.seek(0)
            texts[key] = f.read().decode("utf-8", errors="replace")
            f.close()


@contextlib.contextmanager
def time_limit(seconds, expired=_Expired):
    """Raise ``expired`` (a BaseException class or instance) on SIGALRM after ``seconds`` (main
    thread only); pytest-timeout's timer (signal method) shares ITIMER_REAL and is re-armed with
    what it had left."""
    if seconds is None or threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_alarm(signum, frame):
        raise expired
    previous_handler = signal.signal(signal.SIGALRM, on_alarm)
    previous_delay, previous_interval = signal.setitimer(signal.ITIMER_REAL, seconds)
    t0 = time.monotonic()
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous_handler)
        if previous_delay > 0:
            left = previous_delay - (time.monotonic() - t0)
            signal.setitimer(signal.ITIMER_REAL, max(left, 1e-3), previous_interval)


@contextlib.contextmanager
def _process_state_restored(cwd):
    """Everything a command may change in its process, put back afterwards."""
    import warnings

    import numpy as np
    old_cwd = os.getcwd()
    old_env = dict(os.environ)
    old_umask = os.umask(0o022)
    os.umask(old_umask)
    old_handlers = {s: signal.getsignal(s) for s in _SIGNALS}
    root = logging.getLogger()
    old_logging = (list(root.handlers), root.level, logging.root.manager.disable)
    old_np_err = np.geterr()
    old_np_random = np.random.get_state()
    old_random = random.getstate()
    mpl = sys.modules.get("matplotlib")
    old_rc = dict(mpl.rcParams) if mpl is not None else None
    old_backend = mpl.get_backend() if mpl is not None and "matplotlib.pyplot" in sys.modules else None
    try:
        with warnings.catch_warnings():
            warnings.resetwarnings()
            for action, category in _INTERPRETER_FILTERS:
                warnings.simplefilter(action, category)

            def show(message, category, filename, lineno, file=None, line=None):
                sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))
            warnings.showwarning = show
            if cwd is not None:
                os.chdir(cwd)
            yield
    finally:
        os.chdir(old_cwd)
        os.environ.clear()
        os.environ.update(old_env)
        os.umask(old_umask)
        for s, h in old_handlers.items():
            if h is not None and signal.getsignal(s) is not h:
                signal.signal(s, h)
        root.handlers[:] = old_logging[0]
        root.setLevel(old_logging[1])
        logging.disable(old_logging[2])
        np.seterr(**old_np_err)
        np.random.set_state(old_np_random)
        random.setstate(old_random)
        pyplot = sys.modules.get("matplotlib.pyplot")
        if pyplot is not None:
            pyplot.close("all")
        mpl = sys.modules.get("matplotlib")
        if mpl is not None and old_rc is not None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")     # deprecated keys in the copy
                mpl.rcParams.update(old_rc)
        if old_backend is not None and pyplot is not None and mpl.get_backend() != old_backend:
            pyplot.switch_backend(old_backend)


def run(*args, cwd=None, timeout=None) -> subprocess.CompletedProcess:
    """``shapegen ARGS`` through :func:`shapegen.cli.main`, as a :class:`subprocess.CompletedProcess`
    with ``args``, ``returncode``, ``stdout`` and ``stderr`` (text) — what
    :func:`conftest.run_cli` returns for the same command."""
    from shapegen import progress
    from shapegen.cli import main
    argv = [os.fspath(a) for a in args]
    progress.STREAM.held.clear()          # a command starts with nothing held (a new process)
    progress.STREAM.transient = False
    timed_out = False
    with _fd_capture() as captured:
        with _process_state_restored(cwd):
            try:
                with time_limit(timeout):
                    try:
                        code = main(argv)
                    except SystemExit as exc:
                        code = exc.code
                        if code is None:
                            code = 0
                        elif not isinstance(code, int):
                            sys.stderr.write(f"{code}\n")
                            code = 1
            except _Expired:
                timed_out = True
                code = None
            except BaseException:        # what the interpreter does with an uncaught exception
                traceback.print_exc()
                code = 1
    out, err = captured()
    progress.STREAM.held.clear()
    argv = ["shapegen", *argv]
    if timed_out:
        raise subprocess.TimeoutExpired(argv, timeout, output=out, stderr=err)
    return subprocess.CompletedProcess(argv, code, out, err)
