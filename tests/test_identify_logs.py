"""`shapegen identify` on logs nobody tuned: multibody free decays through corrupted sensors, a
damped reference signal, the emulator's lab-rig trace, and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from _sway_logs import free_decay_dense, synthetic_log
from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError
from shapegen.dynamics.identify import CI_Z, identify_record
from shapegen.dynamics.linear import crane_frequencies_hz
from shapegen.dynamics.swaylog import log_csv, parse_log

# Several (ℓ, R) across the paper's envelope and beyond its corners.
GEOMETRIES = [(10.0, 1.295), (12.0, 2.8), (15.0, 3.295), (20.0, 2.295), (25.0, 1.295), (30.0, 3.295)]
CORRUPTIONS = 20          # seeded noise/bias/drift/jitter/dropout/late-start draws per simulation
BOTH_MODES = ("phi_deg", "theta_deg", "accel_m_s2")   # sensors that see the ringing mode


@pytest.fixture(scope="module")
def trials():
    """(mode index, identified Mode, reference frequency) over every trial."""
    rng = np.random.default_rng(20261214)
    out = []
    for ell, r in GEOMETRIES:
        p = CraneParameters(ell, r)
        ref = crane_frequencies_hz(p)   # closed-form linear modes: the independent reference
        phi0 = rng.uniform(0.02, 0.06)
        dense = free_decay_dense(p, phi0, -phi0 * rng.uniform(0.5, 1.5), 140.0)
        for k in range(CORRUPTIONS):
            sensor = BOTH_MODES[k % 3] if k % 4 else "sway_m"
            t, y, _, _ = synthetic_log(p, rng, rng.uniform(60.0, 120.0), sensor, dense=dense)
            ok = np.isfinite(y)
            modes = identify_record(t[ok], y[ok], ell).modes
            for i in ((0, 1) if sensor in BOTH_MODES else (0,)):
                near = min(modes, key=lambda m: abs(m.frequency_hz - ref[i]))
                out.append((i, near, ref[i]))
    return out


@pytest.mark.parametrize("mode", [0, 1])
def test_f1_f2_inside_their_intervals_in_95_percent_of_trials(trials, mode):
    rows = [(m, f) for i, m, f in trials if i == mode]
    inside = [m.ci_hz[0] <= f <= m.ci_hz[1] for m, f in rows]
    assert len(rows) >= 90
    assert np.mean(inside) >= 0.95, f"f{mode + 1}: {np.mean(inside):.3f} of {len(rows)}"


@pytest.mark.parametrize("mode", [0, 1])
def test_intervals_are_honest_not_padded(trials, mode):
    """The standardised errors have unit spread: the intervals are as wide as the errors, not a
    blanket that would pass the coverage test whatever the estimator did."""
    z = np.array([(m.frequency_hz - f) / ((m.ci_hz[1] - m.ci_hz[0]) / (2 * CI_Z))
                  for i, m, f in trials if i == mode])
    assert 0.7 <= np.std(z) <= 1.4
    rel = np.array([(m.ci_hz[1] - m.ci_hz[0]) / 2 / f for i, m, f in trials if i == mode])
    assert np.median(rel) < 5e-4      # and the modes are pinned to better than 0.05 %


def test_damping_ratio_and_amplitude_of_a_damped_two_mode_signal():
    """A reference written from the formula: two damped modes, offset, drift, noise, jitter."""
    rng = np.random.default_rng(5)
    t = np.sort(rng.uniform(0.0, 90.0, 1800))
    f = (0.1183, 0.5071)
    zeta = (0.004, 0.012)
    amp = (0.8, 0.15)
    y = 0.3 + 0.002 * t + rng.normal(0, 0.01, t.size)
    for fk, zk, ak, ph in zip(f, zeta, amp, (0.4, 2.0)):
        wn = 2 * math.pi * fk
        y += ak * np.exp(-zk * wn * (t - t[0])) * np.cos(wn * math.sqrt(1 - zk * zk) * (t - t[0]) + ph)
    modes = identify_record(t, y).modes
    assert len(modes) == 2
    for m, fk, zk, ak in zip(modes, f, zeta, amp):
        assert m.ci_hz[0] <= fk <= m.ci_hz[1]
        assert m.damping_ratio == pytest.approx(zk, rel=0.1)
        assert m.amplitude == pytest.approx(ak, rel=0.03)
        assert m.quality == "good"


def test_saturated_samples_are_dropped_not_fitted():
    p = CraneParameters(20.0, 2.295)
    rng = np.random.default_rng(9)
    t, y, _, _ = synthetic_log(p, rng, 100.0, "phi_deg")
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    hi = np.quantile(y, 0.95)
    y_clip = np.minimum(y, hi)        # the inclinometer's range ends there: flat tops
    log = parse_log(log_csv(t, y_clip, "phi_deg", 20.0), "clip.csv")
    assert log.dropped > 5
    ref = crane_frequencies_hz(p)
    modes = identify_record(log.t_s, log.values, 20.0).modes
    for m, f in zip(modes, ref):
        assert m.ci_hz[0] <= f <= m.ci_hz[1]


@pytest.mark.process
def test_cli_identify_json_and_plot(tmp_path, cli):
    p = CraneParameters(25.0, 1.8)
    rng = np.random.default_rng(11)
    t, y, _, _ = synthetic_log(p, rng, 90.0, "theta_deg")
    (tmp_path / "a.csv").write_text(log_csv(t * 1e3, y, "theta_deg", 25.0, time_column="time_ms"))
    r = cli("identify", str(tmp_path / "a.csv"), "--json", "--plot", str(tmp_path / "id.png"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    (log,) = doc["logs"]
    assert log["file"] == str(tmp_path / "a.csv") and log["signal"] == "theta_deg"
    assert log["hoisting_length_m"] == 25.0
    freqs = [m["frequency_hz"] for m in log["modes"]]
    assert freqs == sorted(freqs) and len(freqs) == 2
    for m, f in zip(log["modes"], crane_frequencies_hz(p)):
        assert set(m) >= {"frequency_hz", "damping_ratio", "amplitude", "ci_hz", "quality"}
        assert m["ci_hz"][0] <= f <= m["ci_hz"][1]
    assert (tmp_path / "id.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_emulators_lab_rig_trace_as_a_log(tmp_path, cli):
    """emulate --plant lab --trace writes the rig's response; its free swing after the stop is
    the rig's pendulum, √(g/ℓ)/2π (ℓ = 0.967 m; softening at the ~1° swing is < 0.01 %)."""
    shaper = tmp_path / "step.json"
    shaper.write_text(json.dumps({"format": "shapegen.shaper/1", "impulses": [
        {"time_s": 0.0, "amplitude": 1.0}], "duration_s": 0.0, "unity_magnitude": True,
        "min_interval_s": None}))
    r = cli("emulate", str(shaper), "--target", "psoc5lp", "--plant", "lab", "--hold", "2",
            "--trace", str(tmp_path / "lab.csv"), "--json")
    assert r.returncode == 0, r.stderr
    rows = np.genfromtxt(tmp_path / "lab.csv", delimiter=",", names=True)
    free = rows["time_s"] > 3.0          # the press ends at 2 s; the trolley stops within 0.1 s
    (tmp_path / "free.csv").write_text(log_csv(rows["time_s"][free], rows["sway_m"][free], "sway_m"))
    r = cli("identify", str(tmp_path / "free.csv"), "--length", "0.967", "--json")
    assert r.returncode == 0, r.stderr
    first = json.loads(r.stdout)["logs"][0]["modes"][0]
    assert first["frequency_hz"] == pytest.approx(math.sqrt(9.81 / 0.967) / (2 * math.pi), rel=1e-4)
    assert first["quality"] == "good"


