"""Shared test fixtures: the vendored reference tables of the paper, and a CLI runner."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


# The paper's tables, vendored with their provenance (tests/data/reference/PROVENANCE.md), so the
# suite runs from a clone of the repository alone.
REFERENCE = ROOT / "tests" / "data" / "reference"


@pytest.fixture(scope="session")
def reference_dir() -> Path:
    return REFERENCE


@pytest.fixture(scope="session")
def table4(reference_dir):
    """The paper's Table 4 convolved command: (times_s, amplitudes)."""
    data = np.loadtxt(reference_dir / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    return data[:, 1], data[:, 0]


def session_dir(base_temp: Path, name: str) -> Path:
    """A directory every xdist worker of this test session sees: next to the workers' base
    temp dirs (``base_temp``: a worker's, or the session's without xdist)."""
    root = base_temp.parent if base_temp.name.startswith("popen-gw") else base_temp
    d = root / name
    d.mkdir(exist_ok=True)
    return d


@contextlib.contextmanager
def session_lock(path: Path):
    """An exclusive flock on ``path`` (created): one worker at a time computes what the
    others then read."""
    import fcntl
    with open(path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def shared_across_workers(tmp_path_factory, key: str, compute):
    """``compute()`` once per test session, even across xdist workers: the first worker to ask
    stores the result as JSON next to the session's base temp dir (under an flock, so the
    others wait for it instead of computing it again) and every later ask reads it. Only a
    value JSON gives back exactly is shared (a tuple, a NaN or an array is computed per worker);
    the designs shared this way are deterministic, so which worker computed one cannot matter."""
    import hashlib
    import json
    shared = session_dir(tmp_path_factory.getbasetemp(), "shared-fixtures")
    path = shared / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.json"
    with session_lock(path.with_suffix(".lock")):
        if path.exists():
            return json.loads(path.read_text())
        value = compute()
        text = _json_exact_text(value)
        if text is not None:
            tmp = path.with_suffix(".tmp")
            tmp.write_text(text)
            tmp.replace(path)
        return value


def demo_schedule_designs(base_temp: Path):
    """Held while the session designs what the demo's schedule shares (the demo schedule of
    :func:`demo_hoist_schedule`, the quick demo's step 3c): their fallback and two-segment split
    are the same designs through the result store, so one waits for the other to store them
    instead of searching them at the same time in another worker."""
    return session_lock(session_dir(base_temp, "shared-fixtures") / "demo-schedule-designs.lock")


def _json_exact_text(value) -> str | None:
    """``value`` as JSON if JSON gives it back exactly, else None."""
    import json
    try:
        text = json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return None
    return text if json.loads(text) == value else None


@pytest.fixture(scope="session")
def hoist_schedule(tmp_path_factory):
    """``hoist_schedule(segments)``: the default crane's hoist-length schedule over ℓ 10–30 m,
    R 1.295–3.295 m at 5 % and ≥ 0.2 s, designed once per session for each segment count (a
    copy each call: a test may change its own); through the result store (``cache=True``, the
    same bits), so the counts share their fallback's design."""
    import copy

    from shapegen.dynamics.crane import CraneParameters
    from shapegen.shaping.schedule import design_schedule
    designed = {}

    def schedule(segments: int = 3) -> dict:
        if segments not in designed:
            designed[segments] = shared_across_workers(
                tmp_path_factory, f"hoist_schedule:{segments}",
                lambda: design_schedule(CraneParameters(), (10, 30), (1.295, 3.295), 0.05, 0.2, segments=segments,
                                        cache=True))
        return copy.deepcopy(designed[segments])
    return schedule


#: The demo's hoist schedule (``shapegen demo``, step 3c): the default crane over ℓ 10–30 m,
#: R 1.295–3.295 m at 5 % and ≥ 0.2 s, 2 % band margin, widened for an 8 s maneuver, on the
#: 1 ms tick, auto over ≤ 4 segments.
DEMO_SCHEDULE = dict(envelope=((10.0, 30.0), (1.295, 3.295)), vtol=0.05, min_interval_s=0.2,
                     max_segments=4, band_margin_pct=2.0, maneuver_time_s=8.0, tick_s=1e-3)


@pytest.fixture(scope="session")
def demo_hoist_schedule(tmp_path_factory):
    """``demo_hoist_schedule(segments="auto", **kw)``: the demo's schedule (:data:`DEMO_SCHEDULE`),
    designed once per session for each set of arguments (a copy each call). Its segment designs
    go through the result store as the demo's do (``cache=True``: the same bits), so the quick
    demos and ``design --schedule hoist --tick-us 1000`` of the session look up the fallback
    and the two-segment split instead of searching them again, or this finds theirs."""
    import copy

    from shapegen.dynamics.crane import CraneParameters
    from shapegen.shaping.schedule import design_schedule
    designed = {}
    d = DEMO_SCHEDULE

    def schedule(segments="auto", **kw) -> dict:
        key = (segments, tuple(sorted(kw.items())))
        if key not in designed:
            def design():
                with demo_schedule_designs(tmp_path_factory.getbasetemp()):
                    return design_schedule(CraneParameters(), *d["envelope"], d["vtol"], d["min_interval_s"],
                                           segments=segments, max_segments=d["max_segments"],
                                           band_margin_pct=d["band_margin_pct"],
                                           maneuver_time_s=d["maneuver_time_s"], tick_s=d["tick_s"],
                                           cache=True, **kw)
            designed[key] = shared_across_workers(tmp_path_factory, f"demo_hoist_schedule:{key!r}", design)
        return copy.deepcopy(designed[key])
    return schedule


@pytest.fixture(scope="session")
def demo_schedule_pair(demo_hoist_schedule):
    """The demo schedule's two PSoC controllers (:func:`emulator.schedule_study.render_pair`:
    the scheduled tree and the fixed fallback-only tree), rendered and built once per session.
    A test that feeds the hoist input leaves it as it found it or sets it before each run."""
    from emulator.schedule_study import render_pair
    with render_pair(demo_hoist_schedule(), 1000) as pair:
        yield pair


@pytest.fixture(autouse=True)
def _no_process_outlives_its_test():
    """Every process a test (or its function-scoped fixtures) started through
    :func:`proc_support.spawn` is stopped, with its process group, when the test ends, however
    it ends (a module-scoped fixture's server is started before this mark and stops in its own
    finaliser)."""
    import proc_support
    first = proc_support.mark()
    yield
    proc_support.stop_started_since(first)


def pytest_sessionfinish(session):
    import proc_support
    proc_support.stop_all()


#: pytest-timeout's per-test limit (pyproject) and the longest a test's own subprocess may run:
#: a subprocess must time out (and be killed by subprocess.run) before pytest kills the test,
#: or it outlives the test run.
PER_TEST_TIMEOUT_S = 600
SUBPROCESS_TIMEOUT_S = 300


def run_cli(*args: str, cwd=None, timeout=SUBPROCESS_TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run ``python -m shapegen ARGS`` in a real interpreter and capture its output: for tests
    about the process itself (exit status of the interpreter, signals, import-time environment,
    a hang cut by the timeout). The tree under test is first on the path whatever ``cwd`` is
    (``-m`` alone would find an installed shapegen from another directory)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    return subprocess.run([sys.executable, "-m", "shapegen", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout, env=env)


def run_cli_inprocess(*args: str, cwd=None, timeout=SUBPROCESS_TIMEOUT_S) -> subprocess.CompletedProcess:
    """``shapegen ARGS`` through :func:`shapegen.cli.main` in this process, with what
    :func:`run_cli` would return (tests/inprocess_cli.py: fd-level capture, exit codes, state
    restored after the run)."""
    from inprocess_cli import run
    return run(*args, cwd=cwd, timeout=timeout)


@pytest.fixture
def cli(request):
    """The CLI runner for tests of what a command does: in-process (about 1 s CPU less per
    command than an interpreter loading numpy, scipy and matplotlib). A test about the process
    itself is marked ``@pytest.mark.process`` (or calls :func:`run_cli`) and gets real
    interpreters; so does every test under ``SHAPEGEN_TEST_CLI=subprocess``, to check that both
    runners give the same results."""
    if request.node.get_closest_marker("process") or os.environ.get("SHAPEGEN_TEST_CLI") == "subprocess":
        return run_cli
    return run_cli_inprocess
