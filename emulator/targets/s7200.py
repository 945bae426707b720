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

import math
from pathlib import Path

import numpy as np

from shapegen.errors import UserError
from shapegen.fileio import read_user_text
from shapegen.firmware.render import load_manifest
from shapegen.firmware.s7200 import STRATEGY_FILES
from shapegen.shaping.grid import min_safe_hold_ticks

from emulator.operator import OperatorScript
from emulator.s7200.memory import ListingError
from emulator.targets.psoc5lp import ControllerRun, _PrivateRender, level_changes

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
        self._ticks = ticks
        msh = manifest.get("min_safe_hold_ticks")
        self._msh = min_safe_hold_ticks(ticks) if msh is None else int(msh)
        self.io_map = manifest.get("io_map")
        self._listings: dict[str, str] = {}
        # a hoist-length schedule: the V-memory map and the hoist input's scaling
        sched = manifest.get("schedule")
        s7s = manifest.get("s7200_schedule")
        self.schedule = sched if isinstance(sched, dict) and isinstance(s7s, dict) else None
        self.hoist_input = None
        if self.schedule is not None:
            from shapegen.firmware.s7200 import HoistAnalog
            try:
                self.hoist_input = HoistAnalog.from_manifest(s7s["hoist_input"])
                self._bounds = [int(b) for b in self.schedule["bounds_mm"]]
            except (KeyError, TypeError, ValueError) as exc:
                raise UserError(f"{param}: {d / 'shapegen_project.json'}: s7200_schedule is "
                                f"incomplete ({exc.__class__.__name__}: {exc}); re-render it") from None
            except UserError as exc:
                inner = exc.param if isinstance(exc.param, tuple) else (exc.param,) if exc.param else ()
                raise UserError(f"{param}: {d / 'shapegen_project.json'}: s7200_schedule: {exc}",
                                param=(param, *inner)) from None
        self.hoist = None            # (plant length mm, fault, raw reading): set_hoist()
        self.hoist_events = ()       # later changes of the hoist input: (time_s from the press, raw)
        self.segment = None          # the segment the last run's press latched

    def hoist_raw(self, length_m: float, fault: str = "none", option: str = "hoisting_length_m") -> int:
        """The raw value the hoist input reports for the plant's hoisting length, or under a
        fault: ``invalid`` the module's wire-break / overflow code 32767, ``stale`` a value
        outside the live range (a dead 4-20 mA loop reads 0), ``out-of-range`` a live reading
        of a length outside the schedule's envelope."""
        from shapegen.firmware.s7200 import HOIST_FAULTS, WIRE_BREAK_CODES
        h = self.hoist_input
        if h is None:
            raise UserError(f"{option}: {self.directory} has no hoist-length schedule", param=option)
        if fault not in HOIST_FAULTS:
            raise UserError(f"hoist_fault: must be one of {', '.join(HOIST_FAULTS)}, got {fault!r}", param="hoist_fault")
        if fault == "invalid":
            return WIRE_BREAK_CODES[0]
        if fault == "stale":
            for raw in (0, h.raw_min - h.raw_step, h.raw_max + h.raw_step):
                if not h.raw_min <= raw <= h.raw_max and raw not in WIRE_BREAK_CODES \
                        and -32768 < raw < 32767:
                    return raw
            raise UserError("hoist_fault: stale needs raw values outside the live range", param="hoist_fault")
        if fault == "out-of-range":
            lo, hi = self._bounds[0], self._bounds[-1]
            for mm in (hi + 1000, lo - 1000, hi + h.mm_span // 100, lo - h.mm_span // 100):
                raw = h.raw_of_mm(mm)
                if h.raw_min <= raw <= h.raw_max and not lo <= h.mm_of_raw(raw) <= hi:
                    return raw
            raise UserError(f"hoist_fault: out-of-range: the hoist input's live range "
                            f"({h.mm_at_raw_min}-{h.mm_at_raw_max} mm) has no length outside the "
                            f"envelope {lo}-{hi} mm", param="hoist_fault")
        mm = float(length_m) * 1000.0
        if not math.isfinite(mm) or mm < 0:
            raise UserError(f"{option}: {length_m} m is not a hoisting length", param=option)
        return h.raw_of_mm(mm)

    def set_hoist(self, length_m: float, fault: str = "none", option: str = "hoisting_length_m",
                  changes=()) -> int:
        """Feed a scheduled listing's hoist input (AIWn or the V word) with the plant's hoisting
        length at the module's resolution, or a fault; ``changes``: later values
        ``(time_s from the press, length_m)`` (the hoist moving). Returns the segment the
        listing's rule selects for the first reading
        (:func:`shapegen.firmware.s7200.hoist_reading`): its table is the ideal the run is
        judged by (the press latches it, later readings cannot switch it)."""
        raw = self.hoist_raw(length_m, fault, option)
        self.hoist = (int(round(float(length_m) * 1000.0)), fault, raw)
        self.hoist_events = tuple((float(t), self.hoist_raw(lm, fault, option)) for t, lm in changes)
        return self.expected_segment

    @property
    def expected_segment(self) -> int | None:
        if self.hoist is None:
            return None
        from shapegen.firmware.s7200 import hoist_reading
        return hoist_reading(self.hoist_input, self._bounds, self.hoist[2])[0]

    def _expected(self) -> dict | None:
        i = self.expected_segment
        return None if not i else self.schedule["segments"][i - 1]

    @property
    def reference_ticks(self) -> np.ndarray:
        """The table the run is judged by: the tree's (the fallback), or the segment's that the
        hoist reading at the press selects."""
        seg = self._expected()
        return self._ticks if seg is None else np.asarray(seg["toggle_ticks"], dtype=np.int64)

    @property
    def min_safe_hold_ticks(self) -> int:
        seg = self._expected()
        return self._msh if seg is None else int(seg["min_safe_hold_ticks"])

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
        analog = []
        if self.hoist is not None:
            src = self.hoist_input.source
            # the reading is there from power-up; later changes from the press on
            analog = [(0.0, src, self.hoist[2])] + [(PRE_ROLL_S + max(0.0, t), src, raw)
                                                     for t, raw in self.hoist_events]
        result = run_listing(self.listing(strategy), events, PRE_ROLL_S + t_end_s,
                             scan_ms=scan_ms, seed=seed, io_map=self.io_map,
                             instruction_us=instruction_us,
                             initial_inputs={name: bool(lv) for name, lv in script.initial},
                             analog_events=analog, engine="auto")
        edges_in = result.edges
        per = {name: ([], []) for name in OUTPUTS}
        for t, name, level in edges_in:
            if name in per:
                per[name][0].append(float(t) - PRE_ROLL_S)
                per[name][1].append(bool(level))
        edges = {name: level_changes(np.array(tt, float), ll) for name, (tt, ll) in per.items()}
        info = {"strategy": strategy, "scans": int(result.scans), "interrupts": int(result.interrupts)}
        if self.hoist is not None:
            from shapegen.firmware.s7200 import SCHEDULE_WORDS
            v = result.memory["V"]

            def word(name):
                a = int(SCHEDULE_WORDS[name][2:])
                return int.from_bytes(v[a:a + 2], "big", signed=True)
            self.segment = word("latched_segment")
            info["schedule"] = {"segment": self.segment, "hoist_mm": self.hoist[0],
                                "hoist_fault": self.hoist[1], "hoist_raw": self.hoist[2],
                                "hoist_status": word("status"),
                                "reading_segment": word("reading_segment")}   # at the run's end
        return ControllerRun(edges, int(result.interrupts_lost), info)


class RenderedS7Schedule(_PrivateRender):
    """Render a hoist-length schedule for the S7-200 into a private temporary directory."""

    def __init__(self, doc: dict, tick_us: int, psoc_options=None, hoist_input=None, **render_kw):
        from shapegen.firmware.render import render_schedule_tree
        super().__init__("s7-200", lambda out: render_schedule_tree(
            doc, "s7-200", tick_us, out, psoc_options, hoist_input=hoist_input, **render_kw))
