"""The PSoC 5LP path: the GENERATED C core, compiled for the host, driven by the timer model.

A rendered directory (``shapegen render --target psoc5lp``, or a user's tree exactly as it is
on disk) is compiled with :func:`shapegen.firmware.build.host.build_host_library` together with
``emulator/harness/sg_harness.c``; the harness runs N tick-ISR invocations of the real
``sg_core_tick()`` with the operator's input changes at given invocation indices and records
every change of the outputs. The timer model turns invocation indices into real times. The
toggle table the emulation runs is the one COMPILED from the tree (``sg_default_table`` of
its ``shaper_table.h``), so a hand edit there changes the emulation; the table check that
``main.c`` makes before it starts the tick interrupt (shape and CRC) is made here too, and a
table that fails it is an error, as it would not run on the target either.
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapegen.errors import UserError
from shapegen.firmware.build.host import build_host_library
from shapegen.firmware.render import load_manifest, render_tree

from emulator.operator import INPUTS, OperatorScript
from emulator.timer import TimerModel

HARNESS_C = Path(__file__).with_name("harness") / "sg_harness.c"
SCHEDULE_HARNESS_C = Path(__file__).with_name("harness") / "sg_schedule_harness.c"
#: The hoist encoder's faults (sg_schedule_harness.c): a reading every tick, none since
#: longer than the schedule's max age, or readings flagged invalid by the encoder.
HOIST_FAULTS = {"none": 0, "stale": 1, "invalid": 2}
INPUT_BITS = {"joy_fwd": 1, "joy_rev": 2, "shaped": 4, "safety_ok": 8}
OUTPUTS = ("run", "dir_fwd", "dir_rev")
OUTPUT_BITS = {"run": 1, "dir_fwd": 2, "dir_rev": 4}
#: Ticks run before the press (t = 0): the core starts idle with its dead time elapsed, so a
#: few ticks of standstill are enough for the press to be a press from standstill.
PRE_ROLL_TICKS = 5
_ERRORS = {-1: "the toggle table is not valid (odd count, t_0 = 0, strictly increasing)",
           -2: "SG_TABLE_CRC does not match the table (a hand edit without recomputing the CRC); "
               "main.c would refuse to start the tick interrupt",
           -3: "too many output changes for the harness buffer",
           -4: "input events out of order",
           -5: "a table of the hoist-length schedule does not verify (sg_schedule_init); main.c "
               "would refuse to start the tick interrupt"}
_LIBS: dict[str, ctypes.CDLL] = {}


def _load(lib_path: Path) -> ctypes.CDLL:
    key = str(lib_path)
    lib = _LIBS.get(key)
    if lib is None:
        lib = ctypes.CDLL(key)
        u32p, u8p = ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(ctypes.c_uint8)
        lib.sgh_table_check.restype = ctypes.c_int32
        lib.sgh_table_check.argtypes = []
        lib.sgh_table_info.restype = ctypes.c_uint32
        lib.sgh_table_info.argtypes = [u32p] * 6 + [ctypes.c_uint32]
        lib.sgh_run.restype = ctypes.c_int32
        lib.sgh_run.argtypes = [ctypes.c_uint32, ctypes.c_uint8, ctypes.c_uint32, u32p, u8p,
                                ctypes.c_uint32, u32p, u8p, u32p]
        lib.sgh_run_ex.restype = ctypes.c_int32
        lib.sgh_run_ex.argtypes = [ctypes.c_uint32, ctypes.c_uint8, ctypes.c_uint32, ctypes.c_uint32,
                                   u32p, u8p, ctypes.c_uint32, u32p, ctypes.c_uint32, u32p, u8p, u32p]
        if hasattr(lib, "sgh_sched_run"):
            lib.sgh_sched_run.restype = ctypes.c_int32
            lib.sgh_sched_run.argtypes = [ctypes.c_uint32, ctypes.c_uint8, ctypes.c_uint32, u32p, u8p,
                                          ctypes.c_uint32, ctypes.c_uint8, ctypes.c_uint32, u32p, u8p,
                                          u32p, u8p]
        _LIBS[key] = lib
    return lib


def _ptr(a: np.ndarray, ctype):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


@dataclass
class ControllerRun:
    """Output edges of one controller run (seconds from the press) and timing bookkeeping."""

    edges: dict                      # output name -> (times_s, levels)
    lost_ticks: int = 0
    info: dict | None = None


def level_changes(times_s, levels):
    """(times, levels) at each change of an output that is off before the first sample."""
    lv = np.asarray(levels, bool)
    ch = lv != np.concatenate([[False], lv[:-1]])
    return times_s[ch], lv[ch]


def output_edges(times_s, bits) -> dict:
    """Each output's edges (:class:`ControllerRun` ``edges``) from the output bits sampled at
    ``times_s``."""
    return {name: level_changes(times_s, (bits & OUTPUT_BITS[name]) != 0) for name in OUTPUTS}


class PsocTarget:
    """A compiled rendered tree, ready to run maneuvers."""

    target = "psoc5lp"

    def __init__(self, directory: Path | str, param: str = "firmware"):
        d = Path(directory)
        manifest = load_manifest(d, param, target="psoc5lp")
        for name in ("shaper_core.c", "shaper_core.h", "shaper_table.h"):
            if not (d / name).is_file():
                raise UserError(f"{param}: {d} is not a rendered psoc5lp tree (no {name})", param=param)
        self.directory = d
        self.manifest = manifest
        self.schedule = manifest.get("schedule") if isinstance(manifest.get("schedule"), dict) else None
        if self.schedule is not None and not (d / "shaper_schedule.h").is_file():
            raise UserError(f"{param}: {d}: the manifest has a schedule but the tree has no "
                            f"shaper_schedule.h; re-render it", param=param)
        self.hoist = None            # (millimetres, fault) for a scheduled tree: set_hoist()
        self.segment = None          # the segment the last run's press latched
        extra = [HARNESS_C] + ([SCHEDULE_HARNESS_C] if self.schedule is not None else [])
        self.lib_path = build_host_library(d, extra_sources=extra)
        lib = _load(self.lib_path)
        vals = [ctypes.c_uint32() for _ in range(5)]
        buf = np.zeros(4096, dtype=np.uint32)
        count = lib.sgh_table_info(*[ctypes.byref(v) for v in vals], _ptr(buf, ctypes.c_uint32), buf.size)
        tick_us, dead, msh, crc_stored, crc_computed = (v.value for v in vals)
        self.tick_s = tick_us * 1e-6
        self.tick_us = int(tick_us)
        self.dead_time_ticks = int(dead)
        self.min_safe_hold_ticks = int(msh)
        self.toggle_ticks = buf[:count].astype(np.int64)
        check = lib.sgh_table_check()
        if check != 0:
            raise UserError(f"{param}: {d / 'shaper_table.h'}: {_ERRORS.get(check, check)} "
                            f"(stored CRC 0x{crc_stored:04X}, computed 0x{crc_computed:04X})", param=param)

    def set_hoist(self, length_m: float, fault: str = "none", param: str = "hoisting_length_m") -> int:
        """Feed a scheduled tree's hoist-encoder input: the plant's hoisting length at the
        encoder's 1 mm resolution, with an optional fault. Returns the segment the firmware's
        rule should select (:func:`shapegen.firmware.schedule.segment_for_mm`), whose table
        then becomes the ideal the run is judged by."""
        from shapegen.firmware.schedule import HOIST_MM_MAX, segment_for_mm
        if self.schedule is None:
            raise UserError(f"{param}: {self.directory} has no hoist-length schedule", param=param)
        if fault not in HOIST_FAULTS:
            raise UserError(f"hoist_fault: must be one of {', '.join(HOIST_FAULTS)}, got {fault!r}", param="hoist_fault")
        mm = int(round(float(length_m) * 1000.0))
        if not 0 <= mm <= HOIST_MM_MAX:
            raise UserError(f"{param}: {length_m} m is beyond the hoist encoder's range", param=param)
        self.hoist = (mm, fault)
        return segment_for_mm(self.schedule["bounds_mm"], mm, fault == "none")

    def _expected(self) -> dict | None:
        if self.hoist is None:
            return None
        from shapegen.firmware.schedule import segment_for_mm
        mm, fault = self.hoist
        i = segment_for_mm(self.schedule["bounds_mm"], mm, fault == "none")
        return None if i == 0 else self.schedule["segments"][i - 1]

    @property
    def reference_ticks(self) -> np.ndarray:
        """The table the tree was rendered from (the manifest): the ideal the run is judged by.
        Scheduled: the table of the segment the hoist reading selects (the fallback's is the
        tree's own)."""
        seg = self._expected()
        if seg is not None:
            return np.asarray(seg["toggle_ticks"], dtype=np.int64)
        return np.asarray(self.manifest.get("toggle_ticks", self.toggle_ticks), dtype=np.int64)

    @property
    def min_safe_hold_ticks(self) -> int:
        seg = self._expected()
        return int(seg["min_safe_hold_ticks"]) if seg is not None else self._min_safe_hold_ticks

    @min_safe_hold_ticks.setter
    def min_safe_hold_ticks(self, value: int) -> None:
        self._min_safe_hold_ticks = int(value)

    def run(self, script: OperatorScript, t_end_s: float, timer: TimerModel,
            rng: np.random.Generator | None = None, aborts_s=(), start_now: int = 0) -> ControllerRun:
        """Run the core from ``PRE_ROLL_TICKS`` before the press to ``t_end_s`` after it.

        ``aborts_s``: bench-link aborts, each taking effect on the first tick at or after its
        time; ``start_now``: the core's tick counter at the first tick (the 2^32 wrap).
        """
        if abs(timer.period_s - self.tick_s) > 1e-12:
            raise UserError(f"tick_us: the firmware was rendered for {self.tick_us} us ticks, "
                            f"not {timer.period_s * 1e6:g} us", param="tick_us")
        n_ticks = PRE_ROLL_TICKS + int(np.ceil(t_end_s / timer.true_period_s)) + 2
        sched = timer.schedule(-PRE_ROLL_TICKS, n_ticks, rng)
        level = script.initial_levels
        bits0 = sum(INPUT_BITS[k] for k in INPUTS if level[k])
        ev_t = np.array([e[0] for e in script.events], float)
        ev_bits = []
        cur = dict(level)
        for _t, name, lv in script.events:
            cur[name] = bool(lv)
            ev_bits.append(sum(INPUT_BITS[k] for k in INPUTS if cur[k]))
        ev_idx = sched.first_at_or_after(ev_t).astype(np.uint32) if ev_t.size else np.zeros(0, np.uint32)
        ev_bits_a = np.asarray(ev_bits, dtype=np.uint8)
        n_inv = sched.entry_s.size
        longest = max([len(self.toggle_ticks)] + [int(x["count"]) for x in (self.schedule or {}).get("segments", [])])
        max_out = 4 * (longest + 4) * max(1, ev_t.size) + 64
        n_out = ctypes.c_uint32()
        lib = _load(self.lib_path)
        ab_idx = np.ascontiguousarray(np.sort(sched.first_at_or_after(np.asarray(aborts_s, float)))
                                      if len(aborts_s) else np.zeros(0), dtype=np.uint32)
        max_out += 8 * ab_idx.size
        out_idx = np.zeros(max_out, dtype=np.uint32)
        out_bits = np.zeros(max_out, dtype=np.uint8)
        if self.hoist is not None:
            if ab_idx.size or start_now:
                raise UserError("firmware: aborts and a shifted tick counter are not emulated "
                                "with the hoist-length schedule", param="firmware")
            seg = ctypes.c_uint8()
            rc = lib.sgh_sched_run(n_inv, bits0, ev_idx.size, _ptr(ev_idx, ctypes.c_uint32),
                                   _ptr(ev_bits_a, ctypes.c_uint8), self.hoist[0],
                                   HOIST_FAULTS[self.hoist[1]], max_out,
                                   _ptr(out_idx, ctypes.c_uint32), _ptr(out_bits, ctypes.c_uint8),
                                   ctypes.byref(n_out), ctypes.byref(seg))
            self.segment = None if seg.value == 0xFF else int(seg.value)
        else:
            rc = lib.sgh_run_ex(n_inv, bits0, int(start_now) & 0xFFFFFFFF, ev_idx.size,
                                _ptr(ev_idx, ctypes.c_uint32), _ptr(ev_bits_a, ctypes.c_uint8),
                                ab_idx.size, _ptr(ab_idx, ctypes.c_uint32), max_out,
                                _ptr(out_idx, ctypes.c_uint32), _ptr(out_bits, ctypes.c_uint8),
                                ctypes.byref(n_out))
        if rc != 0:
            raise UserError(f"firmware: {self.directory}: {_ERRORS.get(rc, rc)}", param="firmware")
        k = n_out.value
        times = sched.entry_s[out_idx[:k]]
        bits = out_bits[:k]
        edges = output_edges(times, bits)
        info = {"invocations": int(n_inv), "hardware_ticks": int(n_ticks)}
        if self.hoist is not None:
            info["schedule"] = {"segment": self.segment, "hoist_mm": self.hoist[0],
                                "hoist_fault": self.hoist[1]}
        return ControllerRun(edges, sched.lost_ticks, info)


class _PrivateRender:
    """A tree rendered into a private temporary directory (removed by :meth:`cleanup`, or on
    leaving a ``with`` block); a render that fails leaves nothing behind."""

    def __init__(self, target: str, render):
        self._tmp = Path(tempfile.mkdtemp(prefix="shapegen-emulate-"))
        self.directory = self._tmp / target
        try:
            self.manifest = render(self.directory)
        except BaseException:
            self.cleanup()
            raise

    def cleanup(self) -> None:
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.cleanup()


class RenderedSchedule(_PrivateRender):
    """Render a hoist-length schedule (psoc5lp) into a private temporary directory."""

    def __init__(self, doc: dict, tick_us: int, psoc_options=None, **render_kw):
        from shapegen.firmware.render import render_schedule_tree
        super().__init__("psoc5lp", lambda out: render_schedule_tree(doc, "psoc5lp", tick_us, out,
                                                                     psoc_options, **render_kw))


class RenderedShaper(_PrivateRender):
    """Render a shaper into a private temporary directory (removed by :meth:`cleanup`)."""

    def __init__(self, times_s, amplitudes, meta: dict, target: str, tick_us: int, psoc_options=None,
                 **render_kw):
        super().__init__(target, lambda out: render_tree(times_s, amplitudes, meta, target, tick_us, out,
                                                         psoc_options=psoc_options, **render_kw))
