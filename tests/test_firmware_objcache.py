"""The object layer of the build cache (issue 11): every translation unit is compiled once and
cached by its source and the headers it includes, so trees that differ in a generated header
share the objects of the units that do not include it. The dependencies are checked against
gcc's own (``gcc -MM``), the libraries and images built from shared objects against builds
from scratch."""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from shapegen.errors import UserError
from shapegen.firmware.build import cache as bc
from shapegen.firmware.build import host as hostbuild
from shapegen.firmware.render import render_tree

ROOT = Path(__file__).resolve().parents[1]
TIMES, AMPS = [0.0, 0.3, 0.7], [1.0, -1.0, 1.0]
OTHER_TIMES = [0.0, 0.25, 0.6]                     # another shaper_table.h, every other file equal
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="no host C compiler")
needs_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                               reason="arm-none-eabi toolchain missing")


@pytest.fixture
def root(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv(bc.ENV_DIR, str(d))
    return d


def counting_compiles(monkeypatch) -> list:
    """The units each host compiler run compiles (one list per run that compiles any)."""
    runs: list = []
    real = hostbuild.run_host_cc

    def counting(args, cwd=None):
        if "-c" in args:
            runs.append(sorted(a for a in args if a.endswith(".c")))
        return real(args, cwd)
    monkeypatch.setattr(hostbuild, "run_host_cc", counting)
    return runs


@pytest.fixture
def compiled(monkeypatch):
    return counting_compiles(monkeypatch)


@pytest.fixture(scope="module")
def built_a(tmp_path_factory):
    """Trees a and b (they differ only in shaper_table.h), a cache holding a's library, and
    the compiler runs that built it. Tests start from a copy of that cache (:func:`warm`)."""
    d = tmp_path_factory.mktemp("objcache")
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, d / "a")
    render_tree(OTHER_TIMES, AMPS, {}, "psoc5lp", 1000, d / "b")
    with pytest.MonkeyPatch.context() as mp:
        runs = counting_compiles(mp)
        lib = hostbuild.build_host_library(d / "a", out_dir=d / "cache")
    return d, lib.name, runs


@pytest.fixture
def warm(built_a, tmp_path, monkeypatch):
    """(trees directory, cache root) with a copy of :func:`built_a`'s cache as the cache."""
    d, _, _ = built_a
    shutil.copytree(d / "cache", tmp_path / "cache")
    monkeypatch.setenv(bc.ENV_DIR, str(tmp_path / "cache"))
    return d, tmp_path / "cache"


def object_units(root: Path, kind: str = "host-obj") -> dict:
    """key -> unit of every object entry in the cache."""
    out = {}
    for e in (root / "entries").glob("*.json"):
        doc = json.loads(e.read_text())
        if doc.get("kind") == kind:
            out[e.stem] = doc["unit"]
    return out


def gcc_dependencies(units, includes, cwd: Path, defines=()) -> dict:
    """unit -> the headers gcc's preprocessor opens for it outside the system directories
    (``gcc -MM``, one run), relative to ``cwd``: the reference the static scan must match."""
    out = subprocess.run(["gcc", "-std=c99", "-MM", *(f"-D{d}" for d in defines),
                          *(f"-I{i}" for i in includes), *map(str, units)],
                         cwd=cwd, capture_output=True, text=True, check=True).stdout
    rules = [r.split(":", 1)[1].split() for r in out.replace("\\\n", " ").splitlines() if r.strip()]
    assert len(rules) == len(units), out
    return {str(u): {os.path.normpath(w) for w in deps[1:]} for u, deps in zip(units, rules)}


def tree_units(tree: Path):
    """(inputs, units, include dirs, tag -> directory) of a tree's host library build."""
    return hostbuild.build_inputs(hostbuild.generated_sources(tree), hostbuild.include_dirs(tree))


def units_including(tree: Path, header: str) -> set:
    """The host units of ``tree`` whose gcc dependencies include ``header``, as tagged names."""
    inputs, units, incs, places = tree_units(tree)
    work = tree.parent / f"{tree.name}-deps"
    shutil.rmtree(work, ignore_errors=True)
    for name, data in inputs.items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_bytes(data)
    tag = next(t for t, d in places.items() if (Path(d) / Path(header).name) == (tree / header).resolve())
    deps = gcc_dependencies(units, incs, work)
    return {u for u in units if f"{tag}/{Path(header).name}" in deps[u]}


