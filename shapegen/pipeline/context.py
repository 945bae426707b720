"""What the demo's steps share: the configuration, the output directory, the results document,
the report under construction, and the two hand-overs between steps (the design bands of step
1 and the commands of step 2).

A step reads what earlier steps left here and raises :class:`StepUnavailable` when it is not
there, so one failed step is reported as such and the later ones say why they could not run,
instead of computing on a stand-in. Work a later step will need can start early
(:meth:`Run.ahead`, :meth:`Run.ahead_in_process`); that step takes it (:meth:`Run.take`).
"""

from __future__ import annotations

import importlib
import os
import threading
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from shapegen.pipeline.results import Results
from shapegen.report.html import Report
from shapegen.settings.config import Config

QUICK_GRID = 2                # ℓ and R points of the --quick envelope (its corners)


#: How much nicer than the steps early work runs: it takes a core the steps leave idle, not the
#: steps' own (Linux's nice is per thread, and the compilers a thread starts inherit it).
EARLY_NICE = 5


def lower_priority() -> None:
    """This thread, and the processes it starts, yield to the others (EARLY_NICE)."""
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + EARLY_NICE))
    except (AttributeError, OSError):   # no per-thread priorities here: early work still runs
        pass


class Forked:
    """``fn(*args)`` in a forked process; :meth:`result` waits for it (its value, or its
    exception raised), :meth:`cancel` ends it. Not a daemon: the work may fork pools itself."""

    def __init__(self, fn: Callable, args: tuple):
        import multiprocessing
        ctx = multiprocessing.get_context("fork")
        self._conn, child_end = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_forked_main, args=(child_end, fn, args), daemon=False)
        try:
            self._proc.start()
        finally:
            child_end.close()

    def result(self):
        try:
            ok, value = self._conn.recv()      # before the join: a large result fills the pipe
        finally:
            self._conn.close()
            self._proc.join()
        if ok:
            return value
        raise value

    def cancel(self) -> bool:
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._conn.close()
        return True


def with_inputs(fn: Callable, args: tuple, kw: dict) -> tuple:
    """``((args, kw), fn(*args, **kw))``: a result tagged with what it was computed from, to be
    started early and taken by :meth:`Run.take_or_call`."""
    return (args, kw), fn(*args, **kw)


def _forked_main(conn, fn: Callable, args: tuple) -> None:
    lower_priority()
    try:
        out = (True, fn(*args))
    except BaseException as exc:  # raised again in the parent by Forked.result (quietly, on ^C)
        out = (False, exc)
    conn.send(out)
    conn.close()


class StepUnavailable(Exception):
    """A step's module is not (yet) part of this installation: reported, never faked."""


def need(module: str, *names: str):
    """Import the dotted ``module`` and return the named attributes (StepUnavailable if not
    there: an installation without, say, the emulator still gets the rest of the report)."""
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise StepUnavailable(f"module {exc.name} is not available in this installation") from None
    missing = [n for n in names if not hasattr(mod, n)]
    if missing:
        raise StepUnavailable(f"{mod.__name__} has no {', '.join(missing)}")
    out = tuple(getattr(mod, n) for n in names)
    return out[0] if len(out) == 1 else out


@dataclass
class Run:
    """One run of the demo into ``out`` (a fresh directory)."""

    cfg: Config
    out: Path
    quick: bool
    results: Results
    report: Report
    progress: Callable[[str], None] = lambda msg: None
    commands: dict = field(default_factory=dict)      # name → (times, amps, label), from step 2
    bands_hz: list = field(default_factory=list)      # the design bands, from step 1
    # The name the reader will see: ``out`` is the temporary directory that becomes it.
    out_name: str = ""
    # The thread that runs a later step's work early (demo.AHEAD), None: every step in line.
    background: Executor | None = None
    started: dict[str, Future | Forked] = field(default_factory=dict)

    def ahead(self, name: str, fn: Callable, *args) -> None:
        """Start ``fn(*args)`` on the background thread for the step that will ask for
        ``name`` (:meth:`take`); without one, nothing starts and that step computes in line."""
        if self.background is not None:
            self.started[name] = self.background.submit(fn, *args)

    def ahead_in_process(self, name: str, fn: Callable, *args) -> None:
        """Like :meth:`ahead`, in a process of its own (forked now, from this thread): for
        Python-bound work that would share the interpreter with the steps running meanwhile.
        ``fn``'s result must pickle. Nothing starts if the process cannot."""
        if self.background is not None:
            try:
                self.started[name] = Forked(fn, args)
            except (OSError, ValueError):   # no fork here: the step computes in line
                pass

    def take(self, name: str):
        """What :meth:`ahead` started as ``name``, waited for; None when nothing was started.
        Its exception, if any, is raised here, in the step that needs the result."""
        fut = self.started.pop(name, None)
        return None if fut is None else fut.result()

    def take_or_call(self, name: str, fn: Callable, args: tuple, kw: dict):
        """``fn(*args, **kw)``: what was started early as ``name`` (through :func:`with_inputs`)
        when it was computed from these very inputs, else computed now. An early failure is
        computed again here, so its error, if any, is raised in line, in this step."""
        try:
            early = self.take(name)
        except Exception:  # noqa: BLE001 - computed again below
            early = None
        if early is not None and early[0] == (args, kw):
            return early[1]     # the very result fn returns
        return fn(*args, **kw)

    @property
    def lengths_m(self) -> np.ndarray:
        return np.linspace(*self.cfg["envelope.hoisting_length_m"], QUICK_GRID) if self.quick \
            else self.cfg.lengths_m

    @property
    def offsets_m(self) -> np.ndarray:
        return np.linspace(*self.cfg["envelope.offset_m"], QUICK_GRID) if self.quick \
            else self.cfg.offsets_m

    @property
    def tick_s(self) -> float:
        return self.cfg["controller.tick_us"] * 1e-6

    def path(self, *parts: str) -> Path:
        """A file of the output directory (its folder created)."""
        p = self.out.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def rel(self, p: Path) -> str:
        return p.relative_to(self.out).as_posix()

    def wrote(self, *paths: Path | str) -> None:
        """List written files (paths or names relative to the output directory) in results.json."""
        self.results.add_files(*(p if isinstance(p, str) else self.rel(p) for p in paths))
