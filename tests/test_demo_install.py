"""`pip install .` (not editable) in a fresh venv gives a working `shapegen init` + `demo --quick`,
and the config round trip holds: init's template → demo --config reproduces the default results."""

from __future__ import annotations

import json
import os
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


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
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
    import shutil
    junk = shutil.ignore_patterns(".git", "*.egg-info", "__pycache__", ".pytest_cache", ".hypothesis",
                                  ".benchmarks", "*.so", "*.o")

    def ignore(directory, names):
        # build/, dist/ and output folders only at the top: shapegen/firmware/build is a package
        top = {"build", "dist", "demo-out", "out"} if Path(directory) == REPO else set()
        return set(junk(directory, names)) | (top & set(names))
    shutil.copytree(REPO, src, ignore=ignore)
    # A plain `pip install .` (isolated build); without an index to fetch the build backend
    # from, build with the setuptools already installed instead.
    base = [str(py), "-m", "pip", "install", "-q", "--no-deps"]
    proc = subprocess.run(base + [str(src)], capture_output=True, text=True, timeout=200)
    if proc.returncode != 0:
        first = proc.stderr[-1500:]
        # pyproject's SPDX license string needs setuptools >= 77; the system one may be older.
        subprocess.run([str(py), "-m", "pip", "install", "-q", "setuptools>=77"], capture_output=True,
                       timeout=120)
        proc = subprocess.run(base + ["--no-build-isolation", str(src)], capture_output=True, text=True,
                              timeout=150)
        assert proc.returncode == 0, first + "\n--- then without build isolation:\n" + proc.stderr[-1500:]
    shutil.rmtree(src)  # the installed package must not depend on the source tree
    return env_dir


# Its setup (the venv's subprocesses ≤ 60 + 30 + 120 + 200 + 120 + 150 = 680 s, the shared
# quick demo ≤ 500 s) and its own subprocesses (≤ 60 + 60 + 500 s) add up to 1800 s, below
# this limit, so no subprocess outlives the test.
@pytest.mark.timeout(1850)
def test_installed_package_runs_init_and_the_demo_from_its_template(venv, tmp_path, quick_demo):
    out0, default_results, _ = quick_demo
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    work = tmp_path / "user"
    work.mkdir()
    bin_dir = venv / "bin"
    where = subprocess.run([str(bin_dir / "python"), "-c",
                            "import shapegen, shapegen.firmware_templates as t; print(shapegen.__file__); "
                            "print(t.__file__)"], capture_output=True, text=True, cwd=work, env=env, timeout=60)
    assert where.returncode == 0, where.stderr
    for line in where.stdout.split():
        assert str(venv) in line, f"not imported from the venv: {line}"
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
