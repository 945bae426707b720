"""The settings schema is the one source: every key once, the docs' tables, the emulator's
parameters and their file are generated from it, and the two profiles are the only place a knob
has two values."""

import sys
from pathlib import Path

import pytest

from shapegen.settings import docs, schema
from shapegen.settings.config import default_config

ROOT = Path(__file__).resolve().parents[1]

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def _block(rel: str) -> str:
    text = (ROOT / rel).read_text(encoding="utf-8")
    a = text.index(docs.BEGIN) + len(docs.BEGIN)
    return text[a:text.index(docs.END, a)].strip("\n")


@pytest.mark.parametrize("rel, fn", docs.TARGETS)
def test_the_docs_tables_are_the_generated_ones(rel, fn):
    assert _block(rel) == getattr(docs, fn)(), \
        f"{rel} is stale: run `python -m shapegen.settings.docs` and commit the result"


def test_the_parameter_file_is_the_generated_one_and_the_emulator_defaults():
    text = (ROOT / docs.PARAMS_FILE).read_text(encoding="utf-8")
    assert text == docs.emulator_params_toml(), "run `python -m shapegen.settings.docs`"
    from emulator.params import default_params

    def same(a, b, path=""):
        assert type(a) is type(b), path        # 0 and 0.0 are different types to the file check
        if isinstance(a, dict):
            assert a.keys() == b.keys(), path
            for k in a:
                same(a[k], b[k], f"{path}.{k}")
        else:
            assert a == b, path
    same(tomllib.loads(text), default_params())


def test_every_key_once_with_help_and_a_known_place():
    for keys in (schema.SCHEMA, schema.EMULATOR_SCHEMA):
        names = [(k.section, k.name) for k in keys]
        assert len(names) == len(set(names))
        for k in keys:
            assert k.help, k.qualified
            if k.kind in ("float", "range", "floats", "bands") and k.name.endswith(("_m", "_s", "_ms", "_us", "_hz")):
                assert k.unit, k.qualified


def test_a_shared_knob_has_its_default_in_one_place():
    shared = [k for k in schema.EMULATOR_SCHEMA if k.same_as]
    assert {k.same_as for k in shared} >= {"disturbances.jitter_us", "disturbances.scan_ms",
                                           "drive.relay_operate_ms", "drive.relay_release_ms"}
    for k in shared:
        cfg_key = schema.setting(k.same_as)
        assert k.kind == cfg_key.kind and k.default == cfg_key.default and k.realistic is None


def test_the_profiles_are_the_only_two_defaults():
    profiled = {k.dotted for k in schema.SCHEMA if k.realistic is not None}
    assert profiled == {"drive.relay_operate_ms", "drive.relay_release_ms", "drive.relay_operate_spread_ms",
                        "drive.relay_release_spread_ms", "disturbances.jitter_us", "disturbances.scan_ms"}
    ideal = {k.dotted: k.value("ideal") for k in schema.SCHEMA if k.realistic is not None}
    # interfaces.md: "With every disturbance at zero (the defaults), the edges fall exactly on the
    # tick grid" — a one-millisecond scan is the zero-disturbance S7-200 (every scan on the tick).
    assert ideal.pop("disturbances.scan_ms") == [1.0, 1.0] and set(ideal.values()) == {0.0}
    cfg = default_config()
    assert cfg["disturbances.jitter_us"] == 50.0 and cfg["disturbances.scan_ms"] == [8.0, 12.0]
    assert cfg["drive.relay_operate_ms"] == 10.0
    with pytest.raises(KeyError):
        schema.setting("disturbances.jitter_us").value("typical")



@pytest.mark.parametrize("rig", sorted(schema.TEMPLATES))
def test_the_init_templates_are_the_generated_ones(rig):
    """The shipped template is the schema rendered (a key added to the schema, a changed default
    or help fails here until the file is regenerated), it sets every key the rig uses, and it
    parses to the rig's values: the built-in configuration for the crane."""
    from shapegen.settings.config import key_lines, parse_config, template_text
    from shapegen.settings.templates import RIGS, render_template
    text = template_text(rig)
    assert text == render_template(rig), "run `python -m shapegen.settings.docs` and commit the result"
    r = RIGS[rig]
    assert {".".join(k) for k in key_lines(text) if len(k) == 2} == {k.dotted for k in schema.SCHEMA} - r.omit
    cfg = parse_config(text, schema.TEMPLATES[rig])
    for k in schema.SCHEMA:
        assert cfg[k.dotted] == r.values.get(k.dotted, k.value(schema.CONFIG_PROFILE)), k.dotted
    if rig == "crane":
        assert cfg.values == default_config().values


def test_a_key_without_a_template_comment_gets_its_help():
    from shapegen.settings.templates import render_template
    lab = render_template("lab").splitlines()
    for k in schema.SCHEMA_BY_SECTION["io_s7200"].values():
        assert any(ln.startswith(f"{k.name} = ") and ln.endswith(f"# {k.help}") for ln in lab), k.name


def test_every_numeric_key_has_its_range_in_the_one_table():
    """One range check: a configuration key, an emulator parameter and an option all meet
    ``RANGES`` (the schema holds no limits of its own)."""
    from shapegen.settings.ranges import RANGES
    for k in (*schema.SCHEMA, *schema.EMULATOR_SCHEMA):
        if k.kind in ("float", "int", "range", "floats", "bands"):
            assert k.name in RANGES, k.qualified
            assert k.bounds, k.qualified


def test_a_config_value_outside_its_range_is_refused_naming_the_key(tmp_path):
    from shapegen.errors import UserError
    from shapegen.settings.config import load_config
    p = tmp_path / "c.toml"
    p.write_text("[controller]\nmodbus_slave_address = 248\n")
    with pytest.raises(UserError) as exc:
        load_config(p)
    assert "c.toml:2: [controller] modbus_slave_address" in str(exc.value)
    assert "outside 1 to 247" in str(exc.value)
