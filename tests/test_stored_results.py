"""Stored results (shapegen.cachedir): band designs (design_band_command(cache=True)) and the
multibody identification (multibody_sweep(cache=True)). A hit is the computed result bit for
bit, a changed input or code is a miss, a corrupt entry is recomputed, never used."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from shapegen import cachedir
from shapegen.errors import UserError
from shapegen.shaping import banddesign
from shapegen.shaping.banddesign import design_band_command

CASE = ([(0.4, 0.6)], 0.05, 0.1)


@pytest.fixture
def store(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv(cachedir.ENV_DIR, str(root))
    monkeypatch.delenv(cachedir.ENV_RESULTS, raising=False)
    return root


@pytest.fixture(scope="module")
def computed():
    """CASE designed without the store, on the 1 ms grid and off it (deterministic: once)."""
    return {"grid": design_band_command(*CASE, tick_s=1e-3), "plain": design_band_command(*CASE)}


@pytest.fixture(scope="module")
def stored_plain(tmp_path_factory):
    """(the store entry of CASE off the grid, as its name and text; the design it returned)."""
    root = tmp_path_factory.mktemp("stored") / "cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(cachedir.ENV_DIR, str(root))
        mp.delenv(cachedir.ENV_RESULTS, raising=False)
        good = design_band_command(*CASE, cache=True)
    (entry,) = _entries(root)
    return entry.name, entry.read_text(), good


def _float_hex(obj):
    if isinstance(obj, dict):
        return {k: _float_hex(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_float_hex(v) for v in obj]
    return obj.hex() if isinstance(obj, float) else obj


def _exact(result):
    t, a, rep = result
    rep = {k: v for k, v in cachedir.plain(rep).items() if k != "design_time_s"}
    return np.asarray(t).tobytes(), np.asarray(a).tobytes(), _float_hex(rep)


def _entries(root):
    return sorted((root / "results").glob("*.json"))


def test_a_hit_is_the_computed_design_bit_for_bit_and_skips_the_search(store, monkeypatch, computed):
    computed = computed["grid"]                                         # no cache
    first = design_band_command(*CASE, tick_s=1e-3, cache=True)         # miss: computed, stored
    assert len(_entries(store)) == 1
    assert _exact(first) == _exact(computed)

    def no_search(*_a, **_k):
        raise AssertionError("searched although the design was stored")
    monkeypatch.setattr(banddesign, "_design_band_command", no_search)
    second = design_band_command(*CASE, tick_s=1e-3, cache=True)        # hit
    assert _exact(second) == _exact(computed)
    assert second[0].dtype == computed[0].dtype and second[1].dtype == computed[1].dtype
    # bad input is refused on the cached path too, before any lookup
    with pytest.raises(UserError, match="min_interval_s"):
        design_band_command(CASE[0], 0.05, -1.0, cache=True)


def test_another_input_or_other_code_is_a_miss(store, monkeypatch):
    design_band_command(*CASE, cache=True)
    design_band_command(CASE[0], 0.06, 0.1, cache=True)                  # another tolerance
    design_band_command(*CASE, tick_s=1e-3, cache=True)                  # on a grid
    assert len(_entries(store)) == 3
    key = cachedir.result_key("band-design", {"vtol": 0.05}, "code A")
    assert key != cachedir.result_key("band-design", {"vtol": 0.05}, "code B")
    assert key != cachedir.result_key("band-design", {"vtol": float.fromhex("0x1.999999999999bp-5")}, "code A")
    # the key follows the source of the design modules
    assert cachedir.code_hash(*banddesign.DESIGN_CODE) != cachedir.code_hash("shapegen.shaping.banddesign")


def test_stored_says_whether_the_cached_design_would_be_a_lookup(store, monkeypatch):
    """The demo forks a design process only when band_command_stored says no."""
    assert not banddesign.band_command_stored(*CASE, tick_s=1e-3)
    design_band_command(*CASE, tick_s=1e-3, cache=True)
    assert banddesign.band_command_stored(*CASE, tick_s=1e-3)
    assert not banddesign.band_command_stored(*CASE)                    # off the grid: another key
    assert not banddesign.band_command_stored(CASE[0], 0.05, -1.0)      # refused input: never stored
    monkeypatch.setenv(cachedir.ENV_RESULTS, "0")
    assert not banddesign.band_command_stored(*CASE, tick_s=1e-3)       # store off: a computation


@pytest.mark.parametrize("damage", ["truncate", "payload", "garbage"])
def test_a_corrupt_entry_is_recomputed_never_used(store, monkeypatch, damage, stored_plain, computed):
    name, text, good = stored_plain                 # what design_band_command(*CASE, cache=True) stored
    assert _exact(good) == _exact(computed["plain"])
    entry = store / "results" / name
    for d in (store, entry.parent):
        d.mkdir(mode=0o700)                         # private, as the store makes them
    entry.write_text(text)
    assert _exact(design_band_command(*CASE, cache=True)) == _exact(good)   # the entry is in use
    (entry,) = _entries(store)
    if damage == "truncate":
        entry.write_text(text[: len(text) // 2])
    elif damage == "payload":      # a well-formed entry whose payload no longer matches its hash
        doc = json.loads(text)
        doc["payload"] = doc["payload"].replace('"impulses": 5', '"impulses": 7')
        assert doc["payload"] != json.loads(text)["payload"]
        entry.write_text(json.dumps(doc))
    else:
        entry.write_bytes(os.urandom(64))
    calls = []
    real = banddesign._design_band_command
    monkeypatch.setattr(banddesign, "_design_band_command", lambda *a: calls.append(1) or real(*a))
    again = design_band_command(*CASE, cache=True)
    assert calls == [1]
    assert _exact(again) == _exact(good)
    assert json.loads(entry.read_text())["sha256"]                      # replaced by a good entry


def test_the_store_can_be_switched_off(store, monkeypatch):
    monkeypatch.setenv(cachedir.ENV_RESULTS, "0")
    design_band_command(*CASE, cache=True)
    assert not _entries(store)


def test_the_store_is_bounded(store, monkeypatch):
    monkeypatch.setattr(cachedir, "MAX_RESULTS", 3)
    for i in range(6):
        cachedir.store_result(f"{i:064x}", {"i": i})
        os.utime(store / "results" / f"{i:064x}.json", (1e9 + i, 1e9 + i))
    cachedir.store_result(f"{6:064x}", {"i": 6})
    assert [p.stem[-1] for p in _entries(store)] == ["4", "5", "6"]     # the least recently used go
    assert cachedir.load_result(f"{6:064x}") == {"i": 6}


def test_a_stored_multibody_sweep_is_the_computed_one(store, monkeypatch):
    from shapegen.dynamics import envelope
    from shapegen.dynamics.crane import CraneParameters
    base = CraneParameters()
    computed = envelope.multibody_sweep(base, [12.0, 24.0], [2.0], progress=False, workers=1)
    first = envelope.multibody_sweep(base, [12.0, 24.0], [2.0], progress=False, workers=1, cache=True)

    def no_run(*_a, **_k):
        raise AssertionError("integrated although the sweep was stored")
    monkeypatch.setattr(envelope, "run_parallel", no_run)
    second = envelope.multibody_sweep(base, [12.0, 24.0], [2.0], progress=False, workers=1, cache=True)
    for got in (first, second):
        for name in ("f1_hz", "f2_hz"):
            assert np.asarray(getattr(got, name)).tobytes() == np.asarray(getattr(computed, name)).tobytes()
    with pytest.raises(AssertionError, match="integrated"):          # another grid: computed
        envelope.multibody_sweep(base, [12.0, 25.0], [2.0], progress=False, workers=1, cache=True)
