"""The PSoC 5LP path with the processor in the loop: the linked Cortex-M3 image runs.

``--cpu host`` (:mod:`emulator.targets.psoc5lp`) compiles the generated core for the host and calls
its tick function once per tick. ``--cpu cortex-m3`` (this module) builds the image exactly as
``shapegen build`` links it (:func:`shapegen.firmware.build.cortexm3.build_image`: same flags, same
linker script, the same register stand-ins of the PSoC API, ``SG_FIR_COMPARISON`` off), loads
it into unicorn at its reset vector and lets it run: the start-up code copies ``.data`` and
clears ``.bss``, ``main()`` calls ``sg_app_init()`` (which installs the tick ISR with
``isr_StartEx`` and starts the timer) and then loops over ``bench_link_poll()``. The timer
model raises the tick interrupt; the kernel (``emulator/targets/harness/cm3_pil.c``, compiled at run
time against the unicorn library) enters the ISR through the vector table with the
Cortex-M3's exception entry and return, and the main loop runs for the cycles the ISR leaves
at ``cpu_clock_hz``. Pins, the timer status register, the UART and the EEPROM are register
stand-ins the operator script, the bench link and the EEPROM file act on.

What this catches that the host build cannot: an ISR that never clears the timer's interrupt
(an interrupt storm), a pin written wrongly or not at all, a main loop that never services the
UART, a compiler difference between x86 and Thumb-2, a fault in ``main.c``'s start-up.

Images are cached by the content of everything that goes into them (sources, the rendered
stand-in, flags, linker script, compiler identity), so a second run does not recompile.

Size (≈ 600 lines): one target is one controller model — image loading, the register stand-ins,
the NVIC/timer semantics and the maneuver driver belong together; the per-block work is in C
(harness/cm3_pil.c).
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import subprocess
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapegen.errors import UserError
from shapegen.firmware.render import load_manifest
from shapegen.firmware.schedule import HOIST_ERROR_BIT, HOIST_MM_MAX as HOIST_MM_MASK

from emulator.operator import INPUTS, OperatorScript
from emulator.targets.psoc5lp import INPUT_BITS, PRE_ROLL_TICKS, ControllerRun, output_edges
from emulator.timer import TimerModel

KERNEL_C = Path(__file__).with_name("harness") / "cm3_pil.c"
DEFAULT_CPU_CLOCK_HZ = 64e6
#: How long the start-up may take before the timer must be running (s of CPU time).
BOOT_LIMIT_S = 0.5
#: An ISR that runs longer than this many tick periods does not return.
HUNG_ISR_PERIODS = 100
STOPS = {0: None, 1: "interrupt storm", 2: "fault", 3: "ISR did not return", 4: "no vector",
         5: "timer not started"}
STATS = ("cycles", "instructions", "main_instructions", "isr_instructions", "idle_cycles",
         "exception_cycles", "timer_start", "raises", "lost", "entries", "uc_err", "fault_pc",
         "rx_overflows", "timer_period", "in_isr", "raise_index", "rx_pending", "tx_pending",
         "spare0", "spare1")
INPUT_ROLE_OF_BIT = ("joy_fwd", "joy_rev", "mode", "safety")   # input bits 1, 2, 4, 8
OUTPUT_ROLES = ("run", "dir_fwd", "dir_rev")

# Cortex-M3 memory map of the image (shapegen.firmware.build.cortexm3) and the stand-in's devices.
# Flash, SRAM, the system control space and the devices are mapped by the kernel.
_PLAIN_MAPS = ((0x40000000, 0x5000), (0x40007000, 0x1000), (0x40009000, 0x7000))


def _cache_root() -> Path:
    """The user's private build cache (shapegen.firmware.build.cache: 0700, checked), never /tmp."""
    from shapegen.firmware.build.cache import cache_root
    return cache_root()


# ---------------------------------------------------------------------------- the kernel

_KERNEL = None


