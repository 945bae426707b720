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


@pytest.fixture
def compiled(monkeypatch):
    """The units each host compiler run compiled (one list per run that compiled any)."""
    runs: list = []
    real = hostbuild.run_host_cc

    def counting(args, cwd=None):
        if "-c" in args:
            runs.append(sorted(a for a in args if a.endswith(".c")))
        return real(args, cwd)
    monkeypatch.setattr(hostbuild, "run_host_cc", counting)
    return runs


def object_units(root: Path, kind: str = "host-obj") -> dict:
    """key -> unit of every object entry in the cache."""
    out = {}
    for e in (root / "entries").glob("*.json"):
        doc = json.loads(e.read_text())
        if doc.get("kind") == kind:
            out[e.stem] = doc["unit"]
    return out


def gcc_dependencies(unit: Path, includes, cwd: Path, defines=()) -> set:
    """The headers gcc's preprocessor opens for ``unit`` outside the system directories
    (``gcc -MM``), relative to ``cwd``: the reference the static scan must cover."""
    out = subprocess.run(["gcc", "-std=c99", "-MM", *(f"-D{d}" for d in defines),
                          *(f"-I{i}" for i in includes), str(unit)],
                         cwd=cwd, capture_output=True, text=True, check=True).stdout
    words = out.replace("\\\n", " ").split(":", 1)[1].split()
    return {os.path.normpath(w) for w in words} - {os.path.normpath(str(unit))}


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
    return {u for u in units if f"{tag}/{Path(header).name}" in gcc_dependencies(Path(u), incs, work)}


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
    assert set(found) == gcc_dependencies(Path("a/unit.c"), ["b", "a"], tmp_path)
    assert set(found) == {"a/near.h", "a/shared.h", "b/far.h", "b/spliced.h", "b/sub/deep.h",
                          "b/sub/sibling.h", "b/up.h", "b/after_string.h"}
    assert system == ["stdint.h"]
    # includes that cannot be read without the preprocessor: key on every input instead
    for text in (b"#define H \"near.h\"\n#include H\n", b"#include_next <far.h>\n",
                 b"#if __has_include(\"x.h\")\n#endif\n", b"??=include \"near.h\"\n"):
        assert bc.include_closure("u.c", {"u.c": text}, ["b"]) is None, text


def test_the_rendered_tree_scan_equals_gcc(tmp_path):
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "fw")
    inputs, units, incs, _ = tree_units(tmp_path / "fw")
    work = tmp_path / "work"
    for name, data in inputs.items():
        (work / name).parent.mkdir(parents=True, exist_ok=True)
        (work / name).write_bytes(data)
    for u in units:
        found, _ = bc.include_closure(u, inputs, incs)
        assert set(found) == gcc_dependencies(Path(u), incs, work), u


def test_trees_that_differ_in_shaper_table_h_share_the_other_objects(tmp_path, root, compiled):
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "a")
    render_tree(OTHER_TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "b")
    differ = [p.name for p in (tmp_path / "a").rglob("*.[ch]")
              if p.read_bytes() != (tmp_path / "b" / p.relative_to(tmp_path / "a")).read_bytes()]
    assert differ == ["shaper_table.h"]
    lib_a = hostbuild.build_host_library(tmp_path / "a")
    assert len(compiled) == 1 and len(compiled[0]) == 12             # one gcc -c run, every unit
    before = object_units(root)
    lib_b = hostbuild.build_host_library(tmp_path / "b")
    expected = units_including(tmp_path / "b", "shaper_table.h")
    assert len(compiled) == 2 and set(compiled[1]) == expected        # one run for the misses
    assert len(expected) < 12 and "inc0/shaper_core.c" not in expected
    assert sorted(u for k, u in object_units(root).items() if k not in before) == sorted(expected)
    # each library has its own tree's table (the shared objects did not bring a's)
    for lib, times in ((lib_a, TIMES), (lib_b, OTHER_TIMES)):
        dll = ctypes.CDLL(str(lib))
        ticks = (ctypes.c_uint32 * 3).in_dll(dll, "sg_default_ticks")
        assert list(ticks) == [round(t * 1000) for t in times]
    # a library linked from shared objects is the library compiled from scratch
    scratch = tmp_path / "scratch"
    hostbuild.build_host_library(tmp_path / "b", out_dir=scratch)
    assert (scratch / "blobs" / lib_b.name).read_bytes() == lib_b.read_bytes()


