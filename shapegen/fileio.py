"""What shapegen does with the files a user names: the one output policy and the one input policy.

Output (every writer): a path that is a symbolic link, a FIFO, a device or a socket is refused,
never replaced (as root, ``--out /dev/null`` would otherwise replace /dev/null); so is an output
that is one of the command's inputs or another of its outputs (:func:`check_distinct`). A file is
written to a temporary file with a short name in the same directory (a 255-byte file name still
works), fsynced, then renamed over the target: nothing is ever half-written. A directory output
(``render``/``demo --out DIR``) replaces a previous output only when every file in it is one the
previous output's manifest lists; anything else (a user's notes, a shaper kept there, an EEPROM
image) makes the command refuse, so nothing shapegen did not write is ever deleted.

Input: regular files only (a FIFO or device is refused at once, never opened, so nothing blocks),
at most :data:`INPUT_CAPS_BYTES` bytes per kind of file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import shutil
import stat
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterable, Iterator

from shapegen.errors import UserError, lead

# Bytes a user-named input may have, per kind. Generous for what each holds (a 1000-impulse
# shaper is ~60 kB, a crane configuration ~5 kB), small enough to be read and parsed in well
# under a second, so /dev/zero-sized mistakes end at once with a clear line.
INPUT_CAPS_BYTES = {
    "shaper": 8 * 1024 * 1024,
    "config": 1024 * 1024,
    "params": 1024 * 1024,
    "manifest": 8 * 1024 * 1024,
    "log": 64 * 1024 * 1024,
    "listing": 8 * 1024 * 1024,
    "text": 8 * 1024 * 1024,
}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _publish_mode(fd_or_path, directory: bool = False, mode: int | None = None) -> None:
    """mkstemp/mkdtemp create 0600/0700 entries; give the result the modes a plain open() or
    mkdir() would have (so generated firmware is readable by the rest of the team)."""
    if mode is None:
        mode = (0o777 if directory else 0o666) & ~_umask()
    if isinstance(fd_or_path, int):
        os.fchmod(fd_or_path, mode)
    else:
        os.chmod(fd_or_path, mode)


def _fsync_dir(directory: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _kind(mode: int) -> str:
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISDIR(mode):
        return "a directory"
    return "not a regular file"


def _nonempty(path, option: str) -> Path:
    if path is None or str(path) == "":
        raise UserError(f"{option}: empty file name", param=option)
    return Path(path)


def _check_parent(path: Path, option: str) -> Path:
    parent = Path(os.path.abspath(path)).parent
    if not parent.is_dir():
        raise UserError(f"{option}: directory {parent} does not exist", param=option)
    if not os.access(parent, os.W_OK):
        raise UserError(f"{option}: directory {parent} is not writable", param=option)
    return parent


def _check_output_entry(path: Path, option: str) -> os.stat_result | None:
    """Refuse an existing entry that is not a regular file; its stat otherwise (None if absent)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise UserError(f"{option}: cannot use {path} ({exc.strerror})", param=option) from None
    if stat.S_ISLNK(st.st_mode):
        raise UserError(f"{option}: {path} is a symbolic link; shapegen replaces only regular "
                        f"files (name the file it points to)", param=option)
    if stat.S_ISDIR(st.st_mode):
        raise UserError(f"{option}: {path} is a directory; give a file name", param=option)
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"{option}: {path} is {_kind(st.st_mode)}; shapegen writes only regular files", param=option)
    return st


def check_writable(path: str | os.PathLike, option: str) -> None:
    """Fail before any work if ``path`` cannot be written as a regular file: empty, a symlink,
    FIFO, device or directory in the way, a missing or unwritable parent (probed by creating and
    removing a temporary file there, which also catches pseudo file systems such as /proc that
    refuse new files). A command with two outputs checks both first, so it never leaves the
    first behind when the second fails."""
    path = _nonempty(path, option)
    _check_output_entry(path, option)
    parent = Path(os.path.abspath(path)).parent
    if not parent.is_dir():
        raise UserError(f"{option}: directory {parent} does not exist", param=option)
    try:
        fd, probe = tempfile.mkstemp(prefix=".sg", dir=parent)
    except OSError as exc:
        raise UserError(f"{option}: cannot write in {parent} ({exc.strerror})", param=option) from None
    os.close(fd)
    os.unlink(probe)