def kernel() -> ctypes.CDLL:
    """The PIL kernel compiled against the unicorn library the binding uses (cached)."""
    global _KERNEL
    if _KERNEL is not None:
        return _KERNEL
    from shapegen.firmware.build.native import unicorn_library
    k = unicorn_library(KERNEL_C, "cm3-pil-kernel", "cpu_cortex_m3")
    vp, u32, u64, u8p = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_uint64, ctypes.POINTER(ctypes.c_uint8)
    k.pil_new.restype = vp
    k.pil_new.argtypes = [vp, u32, u32, u32, u32, u32, u32, u8p, u8p]
    k.pil_free.argtypes = [vp]
    k.pil_reset.argtypes = [vp]
    k.pil_set_schedule.argtypes = [vp, u32, ctypes.POINTER(u64), u8p, u64, u64]
    k.pil_set_inputs.argtypes = [vp, ctypes.c_uint8]
    k.pil_rx_queue.argtypes = [vp, u64, u8p, u32]
    k.pil_rx_queue.restype = ctypes.c_int
    k.pil_run.argtypes = [vp, u64, u64]
    k.pil_run.restype = ctypes.c_int
    k.pil_stats.argtypes = [vp, ctypes.POINTER(u64)]
    k.pil_take_isr.argtypes = [vp, ctypes.POINTER(u32), ctypes.POINTER(u32), u32]
    k.pil_take_isr.restype = u32
    k.pil_take_edges.argtypes = [vp, ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(u64), u8p, u32]
    k.pil_take_edges.restype = u32
    k.pil_take_tx.argtypes = [vp, u8p, u32]
    k.pil_take_tx.restype = u32
    k.pil_eeprom.argtypes = [vp]
    k.pil_eeprom.restype = vp
    k.pil_eeprom_dirty.argtypes = [vp]
    k.pil_eeprom_dirty.restype = ctypes.c_int
    k.pil_out_bits.argtypes = [vp]
    k.pil_out_bits.restype = ctypes.c_uint8
    k.pil_rx_drop.argtypes = [vp, u32]
    k.pil_block_count.argtypes = [u8p, u32]
    k.pil_block_count.restype = u32
    _KERNEL = k
    return k


def _ptr(a: np.ndarray, ctype):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


# ---------------------------------------------------------------------------- the image

@dataclass
class LinkedImage:
    """The image ``shapegen build`` links for a tree, as the emulator loads it."""

    flash: bytes
    symbols: dict
    sizes: dict
    text_bytes: int
    data_bytes: int
    bss_bytes: int
    key: str
    built: bool          # compiled by this call (False: from the cache)


def linked_image(tree: Path, manifest: dict) -> LinkedImage:
    """The tree's Cortex-M3 image as ``shapegen build`` links it, with its symbols, symbol
    sizes and flash bytes, from the build cache (keyed by the bytes of the tree, the
    rendered stand-in, the flags and the toolchain) or built on a miss."""
    from shapegen.firmware.build import cache as buildcache
    from shapegen.firmware.build import cortexm3 as c
    tree = Path(tree)
    if not c.have_toolchain():
        raise UserError(f"cpu_cortex_m3: the cross compiler {c.ARM_CC} is not installed "
                        f"(install gcc-arm-none-eabi)", param="cpu_cortex_m3")
    inputs = c.support_files(tree, manifest)
    for p in sorted(tree.glob("*.[ch]")):
        inputs[f"tree/{p.name}"] = p.read_bytes()
    inputs["manifest.json"] = json.dumps(manifest.get("psoc5lp"), sort_keys=True).encode()
    flags = [*c.TARGET_FLAGS, "-Icm3", "-Itree", *c.LINK_FLAGS, "-Tlink.ld", "-lc", "-lgcc"]
    built = []

    def build(work: Path, out: Path) -> None:
        try:
            img = c.build_image(work / "tree", manifest, work / "image")
        except c.BuildError as exc:
            raise UserError(f"firmware: {tree}: the Cortex-M3 image does not build: {exc}", param="firmware") from None
        sizes = {}
        nm = subprocess.run([c.ARM_NM, "-S", str(img.elf)], capture_output=True, text=True).stdout
        for line in nm.splitlines():
            parts = line.split()
            if len(parts) == 4:
                sizes[parts[3]] = int(parts[1], 16)
        out.write_text(json.dumps({"flash": img.flash.hex(), "symbols": dict(img.symbols),
                                   "sizes": sizes, "text": img.text_bytes, "data": img.data_bytes,
                                   "bss": img.bss_bytes}))
        built.append(True)

    path = buildcache.get_or_build("cm3-pil-image", inputs, flags, build, tools=[c.ARM_CC],
                                   suffix=".json")
    meta = json.loads(path.read_text())
    return LinkedImage(bytes.fromhex(meta["flash"]), meta["symbols"], meta["sizes"], meta["text"],
                       meta["data"], meta["bss"], path.stem, bool(built))


