"""The one Setup builder (emulator/setup.py): the parameter file fills what a caller leaves open,
and what a caller resolves wins — for the CLI's options and the demo's configuration alike."""

from pathlib import Path

import pytest

from emulator import params as P
from emulator.setup import EmulationSettings, build_setup, config_settings, setup_from_config
from shapegen.settings.config import default_config, parse_config


def test_unset_settings_take_the_parameter_file(tmp_path: Path):
    f = tmp_path / "p.toml"
    f.write_text("[relay.run]\noperate_ms = 7.0\noperate_spread_ms = 0.3\n[s7]\nscan_ms = [2.0, 4.0]\n"
                 "[timer]\njitter_us = 25.0\n[residual]\nwindow_s = 12.0\n")
    prm = P.load_params(f)
    setup = build_setup(prm, EmulationSettings(hold_s=3.0), 5e-4)
    assert setup.relay_run.operate_s == pytest.approx(7e-3)
    assert setup.relay_run.operate_spread_s == pytest.approx(3e-4)
    assert setup.relay_dir.operate_s == 0.0          # the direction relay keeps its own default
    assert setup.scan_ms == (2.0, 4.0)
    assert setup.timer.jitter_s == pytest.approx(25e-6) and setup.timer.period_s == 5e-4
    assert setup.window_s == 12.0 and setup.min_interval_s is None


def test_resolved_settings_win_over_the_file():
    prm = P.load_params(None)
    s = EmulationSettings(hold_s=2.0, relay_operate_ms=4.0, relay_release_spread_ms=2.0, jitter_us=10.0,
                          scan_ms=(8.0, 12.0), min_interval_ms=80.0, speed_m_s=1.5, window_s=5.0,
                          plant="lab", lab={"pendulum_length_m": 2.0})
    setup = build_setup(prm, s, 1e-3)
    assert setup.relay_run.operate_s == setup.relay_dir.operate_s == pytest.approx(4e-3)
    assert setup.relay_run.release_spread_s == pytest.approx(2e-3)
    assert setup.timer.jitter_s == pytest.approx(1e-5)
    assert setup.scan_ms == (8.0, 12.0) and setup.min_interval_s == pytest.approx(0.08)
    assert setup.drive.speed_m_s == 1.5 and setup.window_s == 5.0
    assert setup.lab.pendulum_length_m == 2.0
    assert setup.lab.supply_v == P.lab_rig(prm).supply_v


def test_the_demo_setup_is_the_configured_machine():
    cfg = parse_config("[rig]\nkind = \"lab\"\n[drive]\nrelay_operate_ms = 12.0\n", "c.toml")
    setup = setup_from_config(cfg, 1e-3, "scan")
    assert setup.s7_strategy == "scan" and setup.plant == "lab"
    assert setup.relay_run.operate_s == pytest.approx(12e-3)
    assert setup.lab.pendulum_length_m == pytest.approx(cfg["envelope.nominal_hoisting_length_m"]
                                                        + cfg["envelope.nominal_offset_m"])
    assert setup.hold_s == pytest.approx(cfg.press_hold_s)
    assert config_settings(default_config()).s7_strategy == default_config()["controller.s7_timing"]


def test_the_virtual_bench_evaluates_on_the_same_models():
    from emulator.setup import bench_models
    from emulator.virtual_bench.serve import default_plant_models
    prm = P.load_params(None)
    m = default_plant_models()
    assert m["plant"] == "lab" and m["rig"] == P.lab_rig(prm)
    assert m["run"] == P.relay_model(prm, "run") and m["dir"] == P.relay_model(prm, "direction")
    assert m["window_s"] == prm["residual"]["window_s"]
    s = EmulationSettings(hold_s=2.0, plant="crane", speed_m_s=1.0, relay_operate_ms=3.0)
    setup = build_setup(prm, s, 1e-3)
    b = bench_models(prm, s)
    assert (b["run"], b["dir"], b["drive"], b["crane"], b["window_s"], b["max_step_s"]) == \
        (setup.relay_run, setup.relay_dir, setup.drive, setup.crane, setup.window_s, setup.max_step_s)