def test_the_include_scan_finds_what_gcc_opens(tmp_path):
    files = {
        "a/unit.c": b'/* #include "commented.h" */\n#include "near.h"\n# include <far.h>\n'
                    b'#inc\\\nlude "spliced.h"\n#include "sub/deep.h"\n#include <stdint.h>\n'
                    b'#define S "/* not a comment"\n#include "after_string.h"\n',
        "a/near.h": b'#include "shared.h"\n',            # a/shared.h: the including file's own directory
        "a/shared.h": b"",
        "b/shared.h": b"#error the including file's directory comes first\n",
        "b/far.h": b"",
        "a/far.h": b"#error <> does not look in the including file's directory\n",
        "b/spliced.h": b"",
        "b/sub/deep.h": b'#include "sibling.h"\n#include "../up.h"\n',
        "b/sub/sibling.h": b"",
        "b/up.h": b"",
        "b/after_string.h": b"",
        "b/unused.h": b"",
    }
    for name, data in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(data)
    found, system = bc.include_closure("a/unit.c", files, ["b", "a"])
    assert set(found) == gcc_dependencies(["a/unit.c"], ["b", "a"], tmp_path)["a/unit.c"]
    assert set(found) == {"a/near.h", "a/shared.h", "b/far.h", "b/spliced.h", "b/sub/deep.h",
                          "b/sub/sibling.h", "b/up.h", "b/after_string.h"}
    assert system == ["stdint.h"]
    # includes that cannot be read without the preprocessor: key on every input instead
    for text in (b"#define H \"near.h\"\n#include H\n", b"#include_next <far.h>\n",
                 b"#if __has_include(\"x.h\")\n#endif\n", b"??=include \"near.h\"\n"):
        assert bc.include_closure("u.c", {"u.c": text}, ["b"]) is None, text


def test_an_object_key_covers_what_the_unit_reads_and_no_more():
    files = {"s/u.c": b'#include "h.h"\n', "i/h.h": b"h", "i/other.h": b"o"}
    key = lambda f, flags=("-Ii",): bc.object_key("k", "s/u.c", f, ["i"], list(flags))  # noqa: E731
    assert key({**files, "i/other.h": b"changed"}) == key(files)          # not included: shared
    assert key({**files, "i/h.h": b"changed"}) != key(files)
    assert key(files, ("-Ii", "-DX=1")) != key(files)
    # a forced include or another search directory: the scan does not see it, so every input counts
    for flags in (("-Ii", "-include", "i/other.h"), ("-Ii", "-isystem", "i")):
        assert key({**files, "i/other.h": b"changed"}, flags) != key(files, flags), flags


def test_the_rendered_tree_scan_equals_gcc(tmp_path):
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "fw")
    inputs, units, incs, _ = tree_units(tmp_path / "fw")
    work = tmp_path / "work"
    for name, data in inputs.items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_bytes(data)
    deps = gcc_dependencies(units, incs, work)
    for u in units:
        found, _ = bc.include_closure(u, inputs, incs)
        assert set(found) == deps[u], u


def test_trees_that_differ_in_shaper_table_h_share_the_other_objects(built_a, warm, compiled):
    d, root = warm
    _, lib_a_name, runs_a = built_a
    differ = [p.name for p in (d / "a").rglob("*.[ch]")
              if p.read_bytes() != (d / "b" / p.relative_to(d / "a")).read_bytes()]
    assert differ == ["shaper_table.h"]
    assert len(runs_a) == 1 and len(runs_a[0]) == 12                 # one gcc -c run, every unit
    before = object_units(root)
    assert sorted(before.values()) == runs_a[0]
    lib_b = hostbuild.build_host_library(d / "b")
    expected = units_including(d / "b", "shaper_table.h")
    assert len(compiled) == 1 and set(compiled[0]) == expected        # one run for the misses
    # the table's own unit and the FIR (its convolution is the table): not the bench link, the
    # Modbus slave or the core, which take the tick from shaper_tick.h
    assert expected == {"inc0/shaper_table.c", "inc0/fir_shaper.c"}
    assert sorted(u for k, u in object_units(root).items() if k not in before) == sorted(expected)
    # each library has its own tree's table (the shared objects did not bring a's)
    for lib, times in ((root / "blobs" / lib_a_name, TIMES), (lib_b, OTHER_TIMES)):
        dll = ctypes.CDLL(str(lib))
        ticks = (ctypes.c_uint32 * 3).in_dll(dll, "sg_default_ticks")
        assert list(ticks) == [round(t * 1000) for t in times]


