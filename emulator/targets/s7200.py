"""The S7-200 path: the GENERATED STL listing executed by the S7-200 interpreter.

A rendered ``s7-200`` directory holds one listing per timing strategy
(:data:`shapegen.firmware.s7200.STRATEGY_FILES`); the listing chosen by ``--s7-timing`` is read
exactly as it is on disk and run by :func:`emulator.s7200.run_listing` — its scan cycle, timers
and timed interrupts are the interpreter's, executed natively (the listing translated to C,
bit-identical) where the translator supports every instruction, else by the interpreter. This module only translates: the operator script
into the interpreter's input events, its output edges back to seconds from the press.

The PLC powers up at t = 0 (first scan: SM0.1, the table initialisation in SBR_0, the
interrupt attach); the operator's press comes ``PRE_ROLL_S`` later, a whole number of ticks, so
that with a 1 ms timed interrupt and no disturbance the press and every toggle fall on the
interrupt grid.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from shapegen.errors import UserError
from shapegen.fileio import read_user_text
from shapegen.firmware.render import load_manifest
from shapegen.firmware.s7200 import STRATEGY_FILES
from shapegen.shaping.grid import min_safe_hold_ticks

from emulator.operator import OperatorScript
from emulator.s7200.memory import ListingError
from emulator.targets.psoc5lp import ControllerRun, level_changes

OUTPUTS = ("run", "dir_fwd", "dir_rev")
#: Power-up to the operator's first press (the first scans, the interrupt attach).
PRE_ROLL_S = 0.1


class S7Target:
    """A rendered S7-200 directory, ready to run maneuvers on the interpreter."""

    target = "s7-200"

    def __init__(self, directory: Path | str, param: str = "firmware"):
        d = Path(directory)
        manifest = load_manifest(d, param, target="s7-200")
        self.directory = d
        self.manifest = manifest
        self.tick_us = int(manifest.get("tick_us", 1000))
        self.tick_s = self.tick_us * 1e-6
        ticks = np.asarray(manifest.get("toggle_ticks", []), dtype=np.int64)
        if ticks.size == 0:
            raise UserError(f"{param}: {d / 'shapegen_project.json'} lists no toggle_ticks", param=param)
        self.reference_ticks = ticks
        msh = manifest.get("min_safe_hold_ticks")
        self.min_safe_hold_ticks = min_safe_hold_ticks(ticks) if msh is None else int(msh)
        self.io_map = manifest.get("io_map")
        self._listings: dict[str, str] = {}

    def listing(self, strategy: str) -> str:
        if strategy not in STRATEGY_FILES:
            raise UserError(f"s7_timing: unknown strategy {strategy!r} (scan or interrupt)", param="s7_timing")
        text = self._listings.get(strategy)
        if text is None:
            path = self.directory / STRATEGY_FILES[strategy]
            if not path.exists():
                raise UserError(f"firmware: {self.directory} is not a rendered s7-200 directory "
                                f"(no {path.name})", param="firmware")
            text = read_user_text(path, "firmware", encoding="utf-8", kind="listing")
            self._listings[strategy] = text
        return text

    def check(self, strategy: str) -> None:
        """Parse and compile the listing now, so that a syntax error or an unsupported
        instruction is reported (with its line number) before any work; then build its
        native engine, or say why the interpreter runs it."""
        from emulator.s7200.cpu import CPU
        from emulator.s7200.parser import parse
        path = self.directory / STRATEGY_FILES[strategy]
        text = self.listing(strategy)        # its own errors already name the firmware
        try:
            CPU(parse(text, str(path)))
        except ListingError as exc:
            # name the parameter and the file once, then the line and the reason
            raise exc.located(f"firmware: {path}", param="firmware") from None
        except UserError as exc:
            raise UserError(f"firmware: {path}: {exc}", param="firmware") from None
        from emulator.s7200.run import prepare
        prepare(text)

    def run(self, script: OperatorScript, t_end_s: float, strategy: str,
            scan_ms: tuple[float, float], seed: int, instruction_us: float = 0.0) -> ControllerRun:
        from emulator.s7200 import run_listing
        events = [(PRE_ROLL_S + t, name, bool(lv)) for t, name, lv in script.events]
        result = run_listing(self.listing(strategy), events, PRE_ROLL_S + t_end_s,
                             scan_ms=scan_ms, seed=seed, io_map=self.io_map,
                             instruction_us=instruction_us,
                             initial_inputs={name: bool(lv) for name, lv in script.initial},
                             engine="auto")
        edges_in = result.edges
        per = {name: ([], []) for name in OUTPUTS}
        for t, name, level in edges_in:
            if name in per:
                per[name][0].append(float(t) - PRE_ROLL_S)
                per[name][1].append(bool(level))
        edges = {name: level_changes(np.array(tt, float), ll) for name, (tt, ll) in per.items()}
        return ControllerRun(edges, int(result.interrupts_lost),
                             {"strategy": strategy, "scans": int(result.scans),
                              "interrupts": int(result.interrupts)})
