"""`pip install .` (not editable) in a fresh venv gives a working `shapegen init` + `demo --quick`,
and the config round trip holds: init's template → demo --config reproduces the default results."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from _demo_shared import quick_demo  # noqa: F401  (the shared session fixture)

REPO = Path(__file__).resolve().parents[1]

# Values that legitimately differ between two runs: wall-clock times and where the config came from.
VOLATILE = ("timing_s", "config_file")


def _comparable(results: dict) -> dict:
    return {k: v for k, v in results.items() if k not in VOLATILE}


def _same(a, b, path: str = "") -> list[str]:
    """Where two results differ: exactly for everything but floats, which may differ in the
    last bits between processes (BLAS summation order), nothing more (rel 1e-9)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in _same(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} vs {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{path}/{i}")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if a == pytest.approx(b, rel=1e-9, abs=1e-15) else [f"{path}: {a!r} vs {b!r}"]
    return [] if (type(a) is type(b) and a == b) else [f"{path}: {a!r} vs {b!r}"]


#: Where each source folder's files land in the installed package (pyproject's package-dir).
SOURCE_ROOTS = {"shapegen": "shapegen", "emulator": "emulator", "firmware_templates": "shapegen/firmware_templates"}
_JUNK = ("__pycache__", "*.pyc", "*.so", "*.o", "*.egg-info")


def _package_files(src: Path) -> set[str]:
    """Every file of the packages in the checkout ``src``, as its path in site-packages."""
    import fnmatch
    files = set()
    for folder, installed in SOURCE_ROOTS.items():
        for path in (src / folder).rglob("*"):
            rel = path.relative_to(src / folder)
            if path.is_file() and not any(fnmatch.fnmatch(part, pat) for part in rel.parts for pat in _JUNK):
                files.add(f"{installed}/{rel.as_posix()}")
    return files


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    """(the venv, the package files of the checkout it was installed from)."""
    root = tmp_path_factory.mktemp("venv")
    env_dir = root / "env"
    # Without ensurepip's own copy of pip (5 s of CPU): the system site packages the venv sees
    # hold pip, and `python -m pip` run by the venv's interpreter installs into the venv.
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(env_dir)],
                   check=True, timeout=60)
    py = env_dir / "bin" / "python"
    pip = subprocess.run([str(py), "-m", "pip", "--version"], capture_output=True, text=True, timeout=30)
    if pip.returncode != 0:     # an interpreter without pip of its own: the venv needs its copy
        subprocess.run([str(py), "-m", "ensurepip", "-q"], check=True, timeout=120)
    # A copy of the checkout, so the install cannot see (or leave) anything in the working tree.
    src = root / "src"
    junk = shutil.ignore_patterns(".git", *_JUNK, ".pytest_cache", ".hypothesis", ".benchmarks")

    def ignore(directory, names):
        # build/, dist/ and output folders only at the top: shapegen/firmware/build is a package
        top = {"build", "dist", "demo-out", "out"} if Path(directory) == REPO else set()
        return set(junk(directory, names)) | (top & set(names))
    shutil.copytree(REPO, src, ignore=ignore)
    expected = _package_files(src)
    # A plain `pip install .` (isolated build); without an index to fetch the build backend
    # from, build with the setuptools already installed instead. --no-compile: the demo
    # compiles the modules it imports; byte-compiling all of them first is a second pass.
    base = [str(py), "-m", "pip", "install", "-q", "--no-deps", "--no-compile"]
    proc = subprocess.run(base + [str(src)], capture_output=True, text=True, timeout=200)
    if proc.returncode != 0:
        first = proc.stderr[-1500:]
        # pyproject's SPDX license string needs setuptools >= 77; the system one may be older.
        subprocess.run([str(py), "-m", "pip", "install", "-q", "setuptools>=77"], capture_output=True,
                       timeout=120)
        proc = subprocess.run(base + ["--no-build-isolation", str(src)], capture_output=True, text=True,
                              timeout=150)
        assert proc.returncode == 0, first + "\n--- then without build isolation:\n" + proc.stderr[-1500:]
    # setuptools warns of a folder it ships without being told to (a templates folder missing
    # from pyproject's packages): a later setuptools leaves such a folder out of the wheel
    assert "absent from the `packages` configuration" not in proc.stderr, proc.stderr[-3000:]
    shutil.rmtree(src)  # the installed package must not depend on the source tree
    return env_dir, expected


def test_the_wheel_holds_every_template_and_data_file(venv):
    env_dir, expected = venv
    record = next(env_dir.glob("lib/python*/site-packages/shapegen-*.dist-info/RECORD"))
    installed = {line.split(",")[0] for line in record.read_text().splitlines()}
    assert any(f.startswith("shapegen/firmware_templates/psoc5lp/schedule/") for f in expected)
    assert any(f.startswith("shapegen/firmware_templates/s7-200/") for f in expected)
    assert expected - installed == set()