def changed_units(tree: Path, other: Path) -> set:
    """The host units of ``tree`` that are, or include (gcc -MM), a file that differs in ``other``."""
    inputs, units, incs, places = tree_units(tree)
    real = {f"{t}/{p.relative_to(d).as_posix()}": p for t, d in places.items() for p in Path(d).glob("*.[ch]")}
    differ = {n for n, p in real.items()
              if p.read_bytes() != (other / p.relative_to(tree)).read_bytes()}
    work = tree.parent / f"{tree.name}-deps"
    shutil.rmtree(work, ignore_errors=True)
    for name, data in inputs.items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_bytes(data)
    deps = gcc_dependencies(units, incs, work)
    return {u for u in units if u in differ or deps[u] & differ}


def test_another_shaper_at_the_tick_compiles_the_table_another_tick_the_tick_units(warm, tmp_path, compiled):
    d, _ = warm
    # another shaper: another kind, source, count, CRC and provenance, the same 1 ms tick
    five = [0.0, 0.2, 0.45, 0.8, 1.1]
    render_tree(five, [1.0, -1.0, 1.0, -1.0, 1.0], {"kind": "um-ei"}, "psoc5lp", 1000, tmp_path / "other",
                source="other.json")
    assert (tmp_path / "other" / "shaper_tick.h").read_bytes() == (d / "a" / "shaper_tick.h").read_bytes()
    assert "um-ei" in (tmp_path / "other" / "shaper_table.h").read_text()
    hostbuild.build_host_library(tmp_path / "other")
    assert compiled == [["inc0/fir_shaper.c", "inc0/shaper_table.c"]]
    assert changed_units(tmp_path / "other", d / "a") == set(compiled[0])
    # a's table at another tick: shaper_tick.h and modbus_config.h (t3.5 in ticks) change, and
    # every unit that takes the tick recompiles, found by gcc, not by a list here
    render_tree(TIMES, AMPS, {}, "psoc5lp", 500, tmp_path / "fast")
    hostbuild.build_host_library(tmp_path / "fast")
    expected = changed_units(tmp_path / "fast", d / "a")
    assert len(compiled) == 2 and set(compiled[1]) == expected
    assert {"inc0/bench_link.c", "inc0/bench_store.c", "inc0/bench_table.c", "inc0/bench_tick.c",
            "inc0/modbus_slave.c", "inc0/shaper_table.c"} <= expected
    assert "inc0/shaper_core.c" not in expected and "inc1/host_uart.c" not in expected
    ticks = (ctypes.c_uint32 * 3).in_dll(ctypes.CDLL(str(hostbuild.build_host_library(tmp_path / "fast"))),
                                         "sg_default_ticks")
    assert len(compiled) == 2 and list(ticks) == [round(t * 2000) for t in TIMES]   # warm: no compile


def test_a_changed_header_recompiles_exactly_the_units_that_include_it(warm, tmp_path, compiled):
    d, _ = warm
    tree = tmp_path / "fw"
    shutil.copytree(d / "a", tree)
    for n, header in enumerate(["bench_version.h", "host/host_uart.h", "modbus_config.h"]):
        path = tree / header
        path.write_bytes(path.read_bytes() + b"\n#define SG_PROBE_EDIT 1\n")
        hostbuild.build_host_library(tree)
        expected = units_including(tree, header)
        assert expected and len(compiled) == n + 1 and set(compiled[n]) == expected, header
    assert len(units_including(tree, "host/host_uart.h") & units_including(tree, "modbus_config.h")) == 1


