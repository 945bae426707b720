"""The host build of a rendered tree: the generated C, compiled with the strict flags of the
target build, as a shared library for ctypes (tests, the emulator, the virtual bench).

The library comes from the build cache (:mod:`shapegen.firmware.build.cache`), keyed by the
content of every source and header, the flags and the compiler: repeated loads of the same
tree, wherever it is rendered, cost one hash and no compiler run. On a miss it is linked from
the objects of its units, each cached by its own source and the headers it includes: a tree
that differs from one built before in a generated header recompiles only the units that
include that header (in one ``gcc -c`` run).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Iterable, Sequence

from shapegen.errors import UserError
from shapegen.firmware.build import cache as buildcache

HOST_CC = os.environ.get("SHAPEGEN_HOST_CC", "gcc")
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
LIB_COMPILE_FLAGS = ("-O2", "-fPIC")
_LIB_FLAGS = (*LIB_COMPILE_FLAGS, "-shared")


def cache_dir() -> Path:
    """The (checked, private) build cache root; see :mod:`shapegen.firmware.build.cache`."""
    return buildcache.cache_root()


def _compiler_id(cc: str) -> str:
    return buildcache.tool_identity(cc)


def generated_sources(src_dir: Path) -> list[Path]:
    """The tree's C sources except main.c (the PSoC entry point): top level and host/."""
    src_dir = Path(src_dir)
    top = [p for p in sorted(src_dir.glob("*.c")) if p.name != "main.c"]
    return top + sorted((src_dir / "host").glob("*.c"))


def include_dirs(src_dir: Path) -> list[Path]:
    src_dir = Path(src_dir)
    return [src_dir] + ([src_dir / "host"] if (src_dir / "host").is_dir() else [])


def _read(path: Path, what: str) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise UserError(f"{what}: cannot read {path} ({exc.strerror or exc.__class__.__name__})") from None


def build_inputs(sources: Sequence[Path], includes: Sequence[Path]) -> tuple[dict, list, list, dict]:
    """The cache inputs of a build: include directory i becomes ``inc<i>/`` (its headers),
    a source outside them ``src<j>/`` (its directory's headers with it, for quoted includes).
    Returns (inputs, relative source names, relative include dirs, tag -> real directory):
    no absolute path remains in the first three."""
    includes = [Path(i).resolve() for i in includes]
    dirs = {d: f"inc{i}" for i, d in enumerate(includes)}
    inputs: dict[str, bytes] = {}
    rel_sources = []
    for s in sources:
        s = Path(s).resolve()
        if s.parent not in dirs:
            dirs[s.parent] = f"src{len(dirs)}"
        rel = f"{dirs[s.parent]}/{s.name}"
        inputs[rel] = _read(s, "host build")
        rel_sources.append(rel)
    for d, tag in dirs.items():
        for h in sorted(d.glob("*.h")):
            inputs[f"{tag}/{h.name}"] = _read(h, "host build")
    return inputs, rel_sources, [dirs[i] for i in includes], {t: d for d, t in dirs.items()}


def real_paths(log: str, places: dict) -> str:
    """A compiler log with the build copy's ``inc0/x.c`` names back as the user's files."""
    for tag, d in sorted(places.items(), key=lambda kv: -len(kv[0])):
        log = log.replace(f"{tag}/", f"{d}/")
    return log