def write_text_atomic(path: str | os.PathLike, text: str, option: str = "out",
                      newline: str | None = None) -> Path:
    """Write ``text`` as UTF-8 atomically. ``newline`` as in :func:`open`: None or "" writes the
    text as it is, "\\r\\n" translates every "\\n" (CRLF listings)."""
    if newline:
        text = text.replace("\n", newline)
    return write_bytes_atomic(path, text.encode("utf-8"), option)


def write_bytes_atomic(path: str | os.PathLike, data: bytes, option: str = "out") -> Path:
    """Write ``data`` to ``path``: temporary file (short name) in the same directory, fsync, rename."""
    path = _nonempty(path, option)
    old = _check_output_entry(path, option)
    parent = _check_parent(path, option)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".sg", dir=parent)
    except OSError as exc:
        raise UserError(f"{option}: cannot write {path} ({exc.strerror})", param=option) from None
    try:
        # A file that is replaced keeps its permissions; a new one gets the umask's.
        _publish_mode(fd, mode=stat.S_IMODE(old.st_mode) if old else None)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        # Checked again just before the rename: a symlink planted meanwhile is refused too.
        _check_output_entry(path, option)
        os.replace(tmp, path)
        _fsync_dir(parent)
    except OSError as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise UserError(f"{option}: cannot write {path} ({exc.strerror or exc})", param=option) from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def write_json_atomic(path: str | os.PathLike, obj: Any, option: str = "out") -> Path:
    try:
        text = json.dumps(obj, indent=2, allow_nan=False)
    except ValueError:  # NaN/inf that passed every check: refused, never written as invalid JSON
        raise UserError(f"{option}: the result holds a non-finite number for these inputs "
                        f"(outside what the model computes; check the units)", param=option) from None
    return write_text_atomic(path, text + "\n", option)


def _mb(n: int) -> str:
    return f"{n / 1e6:.3g} MB" if n >= 1e5 else f"{n} bytes"