def test_a_corrupt_object_is_rebuilt_never_used(warm, compiled):
    d, root = warm
    for key, doc in ((e.stem, json.loads(e.read_text())) for e in (root / "entries").glob("*.json")):
        if doc["kind"] == "host-lib-sg":
            (root / "entries" / f"{key}.json").unlink()               # relink a from its objects
    key = next(k for k, u in object_units(root).items() if u == "inc0/shaper_core.c")
    doc = json.loads((root / "entries" / f"{key}.json").read_text())
    blob = root / "blobs" / (doc["sha256"] + doc["suffix"])
    good = blob.read_bytes()
    data = bytearray(good)
    data[len(data) // 2] ^= 0xFF
    blob.write_bytes(bytes(data))
    lib = hostbuild.build_host_library(d / "a")
    assert compiled == [["inc0/shaper_core.c"]]                      # that object alone, rebuilt
    assert blob.read_bytes() == good
    core = hostbuild.load_core(lib)
    assert core.sg_core_sizeof() == ctypes.sizeof(hostbuild.SgCore)


def test_a_unit_with_a_warning_fails_with_its_path_and_caches_nothing(warm, tmp_path, compiled):
    d, root = warm
    listed = sorted(p.name for p in (root / "entries").iterdir())
    bad = tmp_path / "extra" / "bad.c"
    bad.parent.mkdir()
    bad.write_text("int sg_bad(void);\nint sg_bad(void) { int unused; return 0; }\n")
    with pytest.raises(UserError) as err:
        hostbuild.build_host_library(d / "a", extra_sources=[bad])
    assert compiled == [["src2/bad.c"]]                              # the tree's objects hit
    msg = str(err.value)
    assert msg.startswith("host build failed: ") and "\n" not in msg
    assert f"{bad}:2:" in msg and "unused" in msg and "[-Werror=unused-variable]" in msg
    assert sorted(p.name for p in (root / "entries").iterdir()) == listed


_WORKER = r"""
import sys, time
from pathlib import Path
from shapegen.firmware.build import cache as bc
files = {"u/a.c": b'#include "h.h"\n', "u/b.c": b"b", "u/h.h": b"h"}
def compile_fn(missing):
    out = {}
    for u in missing:                        # slow, in pieces: a reader must never see half
        p = Path(sys.argv[2]) / f"{u.replace('/', '_')}.{time.monotonic_ns()}.o"
        with open(p, "wb") as f:
            for i in range(40):
                f.write(u.encode() * 500)
                f.flush()
                time.sleep(0.001)
        out[u] = p
    return out
for n in range(int(sys.argv[1])):
    files["u/b.c"] = b"b %d" % n               # a: the same object every round, b: a new one
    got = bc.objects("race-obj", files, ["u/a.c", "u/b.c"], ["u"], [], compile_fn)
    assert got == {u: u.encode() * 500 * 40 for u in ("u/a.c", "u/b.c")}, "corrupt"
print("ok")
"""


def test_concurrent_object_builders_do_not_corrupt(tmp_path, root):
    env = {**os.environ, "PYTHONPATH": str(ROOT), bc.ENV_DIR: str(root), bc.ENV_MAX_MB: "1"}
    procs = []
    for i in range(2):
        (tmp_path / f"w{i}").mkdir()
        procs.append(subprocess.Popen([sys.executable, "-c", _WORKER, "6", str(tmp_path / f"w{i}")],
                                      env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert not list((root / "blobs").glob(".tmp-*"))
    for e in (root / "entries").glob("*.json"):
        doc = json.loads(e.read_text())
        assert bc._file_sha256(root / "blobs" / (doc["sha256"] + doc["suffix"])) == doc["sha256"]


_LIB_WORKER = r"""
import sys
from pathlib import Path
from shapegen.firmware.build import host
d = Path(sys.argv[1])
lib = host.compile_shared(sorted(d.glob("*.c")), [d])
import ctypes
assert ctypes.CDLL(str(lib)).sg_probe_sum() == 1 + 2 + 3 + 4 + 5
print(lib)
"""


def test_two_processes_building_one_tree_at_once_get_one_working_library(tmp_path, root):
    # what two pytest-xdist workers do with one fixture's tree, on a tree of six small units
    tree = tmp_path / "tree"
    tree.mkdir()
    (tree / "probe.h").write_text("int sg_probe_sum(void);\n")
    for i in range(5):
        (tree / f"u{i}.c").write_text(f'#include "probe.h"\nint sg_probe_{i}(void);\n'
                                      f"int sg_probe_{i}(void) {{ return {i + 1}; }}\n")
    (tree / "sum.c").write_text('#include "probe.h"\n' + "".join(f"int sg_probe_{i}(void);\n" for i in range(5))
                                + "int sg_probe_sum(void) { return " + " + ".join(f"sg_probe_{i}()" for i in range(5))
                                + "; }\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), bc.ENV_DIR: str(root)}
    for _ in range(2):
        shutil.rmtree(root, ignore_errors=True)
        procs = [subprocess.Popen([sys.executable, "-c", _LIB_WORKER, str(tree)], env=env,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
        outs = [p.communicate(timeout=300) for p in procs]
        assert [p.returncode for p in procs] == [0, 0], outs
        assert outs[0][0] == outs[1][0]
        assert len(object_units(root)) == 6
        for e in (root / "entries").glob("*.json"):
            doc = json.loads(e.read_text())
            assert bc._file_sha256(root / "blobs" / (doc["sha256"] + doc["suffix"])) == doc["sha256"]


# ----------------------------------------------------------------------------- Cortex-M3

def cm3_reference(tree: Path, manifest: dict, work: Path, keep=()) -> tuple[bytes, str]:
    """The image built from scratch in one compiler call: every source in the link order of
    :class:`CortexSources`, the flags of the build (flash bytes, symbol table)."""
    from shapegen.firmware.build import cortexm3
    src = cortexm3.CortexSources(tree, manifest, work)
    d = src._materialise()
    elf = work / "ref.elf"
    subprocess.run([cortexm3.ARM_CC, *cortexm3.TARGET_FLAGS, "-Icm3", "-Itree", *src.sources,
                    *cortexm3.LINK_FLAGS, *(f"-Wl,-u,{k}" for k in keep), "-Tlink.ld", "-o", str(elf),
                    "-lc", "-lgcc"], cwd=d, check=True, capture_output=True)
    flash = work / "ref.bin"
    subprocess.run([cortexm3.ARM_OBJCOPY, "-O", "binary", str(elf), str(flash)], check=True)
    nm = subprocess.run([cortexm3.ARM_NM, str(elf)], capture_output=True, text=True, check=True).stdout
    return flash.read_bytes(), nm


@needs_arm
def test_cortex_m3_trees_share_objects_and_link_the_image_built_from_scratch(tmp_path, root):
    from shapegen.firmware.build import cortexm3
    keep = ("sg_measure_handler", "sg_measure_isr")
    mans = {n: render_tree(t, AMPS, {}, "psoc5lp", 1000, tmp_path / n) for n, t in (("a", TIMES), ("b", OTHER_TIMES))}
    built = {}
    for n in "ab":
        before = object_units(root, "cm3-obj")
        src = cortexm3.CortexSources(tmp_path / n, mans[n], tmp_path / f"w{n}" / "objects")
        img = cortexm3.build_image(tmp_path / n, mans[n], tmp_path / f"w{n}" / "m", keep=keep, sources=src)
        built[n] = (src, img, sorted(u for k, u in object_units(root, "cm3-obj").items() if k not in before))
    src_a, _, new_a = built["a"]
    src_b, img_b, new_b = built["b"]
    assert src_a.compiles == 1 and new_a == sorted(src_a.sources)
    # b compiled, in one run, the units that include shaper_table.h (gcc -MM, with or without
    # the FIR comparison's define: the scan reads both sides of an #if), no other
    work = src_b._materialise()
    deps = [gcc_dependencies(src_b.sources, ["cm3", "tree"], work, d) for d in ((), ("SG_FIR_COMPARISON=1",))]
    expected = sorted(u for u in src_b.sources if any("tree/shaper_table.h" in dep[u] for dep in deps))
    assert src_b.compiles == 1 and new_b == expected
    assert expected == ["tree/fir_shaper.c", "tree/shaper_table.c"]   # not main.c, measure.c, bench_*.c
    flash, nm = cm3_reference(tmp_path / "b", mans["b"], tmp_path / "ref", keep)
    assert img_b.flash == flash
    assert dict(img_b.symbols) == {p[2]: int(p[0], 16) for p in (ln.split() for ln in nm.splitlines())
                                   if len(p) == 3}
    # a unit with a warning fails the build, names the user's file; nothing is stored
    shutil.copytree(tmp_path / "b", tmp_path / "bad")
    path = tmp_path / "bad" / "fir_shaper.c"
    path.write_text(path.read_text() + "\nint sg_bad(void);\nint sg_bad(void) { int unused; return 0; }\n")
    listed = sorted(p.name for p in (root / "entries").iterdir())
    with pytest.raises(cortexm3.BuildError) as err:
        cortexm3.build_image(tmp_path / "bad", mans["b"], tmp_path / "wbad")
    assert str(err.value).startswith("Cortex-M3 build failed: ") and f"{path}:" in str(err.value)
    assert "unused" in str(err.value) and "\n" not in str(err.value)
    assert sorted(p.name for p in (root / "entries").iterdir()) == listed
