"""The build cache (issue 17 item 2, issue 11 item 2): private to the user, keyed by content
(no absolute paths), verified before use, safe under concurrent processes, LRU-bounded."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from shapegen.firmware.build import cache as bc
from shapegen.firmware.build import host as hostbuild
from shapegen.firmware.render import render_tree

ROOT = Path(__file__).resolve().parents[1]
TIMES, AMPS = [0.0, 0.3, 0.7], [1.0, -1.0, 1.0]
needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no host C compiler")


@pytest.fixture
def root(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(bc.ENV_DIR, str(d))
    return d


def entries(root: Path, kind: str) -> dict:
    """The cache's entries of one kind: key -> entry document."""
    out = {}
    for e in (root / "entries").glob("*.json"):
        doc = json.loads(e.read_text())
        if doc.get("kind") == kind:
            out[e.stem] = doc
    return out


class Counting:
    """A build that concatenates its inputs (so a wrong input set shows) and counts runs."""

    def __init__(self):
        self.runs = 0

    def __call__(self, work: Path, out: Path) -> None:
        self.runs += 1
        out.write_bytes(b"|".join(p.read_bytes() for p in sorted(work.rglob("*")) if p.is_file()))


def test_hit_on_the_second_request_and_miss_on_other_content(root):
    build = Counting()
    a = bc.get_or_build("t", {"a.c": b"one", "h/x.h": b"two"}, ["-O2"], build)
    assert a.read_bytes() == b"one|two" and build.runs == 1
    assert bc.get_or_build("t", {"a.c": b"one", "h/x.h": b"two"}, ["-O2"], build) == a
    assert build.runs == 1                                          # hit: no build
    b = bc.get_or_build("t", {"a.c": b"one!", "h/x.h": b"two"}, ["-O2"], build)
    c = bc.get_or_build("t", {"a.c": b"one", "h/x.h": b"two"}, ["-O3"], build)
    d = bc.get_or_build("u", {"a.c": b"one", "h/x.h": b"two"}, ["-O2"], build)
    assert build.runs == 4 and b.read_bytes() == b"one!|two" and b != a
    assert c.read_bytes() == d.read_bytes() == a.read_bytes()      # same bytes, own entries
    with pytest.raises(ValueError):
        bc.get_or_build("t", {"../evil.c": b""}, [], build)


def test_the_cache_is_in_the_users_cache_directory(tmp_path, monkeypatch):
    monkeypatch.delenv(bc.ENV_DIR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert bc.cache_root() == tmp_path / "xdg" / "shapegen"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert bc.default_root() == tmp_path / "home" / ".cache" / "shapegen"
    assert (os.stat(bc.cache_root()).st_mode & 0o777) == 0o700


@pytest.mark.parametrize("corrupt", ["flip", "truncate", "entry", "missing"])
def test_a_corrupt_entry_is_rebuilt_never_used(root, corrupt):
    build = Counting()
    inputs = {"a.c": b"x" * 1000}
    a = bc.get_or_build("t", inputs, [], build)
    entry = next((root / "entries").glob("*.json"))
    if corrupt == "flip":
        data = bytearray(a.read_bytes())
        data[500] ^= 1
        a.write_bytes(bytes(data))
    elif corrupt == "truncate":
        a.write_bytes(a.read_bytes()[:10])
    elif corrupt == "entry":
        entry.write_text("{not json")
    else:
        a.unlink()
    b = bc.get_or_build("t", inputs, [], build)
    assert build.runs == 2 and b.read_bytes() == b"x" * 1000


def test_a_directory_others_can_use_is_refused_in_one_line(tmp_path, monkeypatch):
    d = tmp_path / "c"
    bc.cache_root(d)
    os.chmod(d, 0o755)
    with pytest.raises(bc.CacheError, match="mode 0755"):
        bc.cache_root(d)
    os.chmod(d, 0o700)
    os.chmod(bc.private_dir(d / "blobs"), 0o770)
    with pytest.raises(bc.CacheError, match="mode 0770"):
        bc.get_or_build("t", {"a": b""}, [], Counting(), root=d)
    link = tmp_path / "link"
    link.symlink_to(d)
    with pytest.raises(bc.CacheError, match="symbolic link"):
        bc.cache_root(link)
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)                       # world-writable without the sticky bit
    with pytest.raises(bc.CacheError, match="anyone may write"):
        bc.cache_root(shared / "c")
    if os.geteuid() == 0:                         # a directory another user planted
        planted = tmp_path / "planted"
        planted.mkdir(mode=0o700)
        os.chown(planted, 65534, 65534)
        with pytest.raises(bc.CacheError, match="owned by uid 65534"):
            bc.cache_root(planted)


