"""The whole job in one pipeline: envelope → bands → commands → maneuvers → firmware → emulation → report.

``shapegen demo`` runs, for one configured crane or lab rig (the paper's Panamax crane by
default):

1. the payload's modes over the operating envelope, linear and multibody → the two bands;
2. the paper's convolved UM-EI command and shapegen's configured (band-guaranteed) command side
   by side: toggles, duration, shortest interval, worst V per band, before and after the tick;
3. the nonlinear maneuver sweep (16 m at 2 m/s on the crane) for both → residual table;
4. rendering both firmware targets and building the PSoC one (sizes, ISR cost vs an FIR);
5. emulating both targets with realistic disturbances, and a small Monte Carlo;
6. ``DIR/report.html`` (self-contained) with the PNGs, CSVs, ``results.json``, VCD and the
   rendered firmware trees.

This module is the sequencer only: the step list, progress on stderr, and one step's failure
kept to that step. Each step is a module of :mod:`shapegen.pipeline.steps` that calls the
module owning the work (dynamics, shaping, firmware, emulator) and records its numbers in the
results document (:mod:`shapegen.pipeline.results`, which also makes the report's JSON
pointers). A step whose module is not available says so in the report and in
``results.json`` (``"status": "unavailable"``) instead of showing numbers that were not
computed; a step that raises is ``"failed"`` with its traceback in ``logs/``, and the later
steps still run on what the earlier ones left. Everything is seeded, so two runs with one
configuration give identical ``results.json`` apart from ``timing_s``.

On a first run (empty cache) the demo uses the second core: work whose inputs exist before its
step's turn starts early (:data:`AHEAD`; the hoist schedule and shapegen's band design in
forked processes from step 1, see ``Run.ahead_in_process``) and the step takes it where it
would have computed it, so the output is the same bits whether it ran early or in line.
"""

from __future__ import annotations

import os
import re
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

from shapegen._version import __version__
from shapegen.errors import UserError
from shapegen.fileio import (atomic_directory, check_output_dir, output_files, write_json_atomic,
                             write_text_atomic)
from shapegen.pipeline.context import Run, StepUnavailable, lower_priority
from shapegen.pipeline.results import Results, jsonable
from shapegen.pipeline.steps import (commands, emulation, firmware, machine, maneuvers, modes,
                                     write_report)
from shapegen.pipeline.summary import summary_lines
from shapegen.report.html import Report
from shapegen.settings.climap import CLI_MAP, options_named
from shapegen.settings.config import Config

__all__ = ["RESULTS_FORMAT", "STEPS", "run_demo", "prepare_out_dir", "summary_lines"]

RESULTS_FORMAT = "shapegen.demo/1"

#: (results key, report title, step) in the order they run; the key names the step's part of
#: results.json (``/steps/<key>``), so it never changes with the title.
STEPS = (
    ("modes", "Modes over the operating envelope", modes.run),
    ("shapers", "Commands: the paper's convolved UM-EI and shapegen's design", commands.run),
    ("maneuvers", "Nonlinear maneuver sweep", maneuvers.run),
    ("firmware", "Firmware: rendered, built, measured", firmware.run),
    ("emulation", "Emulated controllers with realistic disturbances", emulation.run),
)
_TOTAL = len(STEPS) + 1        # the steps, then writing the report
#: Work of later steps started on a background thread as soon as the step named here is ok:
#: the firmware builds, their Cortex-M3 measurement and the emulators' compiled controllers
#: need only step 2's commands, and they are compilers and C (no interpreter time), so on a
#: first run they take the second core while step 3 integrates. The steps join them where
#: they ran before (same order of report, results and errors); a warm run finds them in the
#: build cache and starts no process.
AHEAD = {"shapers": (firmware.start, emulation.start)}


def _config_hint(cfg: Config, message: str) -> str:
    """Point a step's option-named error at the configuration keys that set those options."""
    if cfg.path is None:
        return ""
    wheres = []
    for m in CLI_MAP:
        if re.search(re.escape(m.option) + r"(?![\w-])", message):
            for k in m.keys:
                w = cfg.where(*k.split(".", 1))
                if w not in wheres:
                    wheres.append(w)
    return f" (set in the configuration: {'; '.join(wheres)})" if wheres else ""


