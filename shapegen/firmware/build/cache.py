"""One build cache for everything shapegen compiles: host libraries (tests, ``emulate``,
``emulate --serve``, ``demo``), host executables and Cortex-M3 images (``build``, the
processor-in-the-loop run).

What it guarantees (docs/security.md):

* **Private.** The cache lives in the user's cache directory — ``$SHAPEGEN_CACHE_DIR``, else
  ``$XDG_CACHE_HOME/shapegen``, else ``~/.cache/shapegen`` — never in /tmp. Every directory
  of it is created 0700 and, on every use, must be a real directory (not a symlink) owned by
  this user with no group/other permissions, inside a parent others cannot rename it in;
  anything else is refused with one line (:class:`CacheError`). A second local user can
  therefore neither plant nor swap a library that a shapegen process then loads.
* **Content-keyed.** The key is the SHA-256 of the *bytes* of every input (by relative
  name), the flags, the identity of every tool (``--version`` and ``-dumpmachine``) and the
  version of the firmware templates — no absolute path, so the same tree rendered anywhere
  hits the same entry. The build runs on a private copy of exactly those bytes, so the entry
  is the build of what was hashed, even if the files change meanwhile.
* **Verified.** An entry records its artifact's SHA-256; the artifact is hashed again before
  its path is returned, and a mismatch (truncation, bit rot, tampering by root) makes it a
  miss that is rebuilt — a corrupt entry is never used.
* **Safe under concurrency.** Artifacts are content-addressed blobs, written as a temporary
  file in the same directory, fsynced and renamed; the entry (key -> blob hash) is renamed
  into place after its blob. Two processes building the same key both succeed, and a reader
  always sees a complete, consistent entry or none.
* **Bounded.** After each store the least recently used entries are removed until the blobs
  fit ``$SHAPEGEN_CACHE_MAX_MB`` (default 256 MB); a hit refreshes its entry's time.

The API is :func:`get_or_build`. Under a library or an image there is a second layer,
:func:`objects`: every translation unit is an entry of its own, keyed by its source, the
headers it includes (found as gcc finds them, :func:`include_closure`), the flags and the
compiler, so two trees that differ in one generated header share the objects of the units
that do not include it; the artifact is then linked from the objects. The artifact's own key
(all inputs) is still looked up first: a warm hit costs one hash.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import posixpath
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path, PurePosixPath
from typing import Callable, Mapping, Sequence

from shapegen.errors import UserError
# The directory and its checks are shared with the result store (layer 0).
from shapegen.cachedir import CacheError, ENV_DIR, _refuse, cache_root, default_root, private_dir  # noqa: F401

ENV_MAX_MB = "SHAPEGEN_CACHE_MAX_MB"
DEFAULT_MAX_BYTES = 256 * 1024 * 1024
#: Bump when the layout or the key's composition changes: old entries become misses.
SCHEMA = 1
_STALE_TMP_S = 3600.0


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@functools.lru_cache(maxsize=None)
def tool_identity(tool: str) -> str:
    """What a compiler is, for the key: its ``--version`` and ``-dumpmachine`` output."""
    try:
        version = subprocess.run([tool, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        raise UserError(f"compiler {tool!r} not found (install it or fix its SHAPEGEN_*_CC)") from None
    try:
        machine = subprocess.run([tool, "-dumpmachine"], capture_output=True, text=True).stdout
    except OSError:
        machine = ""
    return version.strip() + "\n" + machine.strip()


@functools.lru_cache(maxsize=None)
def templates_version() -> str:
    """A hash of every firmware template (the code generator's part of what is compiled)."""
    from shapegen.firmware import templates_root
    root = templates_root()
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file() and "__pycache__" not in p.parts:
            h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def _check_name(name: str) -> str:
    p = PurePosixPath(name)
    if not name or p.is_absolute() or ".." in p.parts or "\\" in name or "\0" in name:
        raise ValueError(f"cache input name {name!r} must be a relative path without '..'")
    return p.as_posix()


def cache_key(kind: str, inputs: Mapping[str, bytes], flags: Sequence[str],
              tools: Sequence[str] = ()) -> str:
    """The entry's key: content of the inputs, flags, tool identities, templates' version."""
    doc = {"schema": SCHEMA, "kind": kind,
           "inputs": sorted((_check_name(n), _sha256(bytes(b))) for n, b in inputs.items()),
           "flags": [str(f) for f in flags],
           "tools": [tool_identity(t) for t in tools],
           "templates": templates_version()}
    return _sha256(json.dumps(doc, sort_keys=True).encode())


def _max_bytes() -> int:
    raw = os.environ.get(ENV_MAX_MB)
    if raw:
        try:
            return max(0, int(float(raw) * 1024 * 1024))
        except ValueError:
            raise UserError(f"{ENV_MAX_MB}: {raw!r} is not a number of megabytes") from None
    return DEFAULT_MAX_BYTES


def _write_atomic(directory: Path, name: str, data: bytes | None = None, src: Path | None = None) -> Path:
    """``data`` (or a copy of ``src``) as ``directory/name``: temp file there, fsync, rename."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            if src is not None:
                with open(src, "rb") as s:
                    shutil.copyfileobj(s, f)
            else:
                f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o600 if src is None else 0o700)
        os.replace(tmp, directory / name)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return directory / name


def _entry_dirs(root: Path) -> tuple[Path, Path]:
    return private_dir(root / "entries"), private_dir(root / "blobs")


def _verified(key: str, root: Path | str | None, keep_bytes: bool) -> tuple[Path, bytes | None] | None:
    """(blob, its bytes when ``keep_bytes``) of ``key``'s artifact, hashed once as read; None
    when absent or corrupt (the entry is dropped then)."""
    entries, blobs = _entry_dirs(cache_root(root))
    entry = entries / f"{key}.json"
    try:
        doc = json.loads(entry.read_text(encoding="utf-8"))
        digest, suffix = str(doc["sha256"]), str(doc.get("suffix", ""))
        if len(digest) != 64 or "/" in suffix or not all(c in "0123456789abcdef" for c in digest):
            raise ValueError("malformed entry")
        blob = blobs / f"{digest}{suffix}"
        data = blob.read_bytes() if keep_bytes else None
        if (_sha256(data) if keep_bytes else _file_sha256(blob)) != digest:
            raise ValueError("content does not match its hash")
    except FileNotFoundError:
        if entry.exists():            # the entry is there, its blob is not
            _unlink(entry)
        return None
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError):
        _unlink(entry)                # corrupt: rebuilt by the caller, never used
        return None
    try:
        os.utime(entry)               # LRU: a hit is a use
    except OSError:
        pass
    return blob, data


def lookup(key: str, root: Path | str | None = None) -> Path | None:
    """The verified artifact of ``key``, or None (absent, or corrupt: then it is dropped)."""
    hit = _verified(key, root, keep_bytes=False)
    return None if hit is None else hit[0]


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def read_verified(key: str, root: Path | str | None = None) -> bytes | None:
    """The artifact of ``key`` as bytes, hashed as read (no window between the check and the
    use, and an eviction by another process after the read cannot take it away); None when
    absent or corrupt (the entry is dropped then)."""
    hit = _verified(key, root, keep_bytes=True)
    return None if hit is None else hit[1]


def store(key: str, artifact: Path, suffix: str = "", root: Path | str | None = None,
          meta: Mapping | None = None, evict_after: bool = True) -> Path:
    """Put ``artifact`` (a file) into the cache as ``key``; returns the cached path.
    ``evict_after=False`` leaves the bound to the caller's one :func:`evict` after a batch."""
    entries, blobs = _entry_dirs(cache_root(root))
    digest = _file_sha256(artifact)
    blob = blobs / f"{digest}{suffix}"
    if not (blob.is_file() and _file_sha256(blob) == digest):
        _write_atomic(blobs, blob.name, src=artifact)
    doc = {"sha256": digest, "suffix": suffix, "size": blob.stat().st_size, **(meta or {})}
    _write_atomic(entries, f"{key}.json", json.dumps(doc, sort_keys=True).encode())
    if evict_after:
        evict(root)
    return blob


def get_or_build(kind: str, inputs: Mapping[str, bytes], flags: Sequence[str],
                 build_fn: Callable[[Path, Path], None], *, tools: Sequence[str] = (),
                 suffix: str = "", root: Path | str | None = None) -> Path:
    """The cached artifact of building ``inputs`` with ``flags``, built on a miss.

    Parameters
    ----------
    kind : str
        What is built (``"host-lib"``, ``"cm3-elf"``, ...): part of the key.
    inputs : mapping of relative name -> bytes
        Everything the build reads. On a miss they are written under their names into a
        private work directory, and ``build_fn(work_dir, out_path)`` must build from there
        (run the compiler with ``cwd=work_dir`` and relative paths) into ``out_path``.
    flags : sequence of str
        Compiler/linker flags (relative paths only: they are part of the key).
    tools : sequence of str
        Commands whose identity (``--version``, ``-dumpmachine``) is part of the key.
    suffix : str
        File name ending of the artifact (``".so"``, ``".elf"``).
    root : path, optional
        Cache root instead of the user's cache directory.

    Returns
    -------
    Path
        The artifact in the cache, verified against its recorded hash. Do not modify it
        (copy it first); it stays valid until evicted.

    Raises
    ------
    CacheError
        The cache directory is not private to this user.
    Whatever ``build_fn`` raises (nothing is stored then).
    """
    key = cache_key(kind, inputs, flags, tools)
    hit = lookup(key, root)
    if hit is not None:
        return hit
    base = cache_root(root)
    with tempfile.TemporaryDirectory(prefix=".build-", dir=private_dir(base / "work")) as tmp:
        work = Path(tmp) / "src"
        for name, data in inputs.items():
            dst = work / _check_name(name)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(bytes(data))
        work.mkdir(exist_ok=True)
        out = Path(tmp) / f"artifact{suffix}"
        build_fn(work, out)
        if not out.is_file():
            raise RuntimeError(f"{kind} build produced no {out.name}")
        return store(key, out, suffix, root, {"kind": kind})


# ----------------------------------------------------------------------------- objects
# A unit's object depends on its source, the headers the preprocessor opens, the flags and
# the compiler. The headers are found by reading the #include lines the way gcc resolves them;
# where that reading could miss a dependency, the unit is keyed on every input instead.

_SPLICE = re.compile(rb"\\\r?\n")
_COMMENT_OR_LITERAL = re.compile(rb'//[^\n]*|/\*.*?(?:\*/|\Z)|"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\'',
                                 re.S)
_DIRECTIVE = re.compile(rb"^[ \t\f\v]*(?:#|%:)[ \t\f\v]*(include_next|include|import)\b[ \t\f\v]*(.*)$", re.M)
_HEADER_NAME = re.compile(rb'(?:"([^"\n]+)"|<([^>\n]+)>)')
_DEPENDENCY = re.compile(rb"__has_include|\bdependency\b")


def _strip_comment(m: re.Match) -> bytes:
    text = m.group(0)
    return b"\n" * text.count(b"\n") if text.startswith(b"/") else text


@functools.lru_cache(maxsize=4096)
def include_directives(text: bytes) -> tuple | None:
    """The ``#include`` lines of a C file, in order, as (quoted, header name) pairs; None when
    one cannot be read without the preprocessor: a macro (``#include NAME``), ``#include_next``
    or ``#import``, ``__has_include`` or ``#pragma GCC dependency`` (a dependency on a file no
    include names), a trigraph (``??=`` is ``#``). Directives inside ``#if 0`` and comments of
    other kinds count too: a header too many costs a recompile, never a wrong object."""
    text = _SPLICE.sub(b"", text)
    if b"??" in text:
        return None
    text = _COMMENT_OR_LITERAL.sub(_strip_comment, text)
    if _DEPENDENCY.search(text):
        return None
    out = []
    for m in _DIRECTIVE.finditer(text):
        name = _HEADER_NAME.match(m.group(2))
        if m.group(1) != b"include" or name is None:
            return None
        out.append((name.group(1) is not None, (name.group(1) or name.group(2)).decode("utf-8", "surrogateescape")))
    return tuple(out)


def include_closure(unit: str, files: Mapping[str, bytes],
                    include_dirs: Sequence[str]) -> tuple[list[str], list[str]] | None:
    """The files of ``files`` that ``unit`` includes, directly or through a header, found as
    gcc finds them: ``"x"`` in the including file's own directory, then in ``include_dirs`` in
    order; ``<x>`` in ``include_dirs`` only (names relative to the build's work directory).

    Returns (the names found, sorted; the names found nowhere in ``files``, sorted: system
    headers, which the compiler's identity covers), or None when an include cannot be
    resolved statically (:func:`include_directives`)."""
    found, system, todo = set(), set(), [unit]
    while todo:
        name = todo.pop()
        directives = include_directives(bytes(files[name]))
        if directives is None:
            return None
        here = posixpath.dirname(name)
        for quoted, header in directives:
            where = ([here] if quoted else []) + list(include_dirs)
            hit = None
            if not header.startswith("/"):
                hit = next((c for c in (posixpath.normpath(posixpath.join(d, header)) for d in where)
                            if c in files), None)
            if hit is None:
                system.add(header)
            elif hit not in found and hit != unit:
                found.add(hit)
                todo.append(hit)
    return sorted(found), sorted(system)


_OTHER_SEARCH = ("-include", "-imacros", "-iquote", "-isystem", "-idirafter", "-iprefix", "-iwithprefix",
                 "--include", "-nostdinc", "-I-")


def _search_is_known(flags: Sequence[str], include_dirs: Sequence[str]) -> bool:
    """Whether the headers are searched only where :func:`include_closure` looks: no forced
    include, no search directory other than ``include_dirs``."""
    return not any(str(f).startswith(_OTHER_SEARCH) or (str(f).startswith("-I") and str(f)[2:] not in include_dirs)
                   for f in flags)


def object_key(kind: str, unit: str, files: Mapping[str, bytes], include_dirs: Sequence[str],
               flags: Sequence[str], tools: Sequence[str] = (), digests: Mapping[str, str] | None = None) -> str:
    """The key of ``unit``'s object: its source and the headers it includes (every input when
    they cannot be found statically), the include directories, flags, compilers, templates."""
    digests = digests or {}
    closure = include_closure(unit, files, include_dirs) if _search_is_known(flags, include_dirs) else None
    used, system = ([n for n in files if n != unit], ["*"]) if closure is None else closure
    doc = {"schema": SCHEMA, "kind": kind, "unit": _check_name(unit),
           "inputs": sorted((_check_name(n), digests.get(n) or _sha256(bytes(files[n]))) for n in [unit, *used]),
           "system": system, "include_dirs": [str(d) for d in include_dirs],
           "flags": [str(f) for f in flags],
           "tools": [tool_identity(t) for t in tools],
           "templates": templates_version()}
    return _sha256(json.dumps(doc, sort_keys=True).encode())


def objects(kind: str, files: Mapping[str, bytes], units: Sequence[str], include_dirs: Sequence[str],
            flags: Sequence[str], compile_fn: Callable[[list], Mapping[str, Path]], *,
            tools: Sequence[str] = (), suffix: str = ".o", root: Path | str | None = None) -> dict:
    """The object of every unit (a name in ``files``), from the cache or compiled on a miss.

    ``compile_fn(missing)`` compiles the units that missed (in one compiler run where it can,
    :func:`compile_in_batches`) from a copy of ``files`` and returns unit -> object file; it
    raises on a compiler error, and then nothing is stored. Returns unit -> object bytes, read
    and verified (a corrupt entry is a miss, rebuilt), in the order of ``units``.
    """
    digests = {n: _sha256(bytes(b)) for n, b in files.items()}
    keys = {u: object_key(kind, u, files, include_dirs, flags, tools, digests) for u in units}
    got = {u: data for u in units if (data := read_verified(keys[u], root)) is not None}
    missing = [u for u in units if u not in got]
    if missing:
        built = compile_fn(missing)
        for u in missing:
            got[u] = Path(built[u]).read_bytes()
        for u in missing:
            store(keys[u], built[u], suffix, root, {"kind": kind, "unit": u}, evict_after=False)
        evict(root)
    return {u: got[u] for u in units}


def compile_in_batches(units: Sequence[str], work: Path,
                       run: Callable[[list], None]) -> dict:
    """Compile ``units`` (names relative to ``work``) with as few compiler processes as their
    file names allow: ``run(group)`` runs ``cc -c *group`` in ``work``, which leaves
    ``<stem>.o`` there; each group's objects move to a folder of their own before the next
    group (two units named alike go to different groups). Returns unit -> object file."""
    groups: list[list[str]] = []
    for u in units:
        stem = PurePosixPath(u).stem
        g = next((g for g in groups if all(PurePosixPath(v).stem != stem for v in g)), None)
        if g is None:
            groups.append(g := [])
        g.append(u)
    out = {}
    for i, group in enumerate(groups):
        run(group)
        dest = Path(tempfile.mkdtemp(prefix=f".objects{i}-", dir=work))
        for u in group:
            obj = f"{PurePosixPath(u).stem}.o"
            os.replace(work / obj, dest / obj)
            out[u] = dest / obj
    return out


def evict(root: Path | str | None = None, max_bytes: int | None = None) -> int:
    """Remove least recently used entries until the blobs fit ``max_bytes``; then also drop
    blobs no entry names. Temporary files older than an hour always go. Returns the bytes
    kept."""
    limit = _max_bytes() if max_bytes is None else max_bytes
    entries, blobs = _entry_dirs(cache_root(root))
    now = time.time()
    # Within the bound (the usual case) nothing is read but the blobs' sizes: reading every
    # entry after every store would cost more than the stores once objects are entries too.
    # Orphan blobs count towards the bound, so they are swept by the first full pass.
    sizes: dict[str, int] = {}
    with os.scandir(blobs) as listing:
        for p in listing:
            try:
                st = p.stat(follow_symlinks=False)
            except OSError:
                continue
            if p.name.startswith(".tmp-"):
                if now - st.st_mtime > _STALE_TMP_S:
                    _unlink(Path(p.path))
                continue
            sizes[p.name] = st.st_size
    total = sum(sizes.values())
    if total <= limit:
        _sweep_work(root, now)
        return total
    listed = []
    for e in entries.glob("*.json"):
        try:
            doc = json.loads(e.read_text(encoding="utf-8"))
            listed.append((e.stat().st_mtime, e, f"{doc['sha256']}{doc.get('suffix', '')}"))
        except (OSError, ValueError, KeyError, TypeError):
            _unlink(e)
    listed.sort(key=lambda x: x[0], reverse=True)      # newest first
    kept, dropped, total = set(), set(), 0
    for _, e, blob in listed:
        if blob not in sizes:
            _unlink(e)
            continue
        add = 0 if blob in kept else sizes[blob]
        if kept and total + add > limit:
            _unlink(e)
            dropped.add(blob)
            continue
        kept.add(blob)
        total += add
    for name in sizes:
        if name in kept:
            continue
        # A blob no entry names may be one another process just renamed in and is about to
        # write the entry for: only an old one is an orphan.
        try:
            if name in dropped or now - (blobs / name).stat().st_mtime > 60.0:
                _unlink(blobs / name)
        except OSError:
            pass
    _sweep_work(root, now)
    return total


def _sweep_work(root: Path | str | None, now: float) -> None:
    """Remove build directories older than an hour (of a process that died mid-build)."""
    work = cache_root(root) / "work"
    if work.is_dir():
        for d in work.glob(".build-*"):
            try:
                if now - d.stat().st_mtime > _STALE_TMP_S:
                    shutil.rmtree(d, ignore_errors=True)
            except OSError:
                pass