def read_user_bytes(path: str | os.PathLike, option: str, kind: str = "text") -> bytes:
    """The bytes of a regular file the user named, at most ``INPUT_CAPS_BYTES[kind]``.

    A FIFO, device or socket is refused before it is opened (nothing blocks, /dev/zero is not
    read until memory runs out); the file is opened non-blocking and checked again on its
    descriptor, so a path swapped for a FIFO meanwhile cannot block either."""
    path = _nonempty(path, option)
    cap = INPUT_CAPS_BYTES[kind]
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise UserError(f"{option}: file {path} not found", param=option) from None
    except OSError as exc:
        raise UserError(f"{option}: cannot read {path} ({exc.strerror})", param=option) from None
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"{option}: {path} is {_kind(st.st_mode)}; shapegen reads only regular files", param=option)
    if st.st_size > cap:
        raise UserError(f"{option}: {path} is {_mb(st.st_size)}, more than the {_mb(cap)} a {kind} "
                        f"file may have", param=option)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except OSError as exc:
        raise UserError(f"{option}: cannot read {path} ({exc.strerror})", param=option) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UserError(f"{option}: {path} is not a regular file; shapegen reads only regular files", param=option)
        chunks, size = [], 0
        while True:
            chunk = os.read(fd, min(1 << 20, cap + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > cap:
                raise UserError(f"{option}: {path} is more than the {_mb(cap)} a {kind} file may have", param=option)
        return b"".join(chunks)
    except OSError as exc:
        raise UserError(f"{option}: cannot read {path} ({exc.strerror})", param=option) from None
    finally:
        os.close(fd)


def read_user_text(path: str | os.PathLike, option: str, encoding: str = "utf-8-sig",
                   kind: str = "text") -> str:
    """The text of a file the user named (see :func:`read_user_bytes`); a UTF-8 byte-order mark
    (Excel's "CSV UTF-8", Windows editors) is dropped."""
    data = read_user_bytes(path, option, kind)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise UserError(f"{option}: {path} is not {encoding.replace('-sig', '')} text "
                        f"(byte {exc.start})", param=option) from None


# Containers nested deeper than this are refused: every document shapegen reads is at most
# four levels deep, and the parsers recurse (a 100 000-deep list would exhaust the stack).
MAX_NESTING = 32
_TOP_NAMES = {dict: "an object {...}", list: "a list [...]", str: "a string", type(None): "null",
              bool: "a boolean", int: "a number", float: "a number"}


class _NotFinite(ValueError):
    pass


def _reject_constant(name: str):
    raise _NotFinite(name)


def _finite_float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise _NotFinite(text)
    return v


def nesting_depth(obj: Any) -> int:
    """Depth of nested lists/dicts (0 for a scalar), without recursion."""
    depth, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            o = list(o.values())
        if isinstance(o, list):
            depth = max(depth, d)
            if d > MAX_NESTING:
                return d
            stack += [(x, d + 1) for x in o]
    return depth


def parse_json(text: str, where: str, top: type = dict) -> Any:
    """``json.loads`` for user files: NaN/Infinity and overflowing numbers refused, nesting
    limited to :data:`MAX_NESTING`, the top level of type ``top``; UserErrors name ``where``."""
    try:
        doc = json.loads(text, parse_constant=_reject_constant, parse_float=_finite_float)
    except _NotFinite as exc:
        raise UserError(f"{where}: {exc} is not a finite number", param=lead(where)) from None
    except RecursionError:
        raise UserError(f"{where}: nested deeper than {MAX_NESTING} levels", param=lead(where)) from None
    except json.JSONDecodeError as exc:
        raise UserError(f"{where}: not valid JSON ({exc.msg} at line {exc.lineno})", param=lead(where)) from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise UserError(f"{where}: not valid JSON ({' '.join(str(exc).split())[:80]})", param=lead(where)) from None
    if not isinstance(doc, top):
        raise UserError(f"{where}: the top level must be {_TOP_NAMES[top]}, not "
                        f"{_TOP_NAMES.get(type(doc), type(doc).__name__)}", param=lead(where))
    if nesting_depth(doc) > MAX_NESTING:
        raise UserError(f"{where}: nested deeper than {MAX_NESTING} levels", param=lead(where))
    return doc


def parse_toml(text: str, where: str) -> dict:
    """``tomllib.loads`` for user files, nesting limited like :func:`parse_json`."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    try:
        doc = tomllib.loads(text)
    except RecursionError:
        raise UserError(f"{where}: nested deeper than {MAX_NESTING} levels", param=lead(where)) from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{where}: not valid TOML ({exc})", param=lead(where)) from None
    except ValueError as exc:
        raise UserError(f"{where}: not valid TOML ({' '.join(str(exc).split())[:80]})", param=lead(where)) from None
    if nesting_depth(doc) > MAX_NESTING:
        raise UserError(f"{where}: nested deeper than {MAX_NESTING} levels", param=lead(where))
    return doc


def read_user_json(path: str | os.PathLike, option: str, kind: str = "manifest",
                   top: type = dict) -> Any:
    """A JSON file the user named, through the input policy; errors name ``option`` and the file."""
    return parse_json(read_user_text(path, option, kind=kind), f"{option} {path}", top)


# --------------------------------------------------------------------------------------------
# One command's files: no output may be an input or another output
# --------------------------------------------------------------------------------------------

def _identity(path: Path) -> tuple[str, tuple[int, int] | None]:
    real = os.path.realpath(path)
    try:
        st = os.stat(path)
        return real, (st.st_dev, st.st_ino)
    except OSError:
        return real, None


def _same(a, b) -> bool:
    return a[0] == b[0] or (a[1] is not None and a[1] == b[1])


def check_distinct(outputs: Iterable[tuple[str, str, bool]],
                   inputs: Iterable[tuple[str, str]]) -> None:
    """Refuse a command whose outputs overlap each other or its inputs.

    ``outputs``: ``(name, path, is_directory)``; ``inputs``: ``(name, path)`` (files or
    directories). A file output may be no input and no other output (same path, through a
    symlink or a hard link); a directory output may contain no input and no other output.
    """
    outs = [(name, Path(p), is_dir, _identity(Path(p))) for name, p, is_dir in outputs]
    ins = [(name, Path(p), _identity(Path(p))) for name, p in inputs]
    for i, (name, path, is_dir, ident) in enumerate(outs):
        for other, opath, _odir, oident in outs[:i]:
            if _same(ident, oident):
                raise UserError(f"{name}: {path} is also the {other} output; give each output its own file")
        for iname, ipath, iident in ins:
            if _same(ident, iident):
                raise UserError(f"{name}: {path} is the input {iname}; it would be overwritten "
                                f"(write to another file)")
        if is_dir:
            root = ident[0].rstrip(os.sep) + os.sep
            for other, opath, _odir, oident in outs:
                if other != name and oident[0].startswith(root):
                    raise UserError(f"{name}: the {other} output {opath} is inside {path}, "
                                    f"which is replaced as a whole")
            for iname, ipath, iident in ins:
                if iident[0].startswith(root):
                    raise UserError(f"{name}: the input {iname} {ipath} is inside {path}, "
                                    f"which is replaced as a whole; choose another directory")


# --------------------------------------------------------------------------------------------
# Directory outputs
# --------------------------------------------------------------------------------------------

def _listed_files(directory: Path, marker: str, listing_key: str) -> set[str] | None:
    """The files the previous output's manifest says it wrote (None: no usable manifest)."""
    m = directory / marker
    try:
        st = os.lstat(m)
        if not stat.S_ISREG(st.st_mode) or st.st_size > INPUT_CAPS_BYTES["manifest"]:
            return None
        doc = json.loads(m.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    files = doc.get(listing_key) if isinstance(doc, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        return None
    return set(files) | {marker}


def output_files(directory: Path) -> list[str]:
    """Every entry of ``directory`` that is not a directory, as sorted relative POSIX paths
    (symlinks and special files included, never followed)."""
    out = []
    for root, dirs, files in os.walk(directory, followlinks=False):
        rel = Path(root).relative_to(directory)
        for d in list(dirs):
            if os.path.islink(os.path.join(root, d)):
                files.append(d)  # a symlink to a directory is an entry, not a place to walk
        out += [(rel / f).as_posix() for f in files]
    return sorted(out)


def _foreign_files(directory: Path, marker: str, listing_key: str) -> list[str] | None:
    """Files in ``directory`` that the previous output did not write (None: no manifest)."""
    listed = _listed_files(directory, marker, listing_key)
    if listed is None:
        return None
    return [f for f in output_files(directory) if f not in listed]


def _refusal(path: Path, option: str, marker: str | None, listing_key: str) -> str | None:
    if not any(path.iterdir()):
        return None
    if not marker:
        return f"{option}: {path} exists and is not empty; choose a new directory"
    foreign = _foreign_files(path, marker, listing_key)
    if foreign is None:
        return (f"{option}: {path} exists and is not a previous shapegen output (no {marker} "
                f"listing its files); choose a new directory")
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        return (f"{option}: {path} holds {len(foreign)} file(s) shapegen did not write ({shown}); "
                f"move them out or choose a new directory (a previous output is replaced as a whole)")
    return None


def check_output_dir(path: str | os.PathLike, option: str = "out", marker: str | None = None,
                     listing_key: str = "files") -> Path:
    """Refuse a directory output before any work (see :func:`atomic_directory`)."""
    path = _nonempty(path, option)
    if os.path.islink(path):
        raise UserError(f"{option}: {path} is a symbolic link; name the directory itself", param=option)
    path = Path(os.path.abspath(path))
    if path == Path(path.anchor) or Path.cwd().resolve().is_relative_to(path.resolve()):
        raise UserError(f"{option}: {path} is the current directory or one of its parents; "
                        f"choose a new directory (it would be replaced as a whole)", param=option)
    _check_parent(path, option)
    if path.exists():
        if not path.is_dir():
            raise UserError(f"{option}: {path} exists and is not a directory", param=option)
        reason = _refusal(path, option, marker, listing_key)
        if reason:
            raise UserError(reason, param=option)
    return path


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, option: str = "out",
                     marker: str | None = None, listing_key: str = "files") -> Iterator[Path]:
    """Yield a temporary sibling directory; on success it replaces ``path`` as a whole.

    On any exception the temporary directory is removed and ``path`` is left untouched, so a
    failed render never leaves a partial output tree. An existing ``path`` is replaced only if
    it is empty or every file in it is listed under ``listing_key`` of its ``marker`` (the
    manifest a previous run of the same command wrote): a user's own file is never deleted.
    The check is made before the work and again at the swap (the previous tree is moved aside,
    checked, and moved back if anything foreign appeared meanwhile).
    """
    path = check_output_dir(path, option, marker, listing_key)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".sg", dir=path.parent))
    except OSError as exc:
        raise UserError(f"{option}: cannot write in {path.parent} ({exc.strerror})", param=option) from None
    try:
        _publish_mode(tmp, directory=True)
        yield tmp
        if path.exists():
            old = path.with_name(f".sg{secrets.token_hex(4)}")
            os.replace(path, old)
            reason = _refusal(old, option, marker, listing_key)
            if reason:
                os.replace(old, path)
                raise UserError(reason.replace(str(old), str(path)), param=option)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
