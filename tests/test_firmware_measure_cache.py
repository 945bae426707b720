"""A stored Cortex-M3 measurement (the build cache's ``cm3-measurement`` entries) is the
measurement itself: same keys, types, dtypes and values as executing the image; a tree whose
sources change is measured afresh."""

from __future__ import annotations

import numpy as np
import pytest

from shapegen import cachedir
from shapegen.firmware.build import cortexm3 as c
from shapegen.firmware.render import load_manifest, render_tree

pytestmark = pytest.mark.skipif(not c.have_toolchain(), reason="arm-none-eabi-gcc not installed")


def _same(x, y, path=""):
    assert type(x) is type(y), path
    if isinstance(x, dict):
        assert list(x) == list(y), path
        for k in x:
            _same(x[k], y[k], f"{path}/{k}")
    elif isinstance(x, np.ndarray):
        assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y), path
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y), path
        for i, (p, q) in enumerate(zip(x, y)):
            _same(p, q, f"{path}/{i}")
    elif isinstance(x, float):
        assert x.hex() == y.hex(), path
    else:
        assert x == y, path


def test_a_stored_measurement_is_the_measurement_and_an_edit_is_measured_afresh(tmp_path, monkeypatch,
                                                                               table4):
    monkeypatch.setenv(cachedir.ENV_DIR, str(tmp_path / "cache"))
    times, amps = table4
    tree = tmp_path / "fw"
    render_tree(np.asarray(times), np.asarray(amps), {}, "psoc5lp", 10000, tree)   # 10 ms: small
    man = load_manifest(tree, "DIR")
    monkeypatch.setenv(cachedir.ENV_RESULTS, "0")
    executed = c.measure(tree, man)
    monkeypatch.setenv(cachedir.ENV_RESULTS, "1")
    first = c.measure(tree, man)                                   # executed, stored
    runs = []
    real = c._measure
    monkeypatch.setattr(c, "_measure", lambda *a: runs.append(1) or real(*a))
    stored = c.measure(tree, man)                                  # read back
    assert runs == []
    _same(executed, first)
    _same(executed, stored)
    assert stored["commit"]["commit_isr"].keys() == {25, 127}      # int keys survive the store
    core = tree / "shaper_core.c"
    core.write_text(core.read_text() + "\n/* edited */\n")
    c.measure(tree, man)
    assert runs == [1]                                             # other sources: measured
