"""The user's shapegen cache directory, and a store of computed results in it.

Two caches share the directory: the build cache (:mod:`shapegen.firmware.build.cache`: compiled
libraries and images) and the result store here (:func:`load_result` / :func:`store_result`:
JSON documents of deterministic computations, e.g. a band design, keyed by everything the
result depends on). The directory is ``$SHAPEGEN_CACHE_DIR``, else ``$XDG_CACHE_HOME/shapegen``,
else ``~/.cache/shapegen``; it must be private to this user (docs/security.md), and every
directory of it is checked on each use (:func:`private_dir`).

A stored result is a pure function of its key: the key holds the computation's inputs and a
hash of the code that computes it (the caller's business, see ``code_hash``), so a hit returns
the same bits the computation would. An entry records the SHA-256 of its payload; a truncated or
altered entry is a miss (recomputed, then replaced), never used. Entries are written to a
temporary file, fsynced and renamed (concurrent processes see a whole entry or none), and the
least recently used are removed beyond :data:`MAX_RESULTS`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import stat
import tempfile
from pathlib import Path
from typing import Any, Iterable

from shapegen.errors import UserError

ENV_DIR = "SHAPEGEN_CACHE_DIR"
#: Set to 0 to compute every result afresh (the build cache is not affected).
ENV_RESULTS = "SHAPEGEN_RESULT_CACHE"
#: Result entries kept (a band design is a few kB).
MAX_RESULTS = 512
RESULTS_SCHEMA = 1


class CacheError(UserError):
    """The cache directory is not private to this user; nothing was loaded from it."""


def default_root() -> Path:
    """The cache root by the environment (not created, not checked)."""
    explicit = os.environ.get(ENV_DIR)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    # XDG: a relative XDG_CACHE_HOME is invalid and must be ignored
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "shapegen"


def _refuse(path: Path, why: str):
    raise CacheError(f"build cache: {path} {why}; refusing to use it (remove it or set "
                     f"{ENV_DIR} to a directory only you can write)")


def private_dir(path: Path | str) -> Path:
    """``path`` as a directory private to this user: created 0700 if missing, else checked
    (a directory, not a symlink, owned by this user, no group/other bits). Raises
    :class:`CacheError` otherwise."""
    path = Path(path)
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
    except OSError as exc:
        _refuse(path, f"cannot be created ({exc.strerror or exc.__class__.__name__})")
    if stat.S_ISLNK(st.st_mode):
        _refuse(path, "is a symbolic link")
    if not stat.S_ISDIR(st.st_mode):
        _refuse(path, "is not a directory")
    if st.st_uid != os.geteuid():
        _refuse(path, f"is owned by uid {st.st_uid}, not by you (uid {os.geteuid()})")
    if st.st_mode & 0o077:
        _refuse(path, f"has mode {stat.S_IMODE(st.st_mode):04o}, not 0700")
    parent = os.stat(path.parent)
    if parent.st_mode & stat.S_IWOTH and not parent.st_mode & stat.S_ISVTX:
        _refuse(path, f"is in {path.parent}, which anyone may write (others could swap it)")
    return path


def cache_root(root: Path | str | None = None) -> Path:
    """The checked cache root (``root`` overrides the environment, e.g. a test's tmp dir)."""
    return private_dir(Path(root) if root is not None else default_root())


# ----------------------------------------------------------------------------- results

def results_enabled() -> bool:
    return os.environ.get(ENV_RESULTS, "1").strip() not in ("0", "no", "off", "false")


@functools.lru_cache(maxsize=None)
def code_hash(*modules: str) -> str:
    """SHA-256 over the source files of ``modules`` (dotted names) and the numeric libraries'
    versions: a result keyed by it is recomputed when any of that code changes."""
    import importlib.util

    import numpy
    h = hashlib.sha256(f"numpy {numpy.__version__}\n".encode())
    try:
        import scipy
        h.update(f"scipy {scipy.__version__}\n".encode())
    except ImportError:            # pragma: no cover - a dependency
        pass
    for name in sorted(set(modules)):
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.origin or not os.path.isfile(spec.origin):
            raise RuntimeError(f"code_hash: no source for {name}")
        h.update(name.encode() + b"\0" + Path(spec.origin).read_bytes() + b"\0")
    return h.hexdigest()


def result_key(kind: str, inputs: Any, code: str) -> str:
    """The key of a result: what it is, its inputs (JSON; floats exactly, as ``float.hex``) and
    the hash of the code that computes it."""
    def exact(x):
        if isinstance(x, float):
            return {"f": x.hex()}
        if isinstance(x, dict):
            return {str(k): exact(v) for k, v in sorted(x.items())}
        if isinstance(x, (list, tuple)):
            return [exact(v) for v in x]
        if x is None or isinstance(x, (bool, int, str)):
            return x
        raise TypeError(f"result_key: {type(x).__name__} is not a plain input")
    doc = {"schema": RESULTS_SCHEMA, "kind": kind, "inputs": exact(inputs), "code": code}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _results_dir(root: Path | str | None) -> Path:
    return private_dir(cache_root(root) / "results")


def load_result(key: str, root: Path | str | None = None) -> Any | None:
    """The stored result of ``key`` (its JSON value), or None: absent, disabled, or corrupt
    (then the entry is removed and the caller recomputes)."""
    if not results_enabled():
        return None
    entry = _results_dir(root) / f"{key}.json"
    try:
        doc = json.loads(entry.read_text(encoding="utf-8"))
        payload = doc["payload"]
        if not isinstance(payload, str) or hashlib.sha256(payload.encode()).hexdigest() != doc["sha256"]:
            raise ValueError("payload does not match its hash")
        value = json.loads(payload)
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError):
        _unlink(entry)
        return None
    try:
        os.utime(entry)               # LRU: a hit is a use
    except OSError:
        pass
    return value


def store_result(key: str, value: Any, root: Path | str | None = None) -> Any:
    """Store ``value`` (plain JSON data) as ``key``; returns it as a later :func:`load_result`
    will (through JSON), so a computed and a loaded result are the same data."""
    payload = json.dumps(value, sort_keys=True, allow_nan=True)
    if not results_enabled():
        return json.loads(payload)
    directory = _results_dir(root)
    doc = json.dumps({"sha256": hashlib.sha256(payload.encode()).hexdigest(), "payload": payload})
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(doc)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, directory / f"{key}.json")
    except BaseException:
        _unlink(Path(tmp))
        raise
    _evict(directory)
    return json.loads(payload)


def _evict(directory: Path) -> None:
    keep = MAX_RESULTS
    entries = []
    for p in directory.glob("*.json"):
        try:
            entries.append((p.stat().st_mtime, p))
        except OSError:
            continue
    entries.sort(reverse=True)
    for _, p in entries[keep:]:
        _unlink(p)


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def plain(x: Any) -> Any:
    """numpy scalars and arrays (and tuples) as plain JSON data."""
    import numpy as np
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


__all__: Iterable[str] = ("CacheError", "ENV_DIR", "cache_root", "default_root", "private_dir",
                          "code_hash", "result_key", "load_result", "store_result", "plain")