def _run_step(run: Run, i: int, key: str, title: str, step) -> None:
    """One step into its own report section and ``/steps/<key>``; its failure stays its own."""
    section = run.report.section(f"{i}. {title}")
    t0 = time.perf_counter()
    run.progress(f"[{i}/{_TOTAL}] {title} ...")
    out = run.results.step(key)
    try:
        step(run, section, out)
        status, data = "ok", out.data
    except StepUnavailable as exc:
        section.unavailable(f"Step {i}", str(exc))
        status, data = "unavailable", {"reason": str(exc)}
    except UserError as exc:
        # Bad input is the user's to fix, not a step to skip: the whole run stops with one line.
        text = options_named(exc)      # the library names parameters; the user typed options
        raise UserError(f"step {i} ({key}): {text}{_config_hint(run.cfg, text)}") from None
    except Exception as exc:  # a bug in a step: report it, keep the other steps
        log = f"logs/step{i}_{key}.txt"
        write_text_atomic(run.path(*log.split("/")), traceback.format_exc())
        reason = f"{exc.__class__.__name__}: {exc} (traceback in {log})"
        section.unavailable(f"Step {i}", f"it failed — {reason}")
        status, data = "failed", {"reason": reason}
    dt = time.perf_counter() - t0
    run.results.record_step(key, status, data)
    run.results.time(key, dt)
    run.progress(f"[{i}/{_TOTAL}] {title}: {status} ({dt:.1f} s)")


def run_steps(cfg: Config, out: Path, quick: bool = False,
              progress: Callable[[str], None] = lambda msg: None, out_name: str = "") -> dict:
    """Every step into the directory ``out`` (which must exist); the results document.
    ``out_name``: the directory's name in the report, when ``out`` is a temporary stand-in."""
    report = Report(f"shapegen demo — {cfg['rig.name']}",
                    "Unity-magnitude anti-sway shaping, from the payload's modes to the "
                    "emulated firmware." + (" Quick variant (reduced grids)." if quick else ""))
    results = Results({"format": RESULTS_FORMAT, "shapegen_version": __version__, "quick": quick,
                       "config_file": str(cfg.path) if cfg.path else None, "config": cfg.as_dict()})
    run = Run(cfg, out, quick, results, report, progress, out_name=out_name)
    machine.run(run)
    # Leaving the block waits for work still running (a step that failed never took it, or
    # the run stops on bad input): nothing writes into ``out`` after this returns.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="shapegen-ahead",
                            initializer=lower_priority) as background:
        run.background = background
        try:
            for i, (key, title, step) in enumerate(STEPS, start=1):
                _run_step(run, i, key, title, step)
                if run.results.status(key) == "ok":
                    for start in AHEAD.get(key, ()):
                        start(run)
        finally:
            run.background = None
            for fut in run.started.values():     # what no step took (a step failed first)
                fut.cancel()
            run.started.clear()
    progress(f"[{_TOTAL}/{_TOTAL}] writing report.html, results.json ...")
    write_report.run(run)
    return results.doc


def _normal_permissions(root: Path) -> None:
    """Temporary files and directories are private (0600/0700); the demo's output is not."""
    mask = os.umask(0)
    os.umask(mask)
    for p in [root, *root.rglob("*")]:
        if p.is_symlink():
            continue
        executable = p.is_dir() or bool(p.stat().st_mode & 0o100)
        os.chmod(p, (0o777 if executable else 0o666) & ~mask)


def prepare_out_dir(out: Path) -> None:
    """Refuse, before any work, a directory that is not a previous demo output or that holds a
    file the previous demo did not write (it is replaced as a whole; see shapegen.fileio)."""
    check_output_dir(out, "--out", marker="results.json", listing_key="output_files")


def run_demo(cfg: Config, out: str | os.PathLike, quick: bool = False,
             progress: Callable[[str], None] | None = None) -> dict:
    """Run the pipeline into ``out`` atomically (a failed run leaves no half-written directory)."""
    out = Path(out)
    prepare_out_dir(out)
    if progress is None:
        from shapegen.progress import note as progress
    t0 = time.perf_counter()
    with atomic_directory(out, option="out", marker="results.json", listing_key="output_files") as tmp:
        results = run_steps(cfg, Path(tmp), quick, progress, out_name=out.name)
        # The complete list of what this run wrote: the next run replaces only these.
        results["output_files"] = sorted(set(output_files(Path(tmp))) | {"results.json"})
        write_json_atomic(Path(tmp) / "results.json", jsonable(results))
        _normal_permissions(Path(tmp))
    results["timing_s"]["total"] = round(time.perf_counter() - t0, 3)
    # Final timing is known only now; rewrite results.json in place (the directory is complete).
    write_json_atomic(out / "results.json", jsonable(results))
    return results