# ---------------------------------------------------------------------------- the machine

class Cm3Machine:
    """One powered-on PSoC 5LP running a linked image under the PIL kernel."""

    def __init__(self, image: LinkedImage, manifest: dict, inputs: int = 0, eeprom: bytes | None = None):
        from unicorn import UC_ARCH_ARM, UC_MODE_MCLASS, UC_MODE_THUMB, Uc
        from unicorn import arm_const as A

        self.k = k = kernel()
        self.image = image
        uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M3)
        for base, size in _PLAIN_MAPS:
            uc.mem_map(base, size)
        self.uc = uc
        sym, size = image.symbols, image.sizes
        for name in ("main", "_sdata", "_ebss"):
            if name not in sym:
                raise UserError(f"firmware: the linked image has no symbol {name!r}", param="firmware")
        pins = list((manifest.get("psoc5lp") or {}).get("pins", {}).keys())
        try:
            in_pin = (ctypes.c_uint8 * 4)(*(pins.index(r) for r in INPUT_ROLE_OF_BIT))
            out_pin = (ctypes.c_uint8 * 3)(*(pins.index(r) for r in OUTPUT_ROLES))
        except ValueError:
            raise UserError("firmware: shapegen_project.json: psoc5lp.pins lacks a role", param="firmware") from None
        main = sym["main"]
        self.h = k.pil_new(uc._uch, main, main + max(int(size.get("main", 0)), 2), sym["_sdata"],
                           sym["_ebss"], 0, len(pins), in_pin, out_pin)
        if not self.h:
            raise UserError("cpu_cortex_m3: the PIL kernel could not attach to unicorn", param="cpu_cortex_m3")
        # Freed before unicorn closes the engine (finalizers run newest first at exit).
        self._free = weakref.finalize(self, k.pil_free, self.h)
        uc.mem_write(0, image.flash)
        k.pil_reset(self.h)
        if eeprom is not None:
            ctypes.memmove(k.pil_eeprom(self.h), bytes(eeprom)[:2048], min(len(eeprom), 2048))
        k.pil_set_inputs(self.h, inputs)
        self._st = (ctypes.c_uint64 * len(STATS))()

    def close(self) -> None:
        if getattr(self, "h", None):
            self._free()
            self.h = None

    def stats(self) -> dict:
        self.k.pil_stats(self.h, self._st)
        return dict(zip(STATS, (int(v) for v in self._st)))

    def take_isr(self) -> tuple[np.ndarray, np.ndarray]:
        out_i, out_c = [], []
        while True:
            a = np.zeros(65536, np.uint32)
            b = np.zeros(65536, np.uint32)
            n = self.k.pil_take_isr(self.h, _ptr(a, ctypes.c_uint32), _ptr(b, ctypes.c_uint32), a.size)
            out_i.append(a[:n])
            out_c.append(b[:n])
            if n < a.size:
                return np.concatenate(out_i), np.concatenate(out_c)

    def take_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rq, cy, bi = [], [], []
        while True:
            r = np.zeros(16384, np.int32)
            c = np.zeros(16384, np.uint64)
            b = np.zeros(16384, np.uint8)
            n = self.k.pil_take_edges(self.h, _ptr(r, ctypes.c_int32), _ptr(c, ctypes.c_uint64),
                                      _ptr(b, ctypes.c_uint8), r.size)
            rq.append(r[:n])
            cy.append(c[:n])
            bi.append(b[:n])
            if n < r.size:
                return np.concatenate(rq), np.concatenate(cy), np.concatenate(bi)

    def take_tx(self) -> bytes:
        buf = (ctypes.c_uint8 * 4096)()
        out = b""
        while True:
            n = self.k.pil_take_tx(self.h, buf, 4096)
            out += bytes(buf[:n])
            if n < 4096:
                return out

    def eeprom(self) -> bytes:
        return ctypes.string_at(self.k.pil_eeprom(self.h), 2048)

    def eeprom_dirty(self) -> bool:
        return bool(self.k.pil_eeprom_dirty(self.h))

    def out_bits(self) -> int:
        return int(self.k.pil_out_bits(self.h))

    def set_inputs(self, bits: int) -> None:
        self.k.pil_set_inputs(self.h, bits & 0xFF)

    def queue_rx(self, rel_cycle: int, data: bytes) -> None:
        buf = (ctypes.c_uint8 * max(len(data), 1)).from_buffer_copy(bytes(data) or b"\0")
        if self.k.pil_rx_queue(self.h, int(rel_cycle), buf, len(data)) != 0:
            raise MemoryError("PIL kernel: RX queue")

    def set_schedule(self, rel: np.ndarray, inputs: np.ndarray, period_cycles: int, isr_limit: int) -> None:
        rel = np.ascontiguousarray(rel, np.uint64)
        inputs = np.ascontiguousarray(inputs, np.uint8)
        self.k.pil_set_schedule(self.h, rel.size, _ptr(rel, ctypes.c_uint64), _ptr(inputs, ctypes.c_uint8),
                                int(period_cycles), int(isr_limit))

    def run(self, end_rel: int, boot_limit: int) -> str | None:
        """Run to ``end_rel`` cycles after the timer started; the reason it stopped early, if
        it did (None = it got there)."""
        return STOPS.get(self.k.pil_run(self.h, int(end_rel), int(boot_limit)), "fault")

    def fault_text(self, st: dict) -> str:
        from unicorn import UcError
        return f"at PC 0x{st['fault_pc']:08X} ({UcError(st['uc_err']) if st['uc_err'] else 'no vector'})"


