"""The Cortex-M3 side of ``shapegen build``: cross-compile a rendered psoc5lp tree with
``arm-none-eabi-gcc``, link it bare-metal for the PSoC 5LP memory map, report its size, and
execute its tick handlers in an emulated Cortex-M3 (unicorn) to count instructions.

The tree's PSoC Creator API calls are bound to a stand-in (firmware_templates/psoc5lp/cm3)
whose pin functions do what the generated PSoC code does on memory-mapped port registers,
so the measured ISR is the firmware's own: input pins in, sg_core_tick_bits(), output pins
out, bench-link hooks included. Each tick the harness writes the input pins' PS registers,
calls the ISR as a function and reads the output pins' DR registers back; a second harness
calls the tick handler sg_core_tick_bits() alone. The table commit is measured by driving
the bench link through the stand-in UART registers (:func:`measure_commit`).

Instruction counting uses unicorn's basic-block hook: every block executed adds its number
of Thumb-2 instructions (16- or 32-bit, told apart by the first halfword's top five bits). The
hook is native (``cm3_count.c``, compiled against the binding's libunicorn: a Python callback
per block made a tree's measurement ~15× slower); the Python hook (``native=False``) is the
reference it is tested against, count for count.

Size (≈ 700 lines): the cross build, the linker map and the two instruction-count harnesses share
the image layout; each part is small, the file is the one place that knows the memory map.
"""

from __future__ import annotations

import ctypes
import json
import os
import re
import shutil
import subprocess
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapegen.errors import UserError
from shapegen.firmware.build.host import STRICT_FLAGS, real_paths
from shapegen.firmware.psoc5lp import render_template, template_dir

ARM_CC = os.environ.get("SHAPEGEN_ARM_CC", "arm-none-eabi-gcc")
ARM_SIZE = "arm-none-eabi-size"
ARM_NM = "arm-none-eabi-nm"
ARM_OBJCOPY = "arm-none-eabi-objcopy"
TARGET_FLAGS = ("-mcpu=cortex-m3", "-mthumb", "-Os", *STRICT_FLAGS,
                "-ffunction-sections", "-fdata-sections", "-ffreestanding")
LINK_FLAGS = ("-nostartfiles", "-Wl,--gc-sections", "--specs=nano.specs")

# PSoC 5LP (CY8C58LP): 256 KB flash at 0, 64 KB SRAM straddling 0x20000000.
FLASH_BASE, FLASH_SIZE = 0x00000000, 256 * 1024
RAM_BASE, RAM_SIZE = 0x1FFF8000, 64 * 1024
PERIPH_BASE, PERIPH_SIZE = 0x40000000, 0x10000
SCS_BASE, SCS_SIZE = 0xE000E000, 0x1000   # System Control Space: NVIC, SCB (VTOR)
SCB_VTOR = 0xE000ED08
PIN_DR_BASE = 0x40005100        # CYREG_PRT0_DR; pin n sits on port n, bit 0 (cm3/project.h)
RETURN_ADDR = FLASH_BASE + FLASH_SIZE - 0x10   # never executed: emulation stops there

LINKER_SCRIPT = f"""\
/* shapegen: minimal PSoC 5LP memory map for the size report and the emulated run. */
ENTRY(Reset_Handler)
MEMORY
{{
    FLASH (rx)  : ORIGIN = 0x{FLASH_BASE:08X}, LENGTH = {FLASH_SIZE // 1024}K
    RAM   (rwx) : ORIGIN = 0x{RAM_BASE:08X}, LENGTH = {RAM_SIZE // 1024}K
}}
_estack = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS
{{
    .isr_vector : {{ KEEP(*(.isr_vector)) }} > FLASH
    .text : {{ *(.text*) *(.rodata*) . = ALIGN(4); }} > FLASH
    .ARM.exidx : {{ *(.ARM.exidx*) }} > FLASH
    _sidata = LOADADDR(.data);
    .data : {{ _sdata = .; *(.data*) . = ALIGN(4); _edata = .; }} > RAM AT > FLASH
    .bss (NOLOAD) : {{ _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; }} > RAM
}}
"""


@dataclass
class Image:
    """A linked Cortex-M3 image: the ELF, its flash bytes and its symbols."""

    elf: Path
    flash: bytes
    symbols: dict
    text_bytes: int
    data_bytes: int
    bss_bytes: int


class SymbolTable(dict):
    """The image's symbols (name -> address); a missing one is a :class:`MeasurementError`,
    not a KeyError: the tree and the measurement harness disagree on a function's name."""

    def __missing__(self, name: str):
        raise MeasurementError(f"the linked image has no symbol {name!r} (the tree's sources and "
                               f"the measurement harness do not match; re-render the tree with "
                               f"this shapegen)")


def have_toolchain() -> bool:
    return all(shutil.which(t) for t in (ARM_CC, ARM_SIZE, ARM_NM, ARM_OBJCOPY))


def _run(cmd, what: str, cwd: Path | None = None, places: dict | None = None) -> str:
    """``cmd``'s stdout; a BuildError with its first error line on failure (``places``: tag ->
    directory, to show the user's paths in the log instead of the build copy's)."""
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd)
    except OSError:
        raise UserError(f"{what}: {cmd[0]} not found (install gcc-arm-none-eabi)") from None
    if proc.returncode != 0:
        log = real_paths(proc.stderr, places) if places else proc.stderr
        first = next((ln for ln in log.splitlines() if "error" in ln), log.strip())
        raise BuildError(f"{what} failed: {first.strip()}", log)
    return proc.stdout


