"""C code that runs inside unicorn: compiled at run time against the unicorn library the Python
binding loaded (its headers ship with the wheel), cached in the build cache, loaded by ctypes.

Used for the per-block work of the Cortex-M3 emulation (``cm3_count.c`` for ``shapegen build``'s
instruction counts, ``emulator/targets/harness/cm3_pil.c`` for the processor in the loop): a
Python callback per basic block costs more than the emulated code.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import subprocess
from pathlib import Path

from shapegen.errors import UserError
from shapegen.firmware.build import cache as buildcache


# The instruction-count rule every kernel includes (cm3_thumb.h: one rule for both kernels).
THUMB_H = Path(__file__).with_name("cm3_thumb.h")


def unicorn_paths() -> tuple[Path, Path]:
    """(include directory, libunicorn.so.2) of the installed binding."""
    import unicorn
    root = Path(unicorn.__file__).resolve().parent
    lib = root / "lib" / "libunicorn.so.2"
    if not lib.is_file() or not (root / "include" / "unicorn" / "unicorn.h").is_file():
        raise UserError("the unicorn package has no C library/headers (pip install 'unicorn>=2.1')")
    return root / "include", lib


@functools.lru_cache(maxsize=None)
def _lib_digest(lib: Path, size: int, mtime_ns: int) -> bytes:
    return hashlib.sha256(lib.read_bytes()).hexdigest().encode()


_LOADED: dict = {}


def unicorn_library(source: Path, kind: str, what: str) -> ctypes.CDLL:
    """``source`` compiled into a shared library linked with the binding's libunicorn.

    ``kind`` names the cache entry; ``what`` prefixes a compiler error (one line).
    """
    key = (str(source), kind)
    if key in _LOADED:
        return _LOADED[key]
    from unicorn.unicorn_py3.unicorn import uclib   # noqa: F401  (the binding loads libunicorn first)
    inc, lib = unicorn_paths()
    cc = os.environ.get("SHAPEGEN_HOST_CC", "gcc")
    st = lib.stat()
    # The library links the binding's libunicorn: its content and place are part of the key.
    inputs = {source.name: Path(source).read_bytes(), THUMB_H.name: THUMB_H.read_bytes(),
              "libunicorn.sha256": _lib_digest(lib, st.st_size, st.st_mtime_ns)}
    inputs.update({f"include/unicorn/{h.name}": h.read_bytes()
                   for h in sorted((inc / "unicorn").glob("*.h"))})
    flags = ["-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-Iinclude",
             f"-Wl,-rpath,{lib.parent}"]

    def build(work: Path, out: Path) -> None:
        cmd = [cc, *flags, source.name, "-o", str(out), str(lib)]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, cwd=work)
        except OSError:
            raise UserError(f"{what}: host compiler {cc!r} not found (install gcc)", param=what) from None
        if proc.returncode != 0:
            first = proc.stderr.strip().splitlines()[0] if proc.stderr.strip() else " ".join(cmd)
            raise UserError(f"{what}: {source.name} does not compile: {first}", param=what)

    so = buildcache.get_or_build(kind, inputs, flags, build, tools=[cc], suffix=f".{kind}.so")
    dll = ctypes.CDLL(str(so))
    _LOADED[key] = dll
    return dll