@pytest.mark.parametrize("header", ["bench_version.h", "host/host_uart.h", "fir_shaper.h", "modbus_config.h"])
def test_a_changed_header_recompiles_exactly_the_units_that_include_it(tmp_path, root, compiled, header):
    tree = tmp_path / "fw"
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tree)
    hostbuild.build_host_library(tree)
    path = tree / header
    path.write_bytes(path.read_bytes() + b"\n#define SG_PROBE_EDIT 1\n")
    hostbuild.build_host_library(tree)
    expected = units_including(tree, header)
    assert expected and len(compiled) == 2 and set(compiled[1]) == expected


def test_a_corrupt_object_is_rebuilt_never_used(tmp_path, root, compiled):
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "a")
    render_tree(OTHER_TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "b")
    hostbuild.build_host_library(tmp_path / "a")
    key = next(k for k, u in object_units(root).items() if u == "inc0/shaper_core.c")
    doc = json.loads((root / "entries" / f"{key}.json").read_text())
    blob = root / "blobs" / (doc["sha256"] + doc["suffix"])
    good = blob.read_bytes()
    data = bytearray(good)
    data[len(data) // 2] ^= 0xFF
    blob.write_bytes(bytes(data))
    lib = hostbuild.build_host_library(tmp_path / "b")               # shares shaper_core.o with a
    assert "inc0/shaper_core.c" in compiled[1]
    assert blob.read_bytes() == good                                  # rebuilt, the same object
    core = hostbuild.load_core(lib)
    assert core.sg_core_sizeof() == ctypes.sizeof(hostbuild.SgCore)


def test_a_unit_with_a_warning_fails_with_its_path_and_caches_nothing(tmp_path, root):
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "fw")
    hostbuild.build_host_library(tmp_path / "fw")                   # every tree object cached
    listed = sorted(p.name for p in (root / "entries").iterdir())
    bad = tmp_path / "extra" / "bad.c"
    bad.parent.mkdir()
    bad.write_text("int sg_bad(void);\nint sg_bad(void) { int unused; return 0; }\n")
    with pytest.raises(UserError) as err:
        hostbuild.build_host_library(tmp_path / "fw", extra_sources=[bad])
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
from shapegen.firmware.build import host
lib = host.build_host_library(sys.argv[1])
assert host.load_core(lib).sg_core_sizeof() > 0
print(lib)
"""


def test_two_processes_building_one_tree_at_once_get_one_working_library(tmp_path, root):
    render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "fw")
    env = {**os.environ, "PYTHONPATH": str(ROOT), bc.ENV_DIR: str(root)}
    procs = [subprocess.Popen([sys.executable, "-c", _LIB_WORKER, str(tmp_path / "fw")], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    assert outs[0][0] == outs[1][0]
    assert len(object_units(root)) == 12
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
    expected = sorted(u for u in src_b.sources
                      if any("tree/shaper_table.h" in gcc_dependencies(Path(u), ["cm3", "tree"], work, d)
                             for d in ((), ("SG_FIR_COMPARISON=1",))))
    assert src_b.compiles == 1 and new_b == expected and "tree/shaper_core.c" not in expected
    flash, nm = cm3_reference(tmp_path / "b", mans["b"], tmp_path / "ref", keep)
    assert img_b.flash == flash
    assert dict(img_b.symbols) == {p[2]: int(p[0], 16) for p in (ln.split() for ln in nm.splitlines())
                                   if len(p) == 3}


@needs_arm
def test_a_cortex_m3_compiler_error_names_the_users_file(tmp_path, root):
    from shapegen.firmware.build import cortexm3
    man = render_tree(TIMES, AMPS, {}, "psoc5lp", 1000, tmp_path / "fw")
    path = tmp_path / "fw" / "fir_shaper.c"
    path.write_text(path.read_text() + "\nint sg_bad(void);\nint sg_bad(void) { int unused; return 0; }\n")
    with pytest.raises(cortexm3.BuildError) as err:
        cortexm3.build_image(tmp_path / "fw", man, tmp_path / "w")
    assert str(err.value).startswith("Cortex-M3 build failed: ") and f"{path}:" in str(err.value)
    assert "unused" in str(err.value) and not object_units(root, "cm3-obj")