class BuildError(UserError):
    """A compiler or linker error; ``log`` holds the full diagnostics."""

    def __init__(self, message: str, log: str = ""):
        super().__init__(message)
        self.log = log


class MeasurementError(BuildError):
    """The image linked but could not be measured (a missing symbol, a harness that does not
    return, outputs that disagree): the Cortex-M3 result is a failure with this one line."""

    def __init__(self, message: str):
        super().__init__(f"Cortex-M3 measurement failed: {message}")


def _support_context(tree: Path, manifest: dict) -> dict:
    psoc = manifest.get("psoc5lp") or {}
    sched = manifest.get("schedule")
    try:
        ctx = {"pins": psoc["pins"], "timer": psoc["timer"], "isr": psoc["isr"],
               "timer_period_type": {8: "uint8", 16: "uint16"}.get(psoc["timer_width"], "uint32"),
               "modbus_uart": psoc.get("modbus_uart"),
               "schedule": isinstance(sched, dict)}
        if ctx["schedule"]:
            ctx["hoist"] = {k: sched["hoist_encoder"][k] for k in ("instance", "read")}
        return ctx
    except (KeyError, TypeError) as exc:
        raise UserError(f"DIR: {tree}/shapegen_project.json lacks psoc5lp.{exc.args[0]}") from None


def support_files(tree: Path, manifest: dict) -> dict:
    """The bare-metal stand-in (project.h, project_stub.c, measure.c, startup.c, link.ld) as
    name -> bytes; the manifest's instance names pass the templates' identifier check."""
    ctx = _support_context(tree, manifest)
    files = {f"cm3/{name}": render_template(f"cm3/{name}.j2", ctx).encode()
             for name in ("project.h", "project_stub.c", "measure.c")}
    files["cm3/startup.c"] = (template_dir() / "cm3" / "startup.c").read_bytes()
    files["link.ld"] = LINKER_SCRIPT.encode()
    return files


def write_support(tree: Path, manifest: dict, work: Path) -> Path:
    """Render the bare-metal stand-in into ``work``; returns the include directory."""
    for name, data in support_files(tree, manifest).items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_bytes(data)
    return work / "cm3"


class CortexSources:
    """Everything one tree's Cortex-M3 images are built from, and their objects.

    The images of one tree (size report, measurement, FIR comparison) differ only in a
    define and the symbols kept, so the sources are compiled once per define set, and a file
    is recompiled for a define only if its text names the macro (or a header does, which
    recompiles all): one compile of the tree, then one link per image. Linked images go
    through the build cache, keyed by these sources' content, and so do the objects, each
    keyed by its source and the headers it includes: another tree that differs in
    shaper_table.h compiles only the units that include it.
    """

    def __init__(self, tree: Path, manifest: dict, work: Path):
        self.tree = Path(tree)
        self.work = Path(work)
        inputs = support_files(self.tree, manifest)
        for p in sorted(self.tree.glob("*.[ch]")):
            inputs[f"tree/{p.name}"] = p.read_bytes()
        self.inputs = inputs
        self.sources = [n for n in sorted(inputs) if n.startswith("tree/") and n.endswith(".c")] + \
            ["cm3/project_stub.c", "cm3/startup.c", "cm3/measure.c"]
        self._src_dir: Path | None = None
        self._objects: dict[tuple, dict] = {}
        self.compiles = 0

    def _materialise(self) -> Path:
        if self._src_dir is None:
            d = self.work / "src"
            for name, data in self.inputs.items():
                (d / name).parent.mkdir(parents=True, exist_ok=True)
                (d / name).write_bytes(data)
            self._src_dir = d
        return self._src_dir

    def _compile(self, defines: tuple, names: list) -> dict:
        """The objects of ``names`` for ``defines`` in a folder of their own: from the build
        cache (each unit keyed by its source and the headers it includes, so trees that differ
        in a header share the objects of the units that do not include it), the misses
        compiled in one run."""
        from shapegen.firmware.build import cache as buildcache

        src = self._materialise()
        out = self.work / f"obj{len(self._objects)}"
        out.mkdir(parents=True, exist_ok=True)
        if len({Path(n).name for n in names}) != len(names):
            raise RuntimeError("two Cortex-M3 sources share a file name")
        flags = [*TARGET_FLAGS, *(f"-D{d}" for d in defines), "-Icm3", "-Itree"]

        def run(group):
            _run([ARM_CC, *flags, "-c", *group], "Cortex-M3 build", cwd=src, places={"tree": self.tree})
            self.compiles += 1

        objs = buildcache.objects("cm3-obj", self.inputs, names, ["cm3", "tree"], flags,
                                  lambda missing: buildcache.compile_in_batches(missing, src, run),
                                  tools=[ARM_CC])
        paths = {}
        for n, data in objs.items():
            paths[n] = out / (Path(n).stem + ".o")
            paths[n].write_bytes(data)
        return paths

    def objects(self, defines=()) -> list:
        """The object files for ``defines``, in link order (compiled on first need)."""
        defines = tuple(defines)
        if defines not in self._objects:
            if not defines:
                self._objects[()] = self._compile((), self.sources)
            else:
                macros = [d.split("=", 1)[0] for d in defines]
                mention = lambda n: any(m.encode() in self.inputs[n] for m in macros)  # noqa: E731
                if any(mention(n) for n in self.inputs if n.endswith(".h")):
                    self._objects[defines] = self._compile(defines, self.sources)
                else:
                    self.objects(())
                    base = self._objects[()]
                    redo = [n for n in self.sources if mention(n)]
                    self._objects[defines] = {**base, **(self._compile(defines, redo) if redo else {})}
        objs = self._objects[defines]
        return [objs[n] for n in self.sources]