# The installed package renders both targets byte for byte as the checkout does: its templates
# are found where pip put them (the source tree is gone).
_RENDER_BOTH = """
import json, sys
from pathlib import Path
import shapegen, shapegen.firmware_templates
from shapegen.firmware.render import render_tree
print(shapegen.__file__, shapegen.firmware_templates.__file__)
out = Path(sys.argv[1])
out.mkdir()
for target in ("psoc5lp", "s7-200"):
    render_tree([0.0, 0.3, 0.5], [1.0, -1.0, 1.0], {}, target, 1000, out / target)
print(json.dumps({str(p.relative_to(out)): p.read_text() for p in sorted(out.rglob("*")) if p.is_file()}))
"""


def test_the_installed_package_renders_both_targets_as_the_checkout_does(venv, tmp_path):
    from shapegen.firmware.render import render_tree
    env_dir, _ = venv
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([str(env_dir / "bin" / "python"), "-c", _RENDER_BOTH, str(tmp_path / "installed")],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    where, rendered = proc.stdout.split("\n", 1)
    for module_file in where.split():
        assert module_file.startswith(str(env_dir)), f"not imported from the venv: {module_file}"
    installed = json.loads(rendered)
    ref = tmp_path / "checkout"
    ref.mkdir()
    for target in ("psoc5lp", "s7-200"):
        render_tree([0.0, 0.3, 0.5], [1.0, -1.0, 1.0], {}, target, 1000, ref / target)
    expected = {str(p.relative_to(ref)): p.read_text() for p in sorted(ref.rglob("*")) if p.is_file()}
    assert any(name.startswith("s7-200/") for name in expected) and any(name.endswith(".c") for name in expected)
    assert installed == expected


# Its setup (the venv's subprocesses ≤ 60 + 30 + 120 + 200 + 120 + 150 = 680 s, the shared
# quick demo ≤ 500 s) and its own subprocesses (≤ 60 + 500 s) add up to 1740 s, below
# this limit, so no subprocess outlives the test.
@pytest.mark.timeout(1850)
def test_installed_package_runs_init_and_the_demo_from_its_template(venv, tmp_path, quick_demo):
    out0, default_results, _ = quick_demo
    venv, _ = venv
    # The installed copy's stores and builds are keyed by content only (no install path, no
    # config file name), so it must find everything the checkout's demo stored. It runs on a
    # copy of that cache (hard links where possible): what it adds is its own, not another
    # worker's, and a key that depended on where the package lives shows up as a new entry.
    from shapegen import cachedir
    shared_cache = cachedir.default_root()
    cache = tmp_path / "cache"

    def link_or_copy(src, dst):
        try:
            os.link(src, dst)
        except OSError:             # another file system
            shutil.copy2(src, dst)
    shutil.copytree(shared_cache, cache, copy_function=link_or_copy,
                    ignore=shutil.ignore_patterns("work", ".tmp-*"))
    os.chmod(cache, 0o700)
    stored = {d: _listing(cache / d) for d in ("results", "entries")}
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env[cachedir.ENV_DIR] = str(cache)
    work = tmp_path / "user"
    work.mkdir()
    bin_dir = venv / "bin"       # the venv's own interpreter and modules: see the render test
    assert subprocess.run([str(bin_dir / "shapegen"), "init", "crane.toml"], cwd=work, env=env,
                          capture_output=True, text=True, timeout=60).returncode == 0
    proc = subprocess.run([str(bin_dir / "shapegen"), "demo", "--quick", "--json", "--config", "crane.toml",
                           "--out", "out"], cwd=work, env=env, capture_output=True, text=True, timeout=500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(proc.stdout)
    assert (work / "out" / "report.html").is_file()
    assert results["config_file"] == "crane.toml"
    # the round trip: the template is the default, so every computed number is the same
    assert _same(_comparable(results), _comparable(default_results)) == []
    # nothing recomputed: no result stored, nothing built (the warm demo only integrates step 3)
    added = {d: sorted(_listing(cache / d) - names) for d, names in stored.items()}
    if not cachedir.results_enabled():
        del added["results"]
    assert all(not names for names in added.values()), (added, proc.stderr[-3000:])


def _listing(directory: Path) -> set[str]:
    return {p.name for p in directory.glob("*.json")} if directory.is_dir() else set()


def test_broken_config_stops_the_demo_before_any_output(tmp_path):
    cfg = tmp_path / "crane.toml"
    from shapegen.settings.config import template_text
    text = template_text("crane").replace("vtol = 0.05", "vtol = -0.05")
    cfg.write_text(text)
    line = next(i for i, l in enumerate(text.splitlines(), 1) if l.startswith("vtol"))
    proc = subprocess.run([sys.executable, "-m", "shapegen", "demo", "--quick", "--config", str(cfg),
                           "--out", str(tmp_path / "out")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert f"crane.toml:{line}: [shaper] vtol" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
