"""The rope models and hoisting through the CLI and the configuration file (interfaces.md:
``simulate --model``, ``sweep --method``, ``[payload]`` rope spacings, ``[maneuver] hoist_profile``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shapegen.dynamics import masoud as M
from shapegen.dynamics.prescribed import RopeLength
from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError


def _hoist_csv(tmp_path, text="time_s,hoisting_length_m\n0,20\n6,12\n"):
    path = tmp_path / "hoist.csv"
    path.write_text(text)
    return path


def test_simulate_with_a_hoist_profile_from_the_cli_and_from_toml_agree_with_the_library(tmp_path, cli):
    hoist = _hoist_csv(tmp_path)
    args = ["simulate", "--offset", "2.0", "--distance", "12", "--speed", "2", "--hold", "6", "--json"]
    p = cli(*args, "--model", "masoud-articulated", "--hoist-profile", str(hoist),
            "--trolley-rope-spacing", "4")
    assert p.returncode == 0, p.stderr
    row = json.loads(p.stdout)["rows"][0]
    assert row["length_m"] == 20.0 and row["hoisting_length_m"] == [12.0, 20.0]
    crane = CraneParameters(20.0, 2.0, trolley_rope_spacing_m=4.0)
    expect = M.maneuver_residuals("masoud-articulated", [crane], None, None, 12.0, 2.0, 6.0,
                                  RopeLength([0.0, 6.0], [20.0, 12.0]))[0]
    assert row["unshaped_pp_m"] == pytest.approx(expect, rel=1e-12)
    # The frequencies the payload passes through: frozen-length f1 at 12 m and 20 m.
    f = M.model_frequencies_hz("masoud-articulated", crane, [12.0, 20.0])
    assert row["f1_hz"] == pytest.approx([f[1, 0], f[0, 0]], rel=1e-9)
    assert row["f2_hz"][0] < row["f2_hz"][1]
    # The same from the configuration file (the profile path relative to the file).
    (tmp_path / "crane.toml").write_text(
        '[payload]\nmodel = "masoud-articulated"\ntrolley_rope_spacing_m = 4.0\n'
        '[maneuver]\nhoist_profile = "hoist.csv"\n')
    q = cli(*args, "--config", str(tmp_path / "crane.toml"))
    assert q.returncode == 0, q.stderr
    assert json.loads(q.stdout)["rows"][0]["unshaped_pp_m"] == row["unshaped_pp_m"]


def test_sweep_with_the_single_body_model_has_no_second_mode(cli):
    # one process: the two records are two batches either way (the split follows the grid), and
    # a pool's interpreters would cost more than the batches
    p = cli("sweep", "--method", "masoud", "--length", "20", "--offset", "1.5,2.5", "--workers", "1", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    f_pend = np.sqrt(9.81 / 20.0) / (2 * np.pi)
    for row in out["rows"]:
        assert row["f2_hz"] is None
        assert row["f1_hz"] == pytest.approx(f_pend, rel=2e-4)   # parallel ropes by default, 2° release
    assert out["bands"]["f2_hz"] is None
    human = cli("sweep", "--method", "masoud", "--length", "20", "--offset", "1.5")
    assert human.returncode == 0, human.stderr
    assert "—" in human.stdout and "f1 band" in human.stdout and "f2 band" not in human.stdout


@pytest.mark.parametrize("args, option", [
    (["--model", "rigid"], "--model"),
    (["--hoist-profile", "HOIST"], "--hoist-profile"),                         # multibody cannot hoist
    (["--model", "masoud", "--hoist-profile", "BAD"], "--hoist-profile"),
    (["--model", "masoud", "--hoist-profile", "MISSING"], "--hoist-profile"),
    (["--model", "masoud", "--length", "1", "--trolley-rope-spacing", "9"], "--length"),
])
def test_bad_model_and_hoist_input_exit_2_naming_the_option(tmp_path, cli, args, option):
    good = _hoist_csv(tmp_path)
    bad = _hoist_csv(tmp_path, "time_s,hoisting_length_m\n0,20\n0,12\n")
    bad = bad.rename(tmp_path / "bad.csv")
    good = _hoist_csv(tmp_path)
    subst = {"HOIST": str(good), "BAD": str(bad), "MISSING": str(tmp_path / "none.csv")}
    args = [subst.get(a, a) for a in args]
    if "--length" not in args:
        args += ["--length", "20"]
    p = cli("simulate", "--offset", "2", "--hold", "2", *args)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and option in lines[0] and "Traceback" not in p.stderr


def test_config_hoist_profile_that_does_not_exist_names_the_key(tmp_path, cli):
    (tmp_path / "crane.toml").write_text('[maneuver]\nhoist_profile = "nope.csv"\n')
    p = cli("simulate", "--config", str(tmp_path / "crane.toml"), "--hold", "1")
    assert p.returncode == 2
    assert "hoist_profile" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_hoist_profile_parser_rules():
    prof = M.parse_hoist_profile("time_s,hoisting_length_m,note\n2,30,a\n10,15,b\n", "X")
    L, Ld, _ = prof.evaluate(np.array([0.0, 2.0, 6.0, 20.0]), prof.piece(np.array([0.0, 2.0, 6.0, 20.0])))
    assert list(L) == [30.0, 30.0, 22.5, 15.0] and list(Ld) == [0.0, -15 / 8, -15 / 8, 0.0]
    for text in ("time_s\n0\n", "time_s,hoisting_length_m\n", "time_s,hoisting_length_m\n0,x\n",
                 "time_s,hoisting_length_m\n-1,3\n", "time_s,hoisting_length_m\n0,0\n"):
        with pytest.raises(UserError, match="X"):
            M.parse_hoist_profile(text, "X")


def test_constant_speed_shorthand_is_the_two_row_profile(tmp_path, cli):
    args = ["simulate", "--model", "masoud", "--offset", "2.0", "--distance", "12", "--hold", "4", "--json"]
    csv_path = _hoist_csv(tmp_path, "time_s,hoisting_length_m\n0,20\n6,12\n")
    a = cli(*args, "--hoist-profile", str(csv_path))
    b = cli(*args, "--hoist-profile", "20:12")
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    assert json.loads(a.stdout)["rows"] == json.loads(b.stdout)["rows"]


def test_emulate_takes_the_rope_model_and_the_hoist_profile_from_the_config(tmp_path, cli):
    from shapegen.shaping.convolution import convolve
    from shapegen.shaping.shapers import um_zv
    t, a = convolve(um_zv(0.116), um_zv(0.507))
    shaper = tmp_path / "cmd.csv"
    shaper.write_text("amplitude,time_s\n" + "".join(f"{x:.0f},{y:.6f}\n" for x, y in zip(a, t)))
    _hoist_csv(tmp_path, "time_s,hoisting_length_m\n0,30\n8,15\n")
    base = ["emulate", str(shaper), "--plant", "crane", "--json"]
    plain = cli(*base)
    (tmp_path / "crane.toml").write_text('[payload]\nmodel = "masoud-articulated"\n'
                                         '[maneuver]\nhoist_profile = "hoist.csv"\n')
    hoisting = cli(*base, "--config", str(tmp_path / "crane.toml"))
    same = cli(*base, "--model", "masoud-articulated")       # parallel ropes, no hoisting
    for p in (plain, hoisting, same):
        assert p.returncode == 0, p.stderr
    r_plain, r_hoist, r_same = (json.loads(p.stdout)["ideal_residual_pp_m"] for p in (plain, hoisting, same))
    assert r_same == pytest.approx(r_plain, rel=1e-2)         # w = d: the double pendulum
    assert abs(r_hoist / r_plain - 1) > 0.1                    # the config's hoisting took effect