def build_image(tree: Path, manifest: dict, work: Path, defines=(), name="firmware",
                keep=(), sources: CortexSources | None = None) -> Image:
    """Link the tree's Cortex-M3 image (every .c of the tree, not host/, plus the stand-in)
    and load its size and symbols. The ELF comes from the build cache when the same sources,
    flags and toolchain were linked before; ``sources`` shares compiled objects between the
    images of one tree.

    The linker drops every function nothing references (``--gc-sections``): the measurement
    harness is in the image only when ``keep`` names its entry points.
    """
    from shapegen.firmware.build import cache as buildcache

    tree, work = Path(tree), Path(work)
    work.mkdir(parents=True, exist_ok=True)
    src = sources or CortexSources(tree, manifest, work)
    flags = [*TARGET_FLAGS, *(f"-D{d}" for d in defines), "-Icm3", "-Itree", *LINK_FLAGS,
             *(f"-Wl,-u,{k}" for k in keep), "-Tlink.ld", "-lc", "-lgcc"]
    key = buildcache.cache_key("cm3-elf", src.inputs, flags, tools=[ARM_CC])
    elf = buildcache.lookup(key)
    if elf is None:
        linked = work / f"{name}.elf"
        _run([ARM_CC, *TARGET_FLAGS, *map(str, src.objects(defines)), *LINK_FLAGS,
              *(f"-Wl,-u,{k}" for k in keep), f"-T{src._materialise() / 'link.ld'}", "-o", str(linked),
              "-lc", "-lgcc"], "Cortex-M3 build")
        elf = buildcache.store(key, linked, ".elf", meta={"kind": "cm3-elf"})
    size_line = _run([ARM_SIZE, str(elf)], "arm-none-eabi-size").splitlines()[1].split()
    text, data, bss = (int(v) for v in size_line[:3])
    symbols = SymbolTable()
    for line in _run([ARM_NM, str(elf)], "arm-none-eabi-nm").splitlines():
        parts = line.split()
        if len(parts) == 3:
            symbols[parts[2]] = int(parts[0], 16)
    binfile = work / f"{name}.bin"
    _run([ARM_OBJCOPY, "-O", "binary", str(elf), str(binfile)], "arm-none-eabi-objcopy")
    return Image(elf=elf, flash=binfile.read_bytes(), symbols=symbols,
                 text_bytes=text, data_bytes=data, bss_bytes=bss)