def block_instruction_count(code: bytes) -> int:
    """The kernel's count of a straight run of Thumb-2 code (tests: equal to cortexm3's)."""
    buf = (ctypes.c_uint8 * max(len(code), 1)).from_buffer_copy(bytes(code) or b"\0")
    return int(kernel().pil_block_count(buf, len(code)))


# ---------------------------------------------------------------------------- the target

class Cm3Target:
    """A rendered tree's Cortex-M3 image, ready to run maneuvers (the ``--cpu cortex-m3`` face
    of :class:`emulator.targets.psoc5lp.PsocTarget`)."""

    target = "psoc5lp"
    cpu = "cortex-m3"

    def __init__(self, directory: Path | str, param: str = "firmware",
                 cpu_clock_hz: float = DEFAULT_CPU_CLOCK_HZ):
        d = Path(directory)
        manifest = load_manifest(d, param, target="psoc5lp")
        for name in ("main.c", "shaper_core.c", "shaper_core.h", "shaper_table.h", "bench_link.c"):
            if not (d / name).is_file():
                raise UserError(f"{param}: {d} is not a rendered psoc5lp tree (no {name})", param=param)
        if not (math.isfinite(cpu_clock_hz) and 1e6 <= cpu_clock_hz <= 1e9):
            raise UserError(f"[psoc5lp] cpu_clock_hz: must be between 1e6 and 1e9, got {cpu_clock_hz!r}")
        self.directory = d
        self.param = param
        self.manifest = manifest
        self.clock_hz = float(cpu_clock_hz)
        try:
            self.tick_us = int(manifest["tick_us"])
            self.dead_time_ticks = int(manifest.get("dead_time_ticks", 0))
            self.min_safe_hold_ticks = int(manifest["min_safe_hold_ticks"])
            self.toggle_ticks = np.asarray(manifest["toggle_ticks"], dtype=np.int64)
            psoc = manifest["psoc5lp"]
            self.timer_clock_hz = float(psoc["timer_clock_hz"])
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{param}: {d / 'shapegen_project.json'} lacks {exc}", param=param) from None
        self.tick_s = self.tick_us * 1e-6
        self.image = linked_image(d, manifest)

    @property
    def reference_ticks(self) -> np.ndarray:
        return self.toggle_ticks

    def machine(self, inputs: int = 0, eeprom: bytes | None = None) -> Cm3Machine:
        return Cm3Machine(self.image, self.manifest, inputs, eeprom)

    def check_period(self, m: Cm3Machine, period_s: float) -> None:
        """The period main.c programs must be the one the timer model ticks at."""
        st = m.stats()
        programmed = (st["timer_period"] + 1) / self.timer_clock_hz
        if abs(programmed - period_s) > 1e-9:
            raise UserError(f"{self.param}: {self.directory / 'main.c'} programs the timer for "
                            f"{programmed * 1e6:g} us, the tick is {period_s * 1e6:g} us", param=self.param)

    def boot(self, m: Cm3Machine) -> None:
        """Reset to the instant the timer starts (sg_app_init done, main loop entered)."""
        stop = m.run(0, int(BOOT_LIMIT_S * self.clock_hz))
        st = m.stats()
        if stop == "timer not started":
            raise UserError(f"{self.param}: {self.directory}: the image did not start the tick timer "
                            f"within {BOOT_LIMIT_S:g} s of reset (main.c refuses a table that fails "
                            f"its shape or CRC check, or Timer_Start is missing)", param=self.param)
        if stop is not None:
            raise UserError(f"{self.param}: {self.directory}: the image stopped during start-up: "
                            f"{stop} {m.fault_text(st)}", param=self.param)

    def run(self, script: OperatorScript, t_end_s: float, timer: TimerModel,
            rng: np.random.Generator | None = None, aborts_s=(), start_now: int = 0) -> ControllerRun:
        """Run the image from reset through ``PRE_ROLL_TICKS`` before the press to ``t_end_s``.

        ``aborts_s``: bench-link aborts (an ABORT frame arrives on the UART just after the tick
        before the first tick at or after each time, so the main loop has parsed it when that
        tick runs). ``start_now``: the core's tick counter at the first tick (the 2^32 wrap).
        """
        if abs(timer.period_s - self.tick_s) > 1e-12:
            raise UserError(f"tick_us: the firmware was rendered for {self.tick_us} us ticks, "
                            f"not {timer.period_s * 1e6:g} us", param="tick_us")
        f = self.clock_hz
        n_ticks = PRE_ROLL_TICKS + int(np.ceil(t_end_s / timer.true_period_s)) + 2
        sched = timer.schedule(-PRE_ROLL_TICKS, n_ticks, rng)
        level = script.initial_levels
        bits0 = sum(INPUT_BITS[k] for k in INPUTS if level[k])
        n_inv = sched.entry_s.size
        in_bits = np.full(n_inv, bits0, np.uint8)
        cur = dict(level)
        ev_t = np.array([e[0] for e in script.events], float)
        ev_idx = sched.first_at_or_after(ev_t) if ev_t.size else np.zeros(0, int)
        for (_t, name, lv), i in zip(script.events, ev_idx):
            cur[name] = bool(lv)
            in_bits[int(i):] = sum(INPUT_BITS[k] for k in INPUTS if cur[k])
        # The timer starts one period before its first terminal count.
        t0 = timer.phase_s + (-PRE_ROLL_TICKS - 1) * timer.true_period_s
        rel = np.rint((sched.entry_s - t0) * f).astype(np.uint64)
        period_cycles = int(round(timer.true_period_s * f))
        m = self.machine(bits0)
        try:
            m.set_schedule(rel, in_bits, 0, HUNG_ISR_PERIODS * period_cycles)
            self.boot(m)
            if start_now:
                self._set_now(m, start_now)
            if len(aborts_s):
                from shapegen.bench import protocol as P
                idx = sched.first_at_or_after(np.asarray(aborts_s, float))
                for seq, j in enumerate(np.asarray(idx, int)):
                    if 1 <= j < n_inv:
                        m.queue_rx(int(rel[j - 1]) + 1, P.encode_command(seq & P.SEQ_MASK, P.Op.ABORT))
            stop = m.run(int(rel[-1]) + period_cycles // 2, 0)
            self.check_period(m, timer.period_s)
            st = m.stats()
            req, cyc, bits = m.take_edges()
            isr_instr, isr_cycles = m.take_isr()
        finally:
            m.close()
        start = st["timer_start"]
        times = np.where(req >= 0, sched.entry_s[np.clip(req, 0, n_inv - 1)],
                         t0 + (cyc.astype(np.float64) - start) / f)
        edges = output_edges(times, bits)
        cpu = cpu_figures(st, isr_instr, isr_cycles, f, stop, m.fault_text(st) if stop else "")
        return ControllerRun(edges, sched.lost_ticks,
                             {"invocations": int(n_inv), "hardware_ticks": int(n_ticks), "cpu": cpu})

    def _set_now(self, m: Cm3Machine, now: int) -> None:
        """The core's tick counter, set before the first tick (tests of the 2^32 wrap)."""
        off = now_offset(self.directory, self.image)
        addr = self.image.symbols["g_core"] + off
        m.uc.mem_write(addr, int(now & 0xFFFFFFFF).to_bytes(4, "little"))


def now_offset(tree: Path, image: LinkedImage) -> int:
    """offsetof(sg_core_t, now) in the Cortex-M3 ABI, from the cross compiler itself."""
    from shapegen.firmware.build import cortexm3 as c
    with tempfile.TemporaryDirectory(prefix="sg-off-") as tmp:
        src = Path(tmp) / "off.c"
        src.write_text('#include <stddef.h>\n#include "shaper_core.h"\n'
                       'const unsigned sg_off_now = offsetof(sg_core_t, now);\n')
        obj = Path(tmp) / "off.o"
        binf = Path(tmp) / "off.bin"
        subprocess.run([c.ARM_CC, "-mcpu=cortex-m3", "-mthumb", "-c", f"-I{tree}", str(src), "-o", str(obj)],
                       check=True, capture_output=True)
        subprocess.run([c.ARM_OBJCOPY, "-O", "binary", "-j", ".rodata", str(obj), str(binf)],
                       check=True, capture_output=True)
        return int.from_bytes(binf.read_bytes()[:4], "little")


def cpu_figures(st: dict, isr_instr: np.ndarray, isr_cycles: np.ndarray, clock_hz: float,
                stop: str | None, fault: str = "") -> dict:
    """The ``cpu`` block of the emulate JSON (interfaces.md) and a few extras."""
    total = max(st["cycles"], 1)
    main = st["main_instructions"] + st["idle_cycles"]
    out = {
        "isr_instructions": {"max": int(isr_instr.max()) if isr_instr.size else 0,
                             "p50": float(np.median(isr_instr)) if isr_instr.size else 0.0},
        "isr_time_us": {"max": round(float(isr_cycles.max()) / clock_hz * 1e6, 4) if isr_cycles.size else 0.0},
        "main_loop_share": round(main / total, 6),
        "lost_interrupts": int(st["lost"]),
        "isr_entries": int(st["entries"]),
        "timer_interrupts": int(st["raises"]),
        "clock_hz": float(clock_hz),
        "instructions": int(st["instructions"]),
        "problem": None,
    }
    if stop == "interrupt storm":
        out["problem"] = (f"interrupt storm: {st['entries']} ISR entries for {st['raises']} timer "
                          f"interrupts (the tick ISR does not clear the timer's interrupt; the run "
                          f"was stopped)")
    elif stop is not None:
        out["problem"] = f"{stop} {fault}".strip()
    elif st["lost"]:
        out["problem"] = f"{st['lost']} tick interrupts lost (raised while one was pending)"
    return out


# ---------------------------------------------------------------------------- the bench

def _read_eeprom_file(path: Path | None, param: str = "eeprom") -> bytes | None:
    """The EEPROM image a previous run left (never through a symbolic link)."""
    if path is None:
        return None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise UserError(f"{param}: cannot read {path} ({exc.strerror})", param=param) from None
    try:
        import stat
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UserError(f"{param}: {path} is not a regular file", param=param)
        return os.read(fd, 2048)
    finally:
        os.close(fd)


def _write_eeprom_file(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o600)
    try:
        import stat
        if stat.S_ISREG(os.fstat(fd).st_mode):
            os.pwrite(fd, data, 0)
    finally:
        os.close(fd)


class Cm3BenchController:
    """The virtual bench controller of ``emulate --serve --cpu cortex-m3``: the image's UART
    on the wire, its EEPROM in a file, its tick from the wall clock (the interface of
    :class:`emulator.virtual_bench.controller.VirtualController` that :mod:`emulator.virtual_bench.serve` drives).

    Received bytes enter the UART buffer one byte time (10 bits at ``baud``) apart; what the
    firmware writes to the TX data register is what :meth:`transmit` returns. A committed
    table is in the EEPROM file, so a restart ("power cycle") boots the stored table.
    """

    def __init__(self, src_dir, eeprom_path=None, eeprom_param: str = "eeprom", baud: int = 115200,
                 cpu_clock_hz: float = DEFAULT_CPU_CLOCK_HZ):
        from emulator.virtual_bench.controller import check_controller_file, check_tree
        check_tree(Path(src_dir))
        self.target = Cm3Target(src_dir, "firmware", cpu_clock_hz)
        self.tick_us = self.target.tick_us
        self.eeprom_path = None if eeprom_path is None else Path(eeprom_path)
        self.eeprom_param = eeprom_param
        if self.eeprom_path is not None:
            check_controller_file(self.eeprom_path, eeprom_param, "EEPROM file")
        f = self.target.clock_hz
        self.period_cycles = int(round(self.tick_us * 1e-6 * f))
        self.byte_cycles = max(1, int(round(10.0 / baud * f)))
        self.inputs = {"joy_fwd": 0, "joy_rev": 0, "mode": 1, "safety": 1}
        self.problem: str | None = None
        self.m = None
        self.hoist = None            # (mm, valid): the encoder's frame, or None: no frames
        self.reset()
        # The image's hoist encoder (cm3/project_stub.c: the SPI Master's RX buffer stand-in,
        # a frame word and a pending flag in RAM) exists in scheduled trees only.
        sym = self.m.image.symbols
        self.scheduled = ("schedule" in self.target.manifest and "sg_host_hoist_frame" in sym
                          and "sg_host_hoist_pending" in sym)

    def _bits(self) -> int:
        i = self.inputs
        return (1 if i["joy_fwd"] else 0) | (2 if i["joy_rev"] else 0) | (4 if i["mode"] else 0) \
            | (8 if i["safety"] else 0)

    def reset(self) -> None:
        """Power-on: a fresh core from the reset vector, the EEPROM as the file has it."""
        if self.m is not None:
            self.m.close()
        self.m = self.target.machine(self._bits(), _read_eeprom_file(self.eeprom_path, self.eeprom_param))
        self.m.set_schedule(np.zeros(0, np.uint64), np.zeros(0, np.uint8), self.period_cycles,
                            HUNG_ISR_PERIODS * self.period_cycles)
        self.target.boot(self.m)
        self.rel = 0            # cycles since the timer started
        self.rx_at = 0          # when the wire is free for the next received byte
        self.ticks = 0
        self.problem = None

    def close(self) -> None:
        if self.m is not None:
            self.m.close()
            self.m = None

    def set_inputs(self, **levels: int) -> None:
        for role, value in levels.items():
            if role not in self.inputs:
                raise ValueError(f"unknown input {role!r}")
            self.inputs[role] = 1 if value else 0
        self.m.set_inputs(self._bits())

    def tick(self, n: int = 1, poll: bool = True) -> None:
        """``n`` tick periods of CPU time (the ISR and the main loop share them)."""
        del poll        # the image's own main loop polls
        if self.problem is not None:
            return
        if self.hoist is not None:
            self._post_hoist_frame()
        self.rel += n * self.period_cycles
        stop = self.m.run(self.rel, 0)
        self.ticks += n
        if stop is not None:
            st = self.m.stats()
            self.problem = cpu_figures(st, np.zeros(0), np.zeros(0), self.target.clock_hz, stop,
                                       self.m.fault_text(st))["problem"]
        if self.eeprom_path is not None and self.m.eeprom_dirty():
            _write_eeprom_file(self.eeprom_path, self.m.eeprom())

    def set_hoist(self, mm: int | None, valid: bool = True) -> None:
        """The hoist encoder of a scheduled tree, as the host controller has it
        (:meth:`emulator.virtual_bench.controller.VirtualController.set_hoist`): from now on a
        frame of ``mm`` millimetres (bit 31, the encoder's error flag, unless ``valid``) waits
        in the encoder's RX buffer at the start of every tick, so main.c's ``sg_hoist_poll``
        reads a fresh value each tick; None: no more frames (the reading goes stale)."""
        if not self.scheduled:
            raise UserError(f"hoisting_length_m: {self.target.directory} has no hoist-length schedule "
                            f"(no hoist encoder)", param="hoisting_length_m")
        if mm is not None and not 0 <= int(mm) <= HOIST_MM_MASK:
            raise UserError(f"hoisting_length_m: {mm} mm is beyond the hoist encoder's 24-bit range",
                            param="hoisting_length_m")
        self.hoist = None if mm is None else (int(mm), bool(valid))

    def _post_hoist_frame(self) -> None:
        mm, valid = self.hoist
        sym = self.m.image.symbols
        frame = (mm & HOIST_MM_MASK) | (0 if valid else HOIST_ERROR_BIT)
        self.m.uc.mem_write(int(sym["sg_host_hoist_frame"]), int(frame).to_bytes(4, "little"))
        self.m.uc.mem_write(int(sym["sg_host_hoist_pending"]), b"\x01")

    def output_bits(self) -> int:
        return self.m.out_bits()

    def receive(self, data: bytes) -> int:
        at = max(self.rx_at, self.rel)
        for i, b in enumerate(bytes(data)):
            self.m.queue_rx(at + (i + 1) * self.byte_cycles, bytes([b]))
        self.rx_at = at + len(data) * self.byte_cycles
        return len(data)

    def drop_rx(self, n: int) -> None:
        """``n`` bytes lost before they reached the UART (the wire's FIFO overflowed)."""
        if n > 0:
            self.m.k.pil_rx_drop(self.m.h, int(n))

    def rx_dropped(self) -> int:
        return self.m.stats()["rx_overflows"]

    def rx_room(self) -> int:
        return max(0, 127 - self.m.stats()["rx_pending"])

    def transmit(self, max_bytes: int = 4096) -> bytes:
        return self.m.take_tx()[:max_bytes]
