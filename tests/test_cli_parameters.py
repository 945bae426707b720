"""Library errors name parameters; the CLI names options or configuration lines, in one place
(shapegen.cli.parameters.describe over shapegen.settings.climap.PARAM_OPTIONS)."""

import subprocess
import sys
from pathlib import Path

import pytest

from shapegen.cli.parameters import describe
from shapegen.errors import UserError
from shapegen.shaping import shapers

ROOT = Path(__file__).resolve().parents[1]
SHAPER = ROOT / "tests" / "data" / "reference" / "um_ei_high_0.5070hz.csv"


def test_a_library_error_names_its_parameter_and_the_cli_its_option():
    with pytest.raises(UserError) as err:
        shapers.check_vtol(1.5)
    assert err.value.param == "vtol" and str(err.value).startswith("vtol: ")
    assert describe(err.value).startswith("--vtol: the tolerable vibration")
    assert describe(err.value, config_where={"--vtol": "crane.toml:47: [shaper] vtol"}) \
        .startswith("crane.toml:47: [shaper] vtol: the tolerable vibration")


def test_several_parameters_and_command_specific_names():
    e = UserError("damping/vtol: no exact design", param=("damping", "vtol"))
    assert describe(e) == "--damping/--vtol: no exact design"
    e = UserError("modbus_address: a Modbus slave address is 1..247, got 0", param="modbus_address")
    assert describe(e, "render").startswith("--modbus-address: ")
    assert describe(e, "hmi").startswith("--address: ")
    # a label the CLI does not know (a file, a configuration key) is shown as it is
    e = UserError("[controller] tick_us: bad", param="[controller] tick_us")
    assert describe(e) == "[controller] tick_us: bad"


def _render(*argv, cwd):
    return subprocess.run([sys.executable, "-m", "shapegen", "render", str(SHAPER), *argv],
                          cwd=cwd, capture_output=True, text=True)


def test_a_configured_value_the_library_refuses_is_named_by_its_line(tmp_path):
    cfg = tmp_path / "rig.toml"
    cfg.write_text('[controller]\ntarget = "psoc5lp"\ntick_us = 1\n[shaper]\nmin_interval_s = 0.0\n')
    p = _render("--config", str(cfg), "--out", str(tmp_path / "o"), cwd=ROOT)
    assert p.returncode == 2 and not (tmp_path / "o").exists()
    assert p.stderr == (f"shapegen render: error: {cfg}:3: [controller] tick_us: 1 us is below two "
                        f"counts of the 1000000 Hz timer clock\n")
    # typed on the command line, the same value is named by its option
    p = _render("--target", "psoc5lp", "--tick-us", "1", "--out", str(tmp_path / "o"), cwd=ROOT)
    assert p.returncode == 2
    assert p.stderr == "shapegen render: error: --tick-us: 1 us is below two counts of the 1000000 Hz timer clock\n"