@needs_gcc
def test_emulate_refuses_a_shared_cache_directory(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    shaper = tmp_path / "s.json"
    shaper.write_text(json.dumps({"format": "shapegen.shaper/1", "impulses": [
        {"time_s": t, "amplitude": a} for t, a in zip(TIMES, AMPS)]}))
    env = {**os.environ, "PYTHONPATH": str(ROOT), bc.ENV_DIR: str(shared)}
    r = subprocess.run([sys.executable, "-m", "shapegen", "emulate", str(shaper)], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stdout == "", r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "mode 0777" in err[0] and "Traceback" not in r.stderr


@needs_gcc
def test_a_tree_hits_wherever_it_is_rendered(tmp_path, root):
    for where in ("one", "two/deeper"):
        (tmp_path / where).parent.mkdir(parents=True, exist_ok=True)
        render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / where)
    a = hostbuild.build_host_library(tmp_path / "one")
    objects = entries(root, "host-obj")
    b = hostbuild.build_host_library(tmp_path / "two" / "deeper")
    assert a == b and len(entries(root, "host-lib-sg")) == 1
    assert len(objects) == len(hostbuild.generated_sources(tmp_path / "one")) == 12
    assert entries(root, "host-obj") == objects                # nothing compiled for the second
    core = hostbuild.load_core(a)
    assert core.sg_core_sizeof() > 0
    # an edited source is another entry, built from the edited bytes
    (tmp_path / "one" / "shaper_table.c").write_text(
        (tmp_path / "one" / "shaper_table.c").read_text()
        + "int sg_edit_probe(void);\nint sg_edit_probe(void) { return 7; }\n")
    c = hostbuild.build_host_library(tmp_path / "one")
    assert c != a and len(entries(root, "host-lib-sg")) == 2
    new = {k: d for k, d in entries(root, "host-obj").items() if k not in objects}
    assert [d["unit"] for d in new.values()] == ["inc0/shaper_table.c"]    # the one edited unit
    import ctypes
    assert ctypes.CDLL(str(c)).sg_edit_probe() == 7


_WORKER = r"""
import sys, time
from pathlib import Path
from shapegen.firmware.build import cache as bc
payload = {"a.c": b"same input"}
def build(work, out):
    with open(out, "wb") as f:              # slow, in pieces: a reader must never see half
        for i in range(50):
            f.write(bytes([i]) * 2000)
            f.flush()
            time.sleep(0.001)
for n in range(int(sys.argv[1])):
    p = bc.get_or_build("race", payload, [], build)
    assert p.read_bytes() == b"".join(bytes([i]) * 2000 for i in range(50)), "corrupt"
    other = bc.get_or_build("race", {"a.c": b"other %d" % n}, [], build)
    assert other.stat().st_size == 100000
print("ok")
"""


def test_concurrent_builders_do_not_corrupt(root):
    env = {**os.environ, "PYTHONPATH": str(ROOT), bc.ENV_DIR: str(root), bc.ENV_MAX_MB: "1"}
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER, "8"], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert all(o[0].strip() == "ok" for o in outs)
    assert not list((root / "blobs").glob(".tmp-*"))
    for e in (root / "entries").glob("*.json"):               # every entry names a valid blob
        doc = json.loads(e.read_text())
        assert bc._file_sha256(root / "blobs" / (doc["sha256"] + doc["suffix"])) == doc["sha256"]


def test_eviction_keeps_the_cache_within_its_bound_least_recently_used_first(root, monkeypatch):
    monkeypatch.setenv(bc.ENV_MAX_MB, str(50_000 / 2 ** 20))       # room for five 10 kB blobs
    build = Counting()
    inputs = [{"a": bytes([i]) * 10_000} for i in range(12)]
    first = None
    for i, inp in enumerate(inputs):
        path = bc.get_or_build("t", inp, [], build)
        first = first or path
        # entries age deterministically: i seconds after 2001 (a hit stamps the real now)
        os.utime(root / "entries" / f"{bc.cache_key('t', inp, [])}.json", (1e9 + i, 1e9 + i))
        if i == 3:
            assert bc.get_or_build("t", inputs[0], [], build) == first      # used again
        assert sum(p.stat().st_size for p in (root / "blobs").iterdir()) <= 50_000
    assert build.runs == 12
    left = {p.read_bytes()[:1] for p in (root / "blobs").iterdir()}
    assert left == {bytes([i]) for i in (0, 8, 9, 10, 11)}        # the recently used one stays


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi toolchain missing")
def test_cortex_m3_images_compile_the_tree_once_then_come_from_the_cache(tmp_path, root):
    from shapegen.firmware.build import cortexm3
    man = render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "fw")
    variants = [("size", (), ()), ("measure", (), ("sg_measure_handler",)),
                ("fir", ("SG_FIR_COMPARISON=1",), ("sg_measure_fir_handler",))]

    def images(work):
        src = cortexm3.CortexSources(tmp_path / "fw", man, work / "objects")
        imgs = {n: cortexm3.build_image(tmp_path / "fw", man, work / n, defines=d, name=n, keep=k,
                                        sources=src) for n, d, k in variants}
        return src, imgs

    cold_src, cold = images(tmp_path / "cold")
    # one compile of every source, one of the two files that name the FIR macro, three links
    assert cold_src.compiles == 2
    assert sorted(p.name for p in (tmp_path / "cold" / "objects" / "obj1").glob("*.o")) == \
        ["main.o", "measure.o"]
    assert "sg_measure_handler" in cold["measure"].symbols
    assert "sg_measure_handler" not in cold["size"].symbols            # gc-sections: not kept
    assert "sg_fir_tick_isr" in cold["fir"].symbols and "sg_fir_tick_isr" not in cold["size"].symbols
    warm_src, warm = images(tmp_path / "warm")
    assert warm_src.compiles == 0                                        # no compiler, no linker
    assert all(warm[n].flash == cold[n].flash and warm[n].text_bytes == cold[n].text_bytes
               for n, _, _ in variants)