def thumb_instruction_count(code: bytes) -> int:
    """Instructions in a straight run of Thumb-2 code (32-bit ones start 0b11101/11110/11111)."""
    hw = np.frombuffer(code[: len(code) // 2 * 2], dtype="<u2")
    n, i = 0, 0
    wide = (hw >> 11) >= 0b11101
    while i < hw.size:
        i += 2 if wide[i] else 1
        n += 1
    return n


COUNTER_C = Path(__file__).with_name("cm3_count.c")


def counter_library():
    """The native block-counting hook (cm3_count.c), built once per installation."""
    from shapegen.firmware.build.native import unicorn_library
    lib = unicorn_library(COUNTER_C, "cm3-count", "Cortex-M3 measurement")
    if not getattr(lib, "_sg_typed", False):
        vp = ctypes.c_void_p
        lib.cnt_new.restype = vp
        lib.cnt_new.argtypes = [vp]
        lib.cnt_free.argtypes = [vp]
        lib.cnt_instructions.restype = ctypes.c_uint64
        lib.cnt_instructions.argtypes = [vp]
        lib.cnt_set_probe.argtypes = [vp, ctypes.c_uint64, ctypes.c_int]
        lib.cnt_calls.restype = ctypes.c_uint32
        lib.cnt_calls.argtypes = [vp]
        lib.cnt_take_calls.restype = ctypes.c_uint32
        lib.cnt_take_calls.argtypes = [vp, ctypes.POINTER(ctypes.c_uint64), ctypes.c_uint32]
        lib._sg_typed = True
    return lib


class Cm3Machine:
    """An emulated PSoC 5LP core running a linked image (flash, SRAM, peripheral space, and a
    scratch region for the harness's input and output scripts)."""

    SCRATCH_BASE, SCRATCH_SIZE = 0x60000000, 4 * 1024 * 1024

    def __init__(self, image: Image, native: bool = True):
        from unicorn import UC_ARCH_ARM, UC_HOOK_BLOCK, UC_MODE_MCLASS, UC_MODE_THUMB, Uc
        from unicorn import arm_const as A

        self.image = image
        uc = Uc(UC_ARCH_ARM, UC_MODE_THUMB | UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M3)
        for base, size in ((FLASH_BASE, FLASH_SIZE), (RAM_BASE, RAM_SIZE),
                           (PERIPH_BASE, PERIPH_SIZE), (SCS_BASE, SCS_SIZE),
                           (self.SCRATCH_BASE, self.SCRATCH_SIZE)):
            uc.mem_map(base, size)
        uc.mem_write(FLASH_BASE, image.flash)
        sym = image.symbols
        n_data = sym["_edata"] - sym["_sdata"]
        if n_data:   # what Reset_Handler does: .data from its load image (.bss is zero)
            uc.mem_write(sym["_sdata"], bytes(uc.mem_read(sym["_sidata"], n_data)))
        # ... and VTOR at the RAM vector table, where isr_StartEx installs the tick handler
        uc.mem_write(SCB_VTOR, sym["CyRamVectors"].to_bytes(4, "little"))
        self.uc, self._A = uc, A
        self._py_instructions = 0
        self._block_cost: dict = {}
        self._probe = None          # entry address of the function whose calls are timed
        self._probe_ret = None
        self._probe_start = 0
        self.per_call: list = []
        self._cnt = None
        if native:
            lib = counter_library()
            self._lib = lib
            self._cnt = lib.cnt_new(uc._uch)
            if not self._cnt:
                raise MeasurementError("the native instruction counter could not attach to unicorn")
            # freed before unicorn closes the engine (finalizers run newest first)
            weakref.finalize(self, lib.cnt_free, self._cnt)
        else:
            uc.hook_add(UC_HOOK_BLOCK, self._on_block)

    @property
    def instructions(self) -> int:
        """Instructions executed so far (the native counter's, or the Python hook's)."""
        return int(self._lib.cnt_instructions(self._cnt)) if self._cnt else self._py_instructions

    def _set_probe(self, address) -> None:
        self._probe = address
        if self._cnt:
            self._lib.cnt_set_probe(self._cnt, 0 if address is None else int(address), address is not None)

    def _take_calls(self) -> np.ndarray:
        if not self._cnt:
            out = np.array(self.per_call, dtype=np.int64)
            self.per_call = []
            return out
        n = int(self._lib.cnt_calls(self._cnt))
        buf = np.zeros(max(n, 1), dtype=np.uint64)
        got = self._lib.cnt_take_calls(self._cnt, buf.ctypes.data_as(ctypes.POINTER(ctypes.c_uint64)), n)
        return buf[:got].astype(np.int64)

    def _on_block(self, uc, address, size, _user):
        """The reference rule (cm3_count.c does the same natively)."""
        if address == self._probe_ret:
            self.per_call.append(self._py_instructions - self._probe_start)
            self._probe_ret = None
        if address == self._probe:
            self._probe_start = self._py_instructions
            self._probe_ret = uc.reg_read(self._A.UC_ARM_REG_LR) & ~1
        cost = self._block_cost.get((address, size))
        if cost is None:
            cost = thumb_instruction_count(bytes(uc.mem_read(address, size)))
            self._block_cost[(address, size)] = cost
        self._py_instructions += cost

    def call(self, symbol: str, *args: int, max_instructions: int = 0) -> int:
        """Call ``symbol(r0, r1, ...)`` (AAPCS, up to four word arguments); returns r0."""
        A = self._A
        for reg, v in zip((A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3), args):
            self.uc.reg_write(reg, int(v) & 0xFFFFFFFF)
        self.uc.reg_write(A.UC_ARM_REG_SP, self.image.symbols["_estack"])
        self.uc.reg_write(A.UC_ARM_REG_LR, RETURN_ADDR | 1)
        self.uc.emu_start(self.image.symbols[symbol] | 1, RETURN_ADDR, count=max_instructions)
        if self.uc.reg_read(A.UC_ARM_REG_PC) != RETURN_ADDR:
            raise RuntimeError(f"{symbol} did not return within {max_instructions} instructions")
        return self.uc.reg_read(A.UC_ARM_REG_R0)

    def timed_script(self, harness: str, probe: str, script: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Run ``harness(in, out, n)`` over a byte script, timing every call of ``probe``.

        Returns (instructions per call of ``probe``, output byte per tick).
        """
        script = np.ascontiguousarray(script, dtype=np.uint8)
        n = script.size
        if 2 * n > self.SCRATCH_SIZE:
            raise UserError(f"the measurement scenario ({n} ticks) exceeds the harness buffer")
        src, dst = self.SCRATCH_BASE, self.SCRATCH_BASE + self.SCRATCH_SIZE // 2
        self.uc.mem_write(src, script.tobytes())
        self._take_calls()
        self._set_probe(self.image.symbols[probe])
        try:
            self.call(harness, src, dst, n)
        finally:
            self._set_probe(None)
        counts = self._take_calls()
        if counts.size != n:
            raise RuntimeError(f"timed {counts.size} calls of {probe}, expected {n}")
        return counts, np.frombuffer(bytes(self.uc.mem_read(dst, n)), dtype=np.uint8)


SCRIPT_ABORT = 0x80    # script byte bit: sg_core_abort() just before the tick (measure.c)
WRAP_MARGIN_TICKS = 3  # the wrap run starts this many ticks before the first press reaches 2^32 / 2


def script_bytes(rows: np.ndarray) -> np.ndarray:
    """Rows (joy_fwd, joy_rev, shaped, safety_ok[, abort]) -> the harness's input bytes
    (the SG_IN_* bits of shaper_core.h, bit 7 = abort)."""
    r = np.asarray(rows, dtype=np.uint8)
    b = r[:, 0] | (r[:, 1] << 1) | (r[:, 2] << 2) | (r[:, 3] << 3)
    if r.shape[1] > 4:
        b = b | np.where(r[:, 4] != 0, SCRIPT_ABORT, 0).astype(np.uint8)
    return b.astype(np.uint8)


def maneuver_inputs(toggle_ticks, min_safe_hold_ticks: int, dead_time_ticks: int,
                    with_labels: bool = False):
    """The measurement scenario, one row (joy_fwd, joy_rev, shaped, safety_ok, abort) per tick.

    It visits every path of the core: a full shaped press/hold/release forward; a reverse
    press released early (deferred release; for a table whose minimum safe hold is one of
    its instants, e.g. the paper's Table 4, the deferred release starts on the press
    transition's last toggle); a release on the very tick of a press toggle, with the
    joystick pushed forward again during the release transition, so that the learning tick
    after the standstill is also a press tick; a reversal attempt (forward straight to
    reverse: release, standstill, dead time, reverse maneuver); an E-stop in mid-sequence and
    the lockout until neutral; an abort in mid-sequence; an unshaped press/release.
    ``with_labels`` also returns the name of the phase of every row.
    """
    ticks = [int(t) for t in toggle_ticks]
    last = ticks[-1]
    min_hold = max(int(min_safe_hold_ticks), 1)
    hold = max(min_hold, last) + 37
    settle = last + dead_time_ticks + 5
    rows, labels = [], []

    def seg(label, n, fwd=0, rev=0, shaped=1, ok=1, abort=0):
        rows.extend([(fwd, rev, shaped, ok, abort)] * int(n))
        labels.extend([label] * int(n))

    seg("idle", 3)
    seg("press, toggles", hold, fwd=1)
    seg("release, standstill, dead time", hold + settle)
    seg("early release (deferred)", 3, rev=1)
    seg("deferred release", min_hold + settle)
    on_toggle = next((t for t in ticks[1:] if t >= min_hold), None)
    if on_toggle is not None:
        seg("press", on_toggle, fwd=1)       # the release tick is the press transition's
        seg("release on a press toggle", max(last // 2, 1))
        seg("held again through standstill: learning + press", last - max(last // 2, 1) + 2 + hold, fwd=1)
        seg("release, standstill, dead time", settle)
    seg("press, toggles", hold, fwd=1)
    seg("reversal attempt", last + dead_time_ticks + 10, rev=1)
    seg("reverse maneuver", hold, rev=1)
    seg("release, standstill, dead time", settle)
    seg("press, toggles", max(last // 2, 1), fwd=1)
    seg("E-stop", 5, fwd=1, ok=0)
    seg("lockout (joystick held)", 5, fwd=1)
    seg("lockout -> dead time", dead_time_ticks + 5)
    seg("press, toggles", max(last // 2, 1), fwd=1)
    seg("abort", 1, fwd=1, abort=1)
    seg("lockout (joystick held)", 5, fwd=1)
    seg("lockout -> dead time", dead_time_ticks + 5)
    seg("unshaped", 20, fwd=1, shaped=0)
    seg("unshaped release, dead time", dead_time_ticks + 5)
    out = np.array(rows, dtype=np.int8)
    return (out, labels) if with_labels else out


def wrap_start_now(toggle_ticks, min_safe_hold_ticks: int) -> int:
    """A start value of the tick counter that makes it wrap at 2^32 during the first press."""
    hold = max(int(min_safe_hold_ticks), int(toggle_ticks[-1])) + 37
    return (2 ** 32 - 3 - hold // 2) & 0xFFFFFFFF


def worst_by_phase(counts: np.ndarray, labels) -> dict:
    """The worst count of every phase of the scenario (phase label -> instructions)."""
    # The labels come in runs (one per segment of the scenario): the worst of each run, then
    # of each label, in the order the labels first appear.
    counts = np.asarray(counts)
    labels = list(labels)
    if counts.size != len(labels):
        raise ValueError(f"{counts.size} counts for {len(labels)} labels")
    starts = [i for i in range(len(labels)) if i == 0 or labels[i] != labels[i - 1]]
    worst: dict = {}
    if not starts:
        return worst
    for lab, w in zip((labels[i] for i in starts), np.maximum.reduceat(counts, starts).tolist()):
        worst[lab] = max(worst.get(lab, 0), int(w))
    return worst


def fir_inputs(toggle_ticks, min_safe_hold_ticks: int) -> np.ndarray:
    """One full press/hold/release (the FIR's cost does not depend on the operator logic)."""
    last = int(toggle_ticks[-1])
    hold = max(int(min_safe_hold_ticks), last) + 37
    return np.array([(0, 0, 1, 1)] * 3 + [(1, 0, 1, 1)] * hold + [(0, 0, 1, 1)] * (last + 5),
                    dtype=np.int8)


UART_RXDATA, UART_RXCOUNT, UART_TXDATA = 0x40006410, 0x40006411, 0x40006413   # cm3/project.h
PIN_PS_OFFSET = 1                 # CYREG_PRTn_PS = CYREG_PRTn_DR + 1 (cm3/project.h)
COMMIT_UPLOAD_SIZES = (25, 127)   # toggles of the tables uploaded to measure the commit tick


class BenchLinkDriver:
    """The bench link of an emulated image, driven over the stand-in UART registers: the host
    side writes a command frame byte by byte (one ``bench_link_poll`` per byte, as the main
    loop would see it), the replies are collected from the TX data register."""

    def __init__(self, machine: Cm3Machine, manifest: dict):
        from unicorn import UC_HOOK_MEM_WRITE
        from shapegen.bench import protocol

        self.m, self.P = machine, protocol
        self.core = machine.image.symbols["g_core"]
        self.tx = bytearray()
        self.decoder = protocol.FrameDecoder()
        self.seq = 0
        pins = list((manifest.get("psoc5lp") or {}).get("pins", {}).keys())
        self.input_ps = {role: PIN_DR_BASE + 16 * i + PIN_PS_OFFSET for i, role in enumerate(pins)}
        machine.uc.hook_add(UC_HOOK_MEM_WRITE, self._on_tx, begin=UART_TXDATA, end=UART_TXDATA)

    def _on_tx(self, uc, access, address, size, value, _user):
        self.tx.append(value & 0xFF)

    def set_inputs(self, fwd=0, rev=0, shaped=1, ok=1) -> None:
        for role, v in (("joy_fwd", fwd), ("joy_rev", rev), ("mode", shaped), ("safety", ok)):
            self.m.uc.mem_write(self.input_ps[role], bytes([v]))

    def poll(self) -> int:
        """One pass of the main loop; returns its instruction count."""
        before = self.m.instructions
        self.m.call("bench_link_poll", self.core, max_instructions=5_000_000)
        return self.m.instructions - before

    def tick(self) -> int:
        """One tick interrupt (the whole ISR); returns its instruction count."""
        before = self.m.instructions
        self.m.call("sg_tick_isr", max_instructions=5_000_000)
        return self.m.instructions - before

    def send(self, op: int, args: bytes = b"") -> int:
        """Write one command frame; returns the instructions of the poll that parsed its last
        byte (where the command executes in the main loop)."""
        frame = self.P.encode_command(self.seq, op, args)
        self.seq = (self.seq + 1) & self.P.SEQ_MASK
        last = 0
        for b in frame:
            self.m.uc.mem_write(UART_RXDATA, bytes([b]))
            self.m.uc.mem_write(UART_RXCOUNT, bytes([1]))
            last = self.poll()
        return last

    def replies(self) -> list:
        frames = self.decoder.feed(bytes(self.tx))
        self.tx.clear()
        return frames

    def command(self, op: int, args: bytes = b"") -> tuple[bytes, int, int]:
        """Send, then tick and poll until the reply arrives (a request posted to the ISR
        takes one tick). Returns (reply payload, main-loop instructions of the command,
        instructions of the tick ISR that executed its request or 0)."""
        main = self.send(op, args)
        isr = 0
        for _ in range(3):
            got = [f for f in self.replies() if f.is_response]
            if got:
                return got[-1].payload, main, isr
            isr = self.tick()
            self.poll()
        raise RuntimeError(f"the bench link did not answer opcode 0x{op:02X}")


def measure_commit(image: Image, manifest: dict, sizes=COMMIT_UPLOAD_SIZES) -> dict:
    """The table swap, measured: upload tables of ``sizes`` toggles over the bench link and
    count the instructions of the tick ISR that commits each one (O(1): the shape and CRC
    are verified in the main loop, whose instructions are reported too), next to an ISR
    tick without a request. A table with a wrong CRC must be refused and leave the active
    table in place."""
    from shapegen.crc import table_crc

    m = Cm3Machine(image)
    m.call("sg_app_init", max_instructions=50_000_000)
    link = BenchLinkDriver(m, manifest)
    link.set_inputs()
    P = link.P
    table_ptr = lambda: int.from_bytes(bytes(m.uc.mem_read(link.core, 4)), "little")  # noqa: E731
    plain = max(link.tick() for _ in range(4))
    out = {"plain_isr": plain, "commit_isr": {}, "commit_main_loop": {}}

    def upload(ticks, crc):
        reply, _, _ = link.command(P.Op.UPLOAD_BEGIN, P.UPLOAD_BEGIN_ARGS.pack(len(ticks), crc))
        for i in range(0, len(ticks), P.CHUNK_TICKS):
            link.command(P.Op.UPLOAD_CHUNK, P.chunk_args(i, ticks[i:i + P.CHUNK_TICKS]))
        return link.command(P.Op.COMMIT)

    for n in sizes:
        ticks = [5 * i for i in range(n)]
        before = table_ptr()
        reply, main_loop, isr = upload(ticks, table_crc(ticks) ^ 0x5A5A)
        if reply[1] == P.Result.OK or table_ptr() != before:
            raise RuntimeError("a table with a wrong CRC was committed")
        reply, main_loop, isr = upload(ticks, table_crc(ticks))
        if reply[1] != P.Result.OK or table_ptr() == before or isr == 0:
            raise RuntimeError(f"the commit of a {n}-toggle table failed (result {reply[1]})")
        out["commit_isr"][n] = isr
        out["commit_main_loop"][n] = main_loop
    return out


def measure(tree: Path, manifest: dict, work: Path | None = None) -> dict:
    """Build the toggle and the FIR images, run both over their scenarios, measure.

    Two numbers per implementation, each the worst case over every tick of the scenario:
    the *handler* (``sg_core_tick_bits(&g_core, in)`` / ``fir_shaper_tick(&g_fir, u)``: the
    per-tick computation of the command, which is what the two implementations differ in)
    and the whole *ISR* (``sg_tick_isr`` / ``sg_fir_tick_isr``: timer status, pin reads
    through the component API, the handler, pin writes, bench-link hooks). Handler and ISR
    run on separate machines over the same script; their outputs must agree tick for tick.
    The toggle scenario runs twice, from ``now = 0`` and across the 2^32 wrap
    (:func:`wrap_start_now`); the worst cases cover both, and the outputs must agree. The
    result also holds the worst count of every phase and the commit tick
    (:func:`measure_commit`).
    """
    from unicorn import UcError

    own = work is None
    work = Path(work or tempfile.mkdtemp(prefix="shapegen-cm3-"))
    try:
        key = _measurement_key(tree, manifest)
        stored = _load_measurement(key, manifest)
        if stored is not None:
            return stored
        m = _measure(tree, manifest, work)
        _store_measurement(key, m, work)
        return m
    except (RuntimeError, UcError) as exc:
        # A harness that does not return, outputs that disagree, or a fault in the emulated
        # code: the tree does not behave as measured, reported as one line, not a traceback.
        raise MeasurementError(str(exc)) from None
    finally:
        if own:
            shutil.rmtree(work, ignore_errors=True)


def _measure(tree: Path, manifest: dict, work: Path) -> dict:
    """:func:`measure` in the working directory ``work``."""
    ticks = manifest["toggle_ticks"]
    dead = int(manifest.get("dead_time_ticks", 0))
    hold_min = int(manifest["min_safe_hold_ticks"])
    rows, labels = maneuver_inputs(ticks, hold_min, dead, with_labels=True)
    script = script_bytes(rows)
    sources = CortexSources(tree, manifest, work / "objects")   # one compile, three links
    sized = build_image(tree, manifest, work / "size", sources=sources)
    scheduled = isinstance(manifest.get("schedule"), dict)
    img = build_image(tree, manifest, work / "toggle", name="measure",
                      keep=("sg_measure_handler", "sg_measure_isr", "sg_measure_set_now",
                            "bench_link_poll", *(("sg_measure_scheduled",) if scheduled else ())),
                      sources=sources)
    runs = {}
    wrap_now = wrap_start_now(ticks, hold_min)
    for kind, harness, probe in (("handler", "sg_measure_handler", "sg_core_tick_bits"),
                                 ("isr", "sg_measure_isr", "sg_tick_isr")):
        per_start = []
        for start in (0, wrap_now):
            m = Cm3Machine(img)
            m.call("sg_app_init", max_instructions=50_000_000)
            m.call("sg_measure_set_now", start)
            per_start.append(m.timed_script(harness, probe, script))
        if not np.array_equal(per_start[0][1], per_start[1][1]):
            raise RuntimeError(f"{probe}: the run across the 2^32 wrap differs from the run from 0")
        runs[kind] = per_start[0]
        runs[f"{kind}_wrap"] = per_start[1]
    if not np.array_equal(runs["handler"][1], runs["isr"][1]):
        raise RuntimeError("the tick ISR and sg_core_tick_bits disagree on the outputs")
    sched = None
    if scheduled:
        # The same scenario with the table switching on every standstill tick: the handler
        # must cost what it costs unscheduled; the poll is the main loop's masked section.
        sched = {}
        for kind, probe in (("handler", "sg_core_tick_bits"), ("poll", "sg_schedule_poll")):
            worst = []
            for start in (0, wrap_now):
                m = Cm3Machine(img)
                m.call("sg_app_init", max_instructions=50_000_000)
                m.call("sg_measure_set_now", start)
                counts, _ = m.timed_script("sg_measure_scheduled", probe, script)
                worst.append(int(counts.max()))
            sched[f"{kind}_worst"] = max(worst)
    commit = measure_commit(img, manifest)

    fir = build_image(tree, manifest, work / "fir", defines=("SG_FIR_COMPARISON=1",), name="fir",
                      keep=("sg_measure_fir_handler", "sg_measure_isr"), sources=sources)
    frows = fir_inputs(ticks, hold_min)
    fscript = script_bytes(frows)
    for kind, harness, probe in (("fir_handler", "sg_measure_fir_handler", "fir_shaper_tick"),
                                 ("fir_isr", "sg_measure_isr", "sg_fir_tick_isr")):
        m = Cm3Machine(fir)
        m.call("sg_app_init", max_instructions=50_000_000)
        runs[kind] = m.timed_script(harness, probe, fscript)
    out = runs["handler"][1]
    both = {k: np.maximum(runs[k][0], runs[f"{k}_wrap"][0]) for k in ("handler", "isr")}
    return {
        "text_bytes": sized.text_bytes, "data_bytes": sized.data_bytes, "bss_bytes": sized.bss_bytes,
        "fir_image_bytes": {"text": fir.text_bytes, "data": fir.data_bytes, "bss": fir.bss_bytes},
        **{f"{k}_worst": int(v[0].max()) for k, v in runs.items()},
        **{f"{k}_mean": float(v[0].mean()) for k, v in runs.items()},
        # worst over the run from 0 and the run across the wrap
        "handler_worst": max(int(both["handler"].max()), sched["handler_worst"] if sched else 0),
        "isr_worst": int(both["isr"].max()),
        "schedule": sched,
        "labels": labels,
        "wrap_start_now": wrap_now,
        "scenario_ticks": int(len(rows)), "fir_scenario_ticks": int(len(frows)),
        "inputs": rows,
        "outputs": np.column_stack([out & 1, (out >> 1) & 1, (out >> 2) & 1]).astype(np.int8),
        "fir_inputs": frows,
        "fir_y": runs["fir_handler"][1].astype(np.int8),
        "fir_run_pin": (runs["fir_isr"][1] & 1).astype(np.int8),
        "counts": {k: v[0] for k, v in runs.items()},
        "worst_by_phase": worst_by_phase(both["handler"], labels),
        "commit": commit,
    }


# ----------------------------------------------------------------------------- stored measurements
# A measurement is a function of the images' sources (the tree's C and the stand-in), the
# flags, the cross compiler, the scenario (the manifest's numbers below), the harness code
# and unicorn: the same tree measured again (the demo's next run, a test session's second
# build of one tree) is read from the build cache instead of executing ~10⁷ instructions.
_MEASURED_MANIFEST_KEYS = ("toggle_ticks", "dead_time_ticks", "min_safe_hold_ticks", "schedule", "psoc5lp")
_MEASUREMENT_CODE = ("cortexm3.py", "cm3_count.c", "cm3_thumb.h")
_RECOMPUTED = ("labels", "inputs", "fir_inputs")      # functions of the manifest: not stored


def _measurement_key(tree: Path, manifest: dict) -> str | None:
    from shapegen import cachedir
    from shapegen.bench import protocol
    from shapegen.firmware.build import cache as buildcache
    if not cachedir.results_enabled():
        return None
    import unicorn
    inputs = support_files(tree, manifest)
    for p in sorted(Path(tree).glob("*.[ch]")):
        inputs[f"tree/{p.name}"] = p.read_bytes()
    here = Path(__file__).parent
    for name in _MEASUREMENT_CODE:
        inputs[f"code/{name}"] = (here / name).read_bytes()
    inputs["code/protocol.py"] = Path(protocol.__file__).read_bytes()
    scenario = {k: manifest.get(k) for k in _MEASURED_MANIFEST_KEYS}
    inputs["scenario.json"] = json.dumps(scenario, sort_keys=True).encode()
    flags = [*TARGET_FLAGS, *LINK_FLAGS, f"unicorn {unicorn.__version__}", f"numpy {np.__version__}"]
    return buildcache.cache_key("cm3-measurement", inputs, flags, tools=[ARM_CC])


def _tagged(x):
    """JSON that keeps what plain JSON would lose: dict keys that are ints, tuples."""
    if isinstance(x, dict):
        return {"__items": [[_tagged(k), _tagged(v)] for k, v in x.items()]}
    if isinstance(x, (list, tuple)):
        return [_tagged(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def _untagged(x):
    if isinstance(x, dict):
        return {_untagged(k): _untagged(v) for k, v in x["__items"]}
    if isinstance(x, list):
        return [_untagged(v) for v in x]
    return x


def _store_measurement(key: str | None, m: dict, work: Path) -> None:
    if key is None:
        return
    from shapegen.firmware.build import cache as buildcache
    arrays, scalars = {}, {}
    for k, v in m.items():
        if k in _RECOMPUTED:
            continue
        if isinstance(v, np.ndarray):
            arrays[f"a.{k}"] = v
        elif k == "counts":
            arrays.update({f"c.{name}": a for name, a in v.items()})
        else:
            scalars[k] = v
    doc = {"scalars": _tagged(scalars), "order": list(m), "counts": list(m.get("counts", {}))}
    arrays["scalars"] = np.frombuffer(json.dumps(doc).encode(), dtype=np.uint8)
    path = work / "measurement.npz"
    np.savez(path, **arrays)
    buildcache.store(key, path, ".npz", meta={"kind": "cm3-measurement"})


def _load_measurement(key: str | None, manifest: dict) -> dict | None:
    if key is None:
        return None
    from shapegen.firmware.build import cache as buildcache
    path = buildcache.lookup(key)
    if path is None:
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            doc = json.loads(bytes(z["scalars"]).decode())
            m = _untagged(doc["scalars"])
            m["counts"] = {name: z[f"c.{name}"] for name in doc["counts"]}
            m.update({name[2:]: z[name] for name in z.files if name.startswith("a.")})
            order = doc["order"]
    except (OSError, ValueError, KeyError, TypeError):
        return None                    # verified by its hash, yet unreadable: measure afresh
    ticks = manifest["toggle_ticks"]
    hold_min = int(manifest["min_safe_hold_ticks"])
    m["inputs"], m["labels"] = maneuver_inputs(ticks, hold_min, int(manifest.get("dead_time_ticks", 0)),
                                               with_labels=True)
    m["fir_inputs"] = fir_inputs(ticks, hold_min)
    if set(order) != set(m):
        return None
    return {k: m[k] for k in order}