def _two_mode_rows(n=2000, dt=0.05):
    t = np.arange(n) * dt
    return t, 0.01 * np.cos(2 * math.pi * 0.1 * t) + 0.002 * np.cos(2 * math.pi * 0.5 * t)


@pytest.mark.parametrize("name,text,words", [
    ("no_time.csv", "sample,phi_deg\n" + "".join(f"{i},{0.1 * math.sin(i / 5)}\n" for i in range(100)),
     ["no_time.csv", "no time column"]),
    ("backwards.csv", "time_s,phi_deg\n" + "".join(f"{i * 0.1 if i != 50 else 4.0},0.1\n" for i in range(100)),
     ["backwards.csv:52", "time_s", "does not increase"]),
    ("unit.csv", "time_s,sway_furlong\n" + "".join(f"{i * 0.1},0.1\n" for i in range(100)),
     ["unit.csv", "sway_furlong", "unit not understood"]),
    ("text.csv", "time_s,phi_deg\n" + "".join(f"{i * 0.1},{'oops' if i == 7 else 0.1}\n" for i in range(100)),
     ["text.csv:9", "phi_deg", "not a number"]),
])
def test_bad_logs_exit_2_naming_file_and_column(tmp_path, cli, name, text, words):
    (tmp_path / name).write_text(text)
    r = cli("identify", str(tmp_path / name))
    assert r.returncode == 2 and r.stdout == ""
    line = r.stderr.strip()
    assert "\n" not in line and "Traceback" not in line
    for w in words:
        assert w in line


def test_nan_run_and_short_record_exit_2_saying_what_is_needed(tmp_path, cli):
    t, y = _two_mode_rows()
    y[600:900] = np.nan                  # 15 s of a 100 s record
    (tmp_path / "nan.csv").write_text(log_csv(t, y, "sway_m"))
    r = cli("identify", str(tmp_path / "nan.csv"))
    assert r.returncode == 2
    assert "nan.csv" in r.stderr and "sway_m" in r.stderr and "no valid sample for 15" in r.stderr
    t, y = _two_mode_rows(n=500)         # 25 s: 2.5 periods of 0.1 Hz
    (tmp_path / "short.csv").write_text(log_csv(t, y, "sway_m"))
    r = cli("identify", str(tmp_path / "short.csv"))
    assert r.returncode == 2 and "at least 30 s" in r.stderr, r.stderr
    r = cli("identify", str(tmp_path / "short.csv"), "--length", "20")
    assert r.returncode == 2 and "ℓ = 20 m" in r.stderr and "at least 26.9 s" in r.stderr, r.stderr


def test_a_short_nan_run_is_a_dropout(tmp_path):
    t, y = _two_mode_rows()
    y[600:640] = np.nan                  # 2 s: a dropout, handled
    log = parse_log(log_csv(t, y, "sway_m"), "ok.csv")
    assert log.dropped == 40
    modes = identify_record(log.t_s, log.values).modes
    assert [round(m.frequency_hz, 6) for m in modes] == [0.1, 0.5]
