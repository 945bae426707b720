"""`shapegen calibrate` round trip and `shapegen check-bands` verdicts on multibody logs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _sway_logs import synthetic_log
from shapegen.settings import config as C
from shapegen.shaping.convolution import convolve
from shapegen.dynamics.crane import CraneParameters
from shapegen.shaping.sensitivity import residual_vibration
from shapegen.shaping.document import shaper_document
from shapegen.shaping.shapers import um_ei
from shapegen.dynamics.swaylog import log_csv

TRUE_R_M = 2.05          # the tested container's centre of mass below the joint
TRUE_DL_M = 0.45         # the real pendulum is this much longer than the drum reading
DRUM_LENGTHS_M = (12.0, 20.0, 28.0)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal")
    rng = np.random.default_rng(314)
    paths = []
    for ell in DRUM_LENGTHS_M:
        t, y, _, _ = synthetic_log(CraneParameters(ell + TRUE_DL_M, TRUE_R_M), rng, 100.0, "phi_deg")
        p = d / f"lift_{ell:g}m.csv"
        p.write_text("# inclinometer on the spreader, drum reading in hoisting_length_m\n"
                     + log_csv(t, y, "phi_deg", ell))
        paths.append(str(p))
    cfg = d / "crane.toml"
    cfg.write_text(C.template_text("crane"))
    return d, paths, cfg


@pytest.mark.process
def test_calibrate_recovers_r_and_the_length_offset_within_its_intervals(logs, cli):
    d, paths, cfg = logs
    out = d / "corrected.toml"
    r = cli("calibrate", *paths, "--config", str(cfg), "--out", str(out), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    par = {p["name"]: p for p in doc["parameters"]}
    dl = par["hoisting_length_offset_m"]
    assert abs(dl["value"] - TRUE_DL_M) <= dl["uncertainty"]
    assert dl["uncertainty"] < 0.1
    for lg in doc["logs"]:
        assert abs(lg["offset_m"] - TRUE_R_M) <= lg["offset_uncertainty_m"] < 0.02
        assert len(lg["modes"]) == 2 and all(abs(m["residual_sigma"]) < 4 for m in lg["modes"])
    # The corrected file: every original line that was not changed is still there, the changed
    # keys keep their comment and say what they were, and it loads.
    before, after = cfg.read_text().splitlines(), out.read_text().splitlines()
    changed = [ln for ln in after if "[calibrated: was" in ln]
    assert len(changed) == 2 and len(after) == len(before)
    assert [a for a in after if "[calibrated" not in a] == \
        [b for b in before if not b.startswith(("hoisting_length_m", "nominal_hoisting_length_m"))]
    assert any(ln.startswith("hoisting_length_m = [10.4") and "# ℓ [min, max]" in ln for ln in changed)
    new = C.load_config(out)
    assert new["envelope.hoisting_length_m"][0] == pytest.approx(10.0 + dl["value"], abs=1e-5)
    assert new["envelope.offset_m"] == [1.295, 3.295]      # R = 2.05 m is inside: unchanged


def test_calibrate_a_payload_key_by_name(logs, cli):
    """Fitting the spreader mass with R known per lift: the log's frequencies pin m_s too."""
    d, paths, cfg = logs
    text = cfg.read_text().replace("spreader_mass_kg = 6000.0", "spreader_mass_kg = 7500.0")
    (d / "heavy.toml").write_text(text)
    r = cli("calibrate", *paths, "--config", str(d / "heavy.toml"),
            "--fit", "offset_m", "hoisting_length_offset_m", "payload.spreader_mass_kg", "--json")
    assert r.returncode == 0, r.stderr
    par = {p["name"]: p for p in json.loads(r.stdout)["parameters"]}
    ms = par["spreader_mass_kg"]
    assert ms["initial"] == 7500.0
    assert abs(ms["value"] - 6000.0) <= ms["uncertainty"]


def test_one_log_for_a_two_parameter_fit_is_refused(logs, cli):
    d, paths, cfg = logs
    r = cli("calibrate", paths[0], "--config", str(cfg))
    assert r.returncode == 2 and r.stdout == ""
    line = r.stderr.strip()
    assert "\n" not in line and f"{paths[0]}: column phi_deg: one log for a 2-parameter fit" in line
    r = cli("calibrate", *paths, "--config", str(cfg), "--fit", "rope_colour")
    assert r.returncode == 2 and "--fit" in r.stderr


def _paper_command(tmp_path):
    t, a = convolve(um_ei(0.1160, 0.0, 0.05), um_ei(0.5070, 0.0, 0.05))
    p = tmp_path / "paper.json"
    p.write_text(json.dumps(shaper_document(t, a, design={"vtol": 0.05})))
    return p, np.asarray(t), np.asarray(a)


@pytest.mark.process
def test_check_bands_pass_and_fail(tmp_path, cli):
    """The paper's command holds V ≤ 5 % at ℓ = 20 m, R = 2.295 m but not at the envelope's
    corner ℓ = 10 m, R = 1.295 m, whose f1 (0.149 Hz) lies above the paper's band."""
    shaper, t, a = _paper_command(tmp_path)
    rng = np.random.default_rng(2718)
    for ell, r in ((20.0, 2.295), (10.0, 1.295)):
        tt, y, _, _ = synthetic_log(CraneParameters(ell, r), rng, 100.0, "theta_deg")
        (tmp_path / f"l{ell:g}.csv").write_text(log_csv(tt, y, "theta_deg", ell))
    ok = cli("check-bands", str(shaper), str(tmp_path / "l20.csv"), "--json")
    assert ok.returncode == 0, ok.stderr
    doc = json.loads(ok.stdout)
    assert doc["vtol"] == 0.05 and doc["logs"][0]["pass"] is True
    for m in doc["logs"][0]["modes"]:
        v_mid = float(residual_vibration(t, a, m["frequency_hz"], max(m["damping_ratio"], 0.0)))
        assert v_mid <= m["worst_v"] + 1e-12 <= 0.05 + 1e-12
    both = cli("check-bands", str(shaper), str(tmp_path / "l20.csv"), str(tmp_path / "l10.csv"), "--json")
    assert both.returncode == 1, both.stderr
    doc = json.loads(both.stdout)
    assert [x["pass"] for x in doc["logs"]] == [True, False]
    bad = doc["logs"][1]
    assert set(bad) >= {"file", "pass", "worst_v", "modes"} and bad["worst_v"] > 0.1
    f1 = bad["modes"][0]
    assert f1["pass"] is False and f1["ci_hz"][0] > 0.1465      # above the paper's band
