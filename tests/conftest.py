"""Shared test fixtures: the vendored reference tables of the paper, and a CLI runner."""

from __future__ import annotations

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


@pytest.fixture(scope="session")
def hoist_schedule():
    """``hoist_schedule(segments)``: the default crane's hoist-length schedule over ℓ 10–30 m,
    R 1.295–3.295 m at 5 % and ≥ 0.2 s, designed once per session for each segment count (a
    copy each call: a test may change its own)."""
    import copy

    from shapegen.dynamics.crane import CraneParameters
    from shapegen.shaping.schedule import design_schedule
    designed = {}

    def schedule(segments: int = 3) -> dict:
        if segments not in designed:
            designed[segments] = design_schedule(CraneParameters(), (10, 30), (1.295, 3.295), 0.05, 0.2,
                                                 segments=segments)
        return copy.deepcopy(designed[segments])
    return schedule


#: pytest-timeout's per-test limit (pyproject) and the longest a test's own subprocess may run:
#: a subprocess must time out (and be killed by subprocess.run) before pytest kills the test,
#: or it outlives the test run.
PER_TEST_TIMEOUT_S = 600
SUBPROCESS_TIMEOUT_S = 300


def run_cli(*args: str, cwd=None, timeout=SUBPROCESS_TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run ``python -m shapegen ARGS`` and capture its output."""
    return subprocess.run([sys.executable, "-m", "shapegen", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


@pytest.fixture
def cli():
    return run_cli