def run_host_cc(args: Sequence[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    """The host compiler with ``args`` (output captured); a UserError when it is not installed."""
    try:
        return subprocess.run([HOST_CC, *args], cwd=cwd, capture_output=True, text=True)
    except OSError:
        raise UserError(f"host compiler {HOST_CC!r} not found (install gcc)") from None


def _first_error(stderr: str) -> str:
    return next((ln for ln in stderr.splitlines() if "error" in ln), stderr.strip()).strip()


class HostBuildError(UserError):
    """A host compile or link error: the message is its first diagnostic line, ``log`` all of
    it, both with the user's paths."""

    def __init__(self, message: str, log: str = ""):
        super().__init__(message)
        self.log = log


def _failed(proc: subprocess.CompletedProcess, places: dict) -> HostBuildError:
    log = real_paths(proc.stderr, places)
    return HostBuildError(f"host build failed: {_first_error(log)}", log)


def host_objects(work: Path, inputs: dict, units: Sequence[str], rel_includes: Sequence[str],
                 flags: Sequence[str], places: dict, root: Path | None = None) -> list[Path]:
    """The objects of ``units`` compiled with ``flags`` (``-c`` added), from the cache or by one
    ``gcc -c`` run over the units that miss in ``work`` (a copy of ``inputs``); written under
    ``work`` and returned in the order of ``units``."""
    def compile_missing(missing):
        def run(group):
            proc = run_host_cc([*flags, "-c", *group], cwd=work)
            if proc.returncode != 0:
                raise _failed(proc, places)
        return buildcache.compile_in_batches(missing, work, run)

    objs = buildcache.objects("host-obj", inputs, units, rel_includes, flags, compile_missing,
                              tools=[HOST_CC], root=root)
    paths = []
    for u, data in objs.items():
        # beside its source, so that a linker message names the user's file (real_paths)
        p = work / f"{u}.o"
        p.write_bytes(data)
        paths.append(p)
    return paths


def link_host(kind: str, sources: Sequence[Path], includes: Sequence[Path], compile_flags: Sequence[str],
              link_flags: Sequence[str], suffix: str, root: Path | None = None) -> Path:
    """``sources`` compiled with ``compile_flags`` (the strict flags, ``-D`` and ``-I`` of the
    include directories added) and linked with ``link_flags`` into a cached artifact.

    The artifact's key (every input, the flags) is looked up first; on a miss the objects come
    from :func:`host_objects`. A compiler or linker error is a :class:`HostBuildError`.
    """
    inputs, rel_sources, rel_includes, places = build_inputs(sources, includes)
    cflags = [*STRICT_FLAGS, *compile_flags, *(f"-I{i}" for i in rel_includes)]
    key_flags = [*cflags, "link:", *link_flags]

    def build(work: Path, out: Path) -> None:
        objs = host_objects(work, inputs, rel_sources, rel_includes, cflags, places, root)
        proc = run_host_cc([*link_flags, *(str(o.relative_to(work)) for o in objs), "-o", str(out)], cwd=work)
        if proc.returncode != 0:
            raise _failed(proc, places)

    return buildcache.get_or_build(kind, inputs, key_flags, build, tools=[HOST_CC], suffix=suffix, root=root)


def compile_shared(sources: Sequence[Path], includes: Sequence[Path], out_dir: Path | None = None,
                   defines: Iterable[str] = (), name: str = "sg") -> Path:
    """Compile ``sources`` into a shared library through the build cache; returns its path.

    ``out_dir`` is the cache root to use instead of the user's (tests). A compiler error is
    a UserError carrying the compiler's first diagnostic line (nothing is cached then).
    """
    return link_host(f"host-lib-{name}", sources, includes,
                     [*LIB_COMPILE_FLAGS, *(f"-D{d}" for d in defines)], list(_LIB_FLAGS),
                     suffix=f".{name}.so", root=out_dir)


def build_host_library(src_dir, extra_sources=(), out_dir=None) -> Path:
    """Compile a rendered psoc5lp tree (every generated .c but main.c, plus ``extra_sources``)
    with ``gcc -std=c99 -Wall -Wextra -Werror -pedantic`` into a cached ``.so``.

    Parameters
    ----------
    src_dir : path
        A directory written by ``shapegen render --target psoc5lp``.
    extra_sources : sequence of paths
        More C files to link in (test harnesses, the emulator's glue).
    out_dir : path, optional
        Cache root to use instead of the user's build cache (``$SHAPEGEN_CACHE_DIR``).

    Returns
    -------
    Path
        The shared library, named by the hash of its inputs.
    """
    src_dir = Path(src_dir)
    if not (src_dir / "shaper_core.c").is_file():
        raise UserError(f"DIR: {src_dir} is not a rendered psoc5lp tree (no shaper_core.c)")
    sources = generated_sources(src_dir) + [Path(p) for p in extra_sources]
    return compile_shared(sources, include_dirs(src_dir), out_dir)


def have_host_compiler() -> bool:
    return shutil.which(HOST_CC) is not None


# --------------------------------------------------------------------------- ctypes view
# Mirrors of shaper_core.h for callers that load the library (tests, emulator, bench).
import ctypes  # noqa: E402  (kept next to the structures it serves)


class SgTable(ctypes.Structure):
    _fields_ = [("toggle_ticks", ctypes.POINTER(ctypes.c_uint32)), ("count", ctypes.c_uint16),
                ("min_safe_hold_ticks", ctypes.c_uint32), ("crc", ctypes.c_uint16)]


class SgInputs(ctypes.Structure):
    _fields_ = [("joy_fwd", ctypes.c_bool), ("joy_rev", ctypes.c_bool), ("shaped", ctypes.c_bool),
                ("safety_ok", ctypes.c_bool)]


class SgOutputs(ctypes.Structure):
    _fields_ = [("run", ctypes.c_bool), ("dir_fwd", ctypes.c_bool), ("dir_rev", ctypes.c_bool)]


class SgCore(ctypes.Structure):
    _fields_ = [("table", ctypes.POINTER(SgTable)), ("dead_time_ticks", ctypes.c_uint32),
                ("now", ctypes.c_uint32), ("state", ctypes.c_int),
                ("press_tick", ctypes.c_uint32), ("release_tick", ctypes.c_uint32),
                ("press_next_tick", ctypes.c_uint32), ("release_next_tick", ctypes.c_uint32),
                ("press_at", ctypes.POINTER(ctypes.c_uint32)),
                ("release_at", ctypes.POINTER(ctypes.c_uint32)),
                ("held_joy", ctypes.c_uint8), ("dir_out", ctypes.c_uint8),
                ("shaped_maneuver", ctypes.c_bool), ("earliest_release_tick", ctypes.c_uint32),
                ("standstill_tick", ctypes.c_uint32),
                ("learned_hold_ticks", ctypes.c_uint32), ("last_hold_ticks", ctypes.c_uint32),
                ("maneuvers_learned", ctypes.c_uint16),
                ("ticks", ctypes.POINTER(ctypes.c_uint32)), ("ticks_end", ctypes.POINTER(ctypes.c_uint32)),
                ("min_safe_hold_ticks", ctypes.c_uint32), ("first_gap_ticks", ctypes.c_uint32),
                ("verified_table", ctypes.POINTER(SgTable))]


# Packed I/O of sg_core_tick_bits() (SG_IN_* / SG_OUT_* of shaper_core.h).
SG_IN_JOY_FWD, SG_IN_JOY_REV, SG_IN_SHAPED, SG_IN_SAFETY_OK = 0x01, 0x02, 0x04, 0x08
SG_OUT_RUN, SG_OUT_DIR_FWD, SG_OUT_DIR_REV = 0x01, 0x02, 0x04


SG_STATES = ("SG_IDLE", "SG_DEAD_TIME", "SG_PRESSED", "SG_RELEASING", "SG_LOCKOUT")


def load_core(lib_path) -> ctypes.CDLL:
    """Load a host library and declare the shaper_core.h prototypes on it.

    The library must export ``sg_core_sizeof`` (shaper_core.c does) so that a stale mirror of
    sg_core_t is caught here instead of corrupting memory.
    """
    lib = ctypes.CDLL(str(lib_path))
    lib.sg_core_sizeof.restype = ctypes.c_uint32
    lib.sg_core_sizeof.argtypes = []
    if lib.sg_core_sizeof() != ctypes.sizeof(SgCore):
        raise RuntimeError(f"sg_core_t is {lib.sg_core_sizeof()} bytes in {lib_path}, the ctypes "
                           f"mirror SgCore {ctypes.sizeof(SgCore)}: update shapegen/firmware/build/host.py")
    P = ctypes.POINTER
    lib.sg_core_init.argtypes = [P(SgCore), P(SgTable), ctypes.c_uint32]
    lib.sg_core_init.restype = None
    lib.sg_core_tick_bits.argtypes = [P(SgCore), ctypes.c_uint8]
    lib.sg_core_tick_bits.restype = ctypes.c_uint8
    lib.sg_core_output_bits.argtypes = [P(SgCore)]
    lib.sg_core_output_bits.restype = ctypes.c_uint8
    lib.sg_core_tick.argtypes = [P(SgCore), SgInputs]
    lib.sg_core_tick.restype = SgOutputs
    lib.sg_core_outputs.argtypes = [P(SgCore)]
    lib.sg_core_outputs.restype = SgOutputs
    lib.sg_core_set_table.argtypes = [P(SgCore), P(SgTable)]
    lib.sg_core_set_table.restype = ctypes.c_bool
    lib.sg_core_verify_table.argtypes = [P(SgCore), P(SgTable)]
    lib.sg_core_verify_table.restype = ctypes.c_bool
    lib.sg_table_verify.argtypes = [P(SgTable)]
    lib.sg_table_verify.restype = ctypes.c_bool
    lib.sg_core_idle.argtypes = [P(SgCore)]
    lib.sg_core_idle.restype = ctypes.c_bool
    lib.sg_core_abort.argtypes = [P(SgCore)]
    lib.sg_core_abort.restype = None
    for fn in ("sg_core_learned_hold_ticks", "sg_core_remaining_to_release_ticks"):
        getattr(lib, fn).argtypes = [P(SgCore)]
        getattr(lib, fn).restype = ctypes.c_uint32
    lib.sg_table_crc.argtypes = [P(ctypes.c_uint32), ctypes.c_uint16]
    lib.sg_table_crc.restype = ctypes.c_uint16
    lib.sg_table_valid.argtypes = [P(ctypes.c_uint32), ctypes.c_uint16]
    lib.sg_table_valid.restype = ctypes.c_bool
    return lib


def make_table(toggle_ticks, min_safe_hold_ticks: int, crc: int):
    """An sg_table_t over a fresh uint32 array; returns (table, array) - keep both alive."""
    arr = (ctypes.c_uint32 * len(toggle_ticks))(*[int(t) for t in toggle_ticks])
    table = SgTable(ctypes.cast(arr, ctypes.POINTER(ctypes.c_uint32)), len(toggle_ticks),
                    int(min_safe_hold_ticks), int(crc))
    return table, arr
