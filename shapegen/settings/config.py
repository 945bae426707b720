"""Crane and lab-rig configuration files (TOML): loading and validation with line numbers.

A configuration describes one machine — a quay crane or a lab rig — once, and every subcommand
reads it with ``--config FILE``; options given on the command line override it. The built-in
default is the paper's Panamax crane (interfaces.md, "The default crane"): the schema's keys in
the ``realistic`` profile (:mod:`shapegen.settings.schema`), exactly what ``shapegen init`` writes
(``shapegen/data/crane.toml``; a test keeps the two identical).

Units are part of the key names (``hoisting_length_m``, ``tick_us``, ``scan_ms``), so a value in
the wrong unit is an unknown key, never a silently misread number. Every error names the file,
the line and the key: ``crane.toml:14: [payload] container_mass_kg: must be a positive ...``.
tomllib reports no key positions, so :func:`key_lines` finds them by scanning the text.

The schema and the ranges live in :mod:`~shapegen.settings.schema` and
:mod:`~shapegen.settings.ranges`, the key → option data in :mod:`~shapegen.settings.climap`;
their names are re-exported here for the callers that know this module.
"""

from __future__ import annotations

import difflib
import math
import re
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from shapegen.dynamics.crane import R_ROUNDING_TOLERANCE_M  # the same geometry tolerance as CraneParameters
from shapegen.errors import UserError, lead
from shapegen.fileio import MAX_NESTING, nesting_depth, parse_toml, read_user_text
from shapegen.settings.ranges import CHOICES, RANGES, WORK_BUDGETS, check_range  # noqa: F401 (re-exported)
from shapegen.settings.schema import (  # noqa: F401 (re-exported)
    CONFIG_PROFILE, DEFAULT_BAND_MARGIN_PCT, EMULATOR_SCHEMA, IO_SIGNALS, PAPER_BANDS_HZ,
    PAPER_DESIGN_FREQUENCIES_HZ, PROFILES, PSOC_PIN_ROLES, RIG_KINDS, S7_IO_ROLES, S7_TIMINGS, SCHEMA,
    SCHEMA_BY_SECTION, SHAPER_KINDS, TARGETS, TEMPLATES, Key)
from shapegen.settings.climap import CLI_MAP, CliMap  # noqa: F401 (re-exported)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


# --------------------------------------------------------------------------------------------
# Locating keys in the text (tomllib gives values, not positions)
# --------------------------------------------------------------------------------------------

_TABLE_RE = re.compile(r"^\s*\[\s*([A-Za-z0-9_\-\.\" ]+?)\s*\]\s*(#.*)?$")
_KEY_RE = re.compile(r"^\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\")(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"))*)\s*=")


def _strip_strings(s: str) -> str:
    """Remove quoted strings and the comment, so bracket counting sees only structure."""
    s = re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', '""', s)
    return s.split("#", 1)[0]


def key_lines(text: str) -> dict[tuple[str, ...], int]:
    """Map every key path (``("payload", "container_mass_kg")``) and table to its 1-based line.

    Tables map as ``("payload",)``. Continuation lines of multi-line arrays are skipped.
    """
    out: dict[tuple[str, ...], int] = {}
    table: tuple[str, ...] = ()
    depth = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        if depth > 0:  # inside a multi-line array value
            bare = _strip_strings(line)
            depth += bare.count("[") - bare.count("]")
            continue
        m = _TABLE_RE.match(line)
        if m and not line.lstrip().startswith("[["):
            table = tuple(p.strip().strip('"') for p in m.group(1).split("."))
            out.setdefault(table, lineno)
            continue
        m = _KEY_RE.match(line)
        if m:
            path = table + tuple(p.strip().strip('"') for p in m.group(1).split("."))
            out.setdefault(path, lineno)
            bare = _strip_strings(line[m.end():])
            depth = max(0, bare.count("[") - bare.count("]"))
    return out


# --------------------------------------------------------------------------------------------
# The loaded configuration
# --------------------------------------------------------------------------------------------

@dataclass
class Config:
    """A validated configuration: every schema key has a value (file or Panamax default).

    ``values[(section, name)]`` holds the value; ``lines`` the line each key came from (absent for
    defaults); ``path`` the file (None for the built-in default).
    """

    values: dict[tuple[str, str], Any]
    path: Path | None = None
    lines: dict[tuple[str, ...], int] = field(default_factory=dict)

    def __getitem__(self, key: str) -> Any:
        section, name = key.split(".", 1)
        return self.values[(section, name)]

    def where(self, section: str, name: str) -> str:
        """``file:line: [section] name`` for messages (``[section] name`` for defaults)."""
        k = SCHEMA_BY_SECTION[section][name]
        if self.path is None:
            return f"built-in default {k.qualified}"
        line = self.lines.get((section, name))
        return f"{self.path}:{line}: {k.qualified}" if line else f"{self.path}: {k.qualified} (default)"

    # Derived quantities used by the commands and the demo --------------------------------
    @property
    def lengths_m(self) -> np.ndarray:
        lo, hi = self["envelope.hoisting_length_m"]
        return np.linspace(lo, hi, self["envelope.hoisting_length_points"])

    @property
    def offsets_m(self) -> np.ndarray:
        lo, hi = self["envelope.offset_m"]
        return np.linspace(lo, hi, self["envelope.offset_points"])

    @property
    def press_hold_s(self) -> float:
        """How long the joystick is held for the test maneuver: distance / speed (8 s on the crane)."""
        return self["maneuver.distance_m"] / self["maneuver.trolley_speed_m_s"]

    def crane(self, hoisting_length_m: float | None = None, offset_m: float | None = None):
        """The :class:`~shapegen.dynamics.crane.CraneParameters` at one geometry (nominal by default)."""
        from shapegen.dynamics.crane import CraneParameters
        return CraneParameters(
            hoisting_length_m=self["envelope.nominal_hoisting_length_m"] if hoisting_length_m is None
            else hoisting_length_m,
            offset_m=self["envelope.nominal_offset_m"] if offset_m is None else offset_m,
            container_mass_kg=self["payload.container_mass_kg"],
            spreader_mass_kg=self["payload.spreader_mass_kg"],
            container_height_m=self["payload.container_height_m"],
            container_width_m=self["payload.container_width_m"],
            g=self["payload.g_m_s2"],
            spreader_rope_spacing_m=self["payload.spreader_rope_spacing_m"],
            trolley_rope_spacing_m=self["payload.trolley_rope_spacing_m"])

    def resolve_path(self, text: str) -> Path:
        """A path written in the file, relative to the file's own directory."""
        p = Path(text)
        return p if p.is_absolute() or self.path is None else self.path.parent / p

    def s7_io_map(self) -> dict[str, str]:
        """The S7-200 I/O map keyed by the listing's signal names."""
        return {S7_IO_ROLES[s]: self[f"io_s7200.{s}"] for s in IO_SIGNALS}

    def as_dict(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for (section, name), v in self.values.items():
            out.setdefault(section, {})[name] = v
        return out


def _fmt_value(v: Any) -> str:
    return repr(v) if not isinstance(v, str) else f'"{v}"'


def _check_number(key: Key, v: Any, where: str, integer: bool = False) -> float | int:
    unit_hint = ""
    m = re.search(r"_(m|s|ms|us|hz|kg|pct|m_s|m_s2)$", key.name)
    if m:
        unit_hint = f" (the unit, {m.group(1).replace('_', '/')}, is in the key's name)"
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        want = "an integer" if integer else "a number"
        raise UserError(f"{where}: expected {want}{unit_hint}, got {_fmt_value(v)}", param=lead(where))
    if integer and not isinstance(v, int):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        else:
            raise UserError(f"{where}: expected an integer, got {v!r}", param=lead(where))
    if not math.isfinite(v):
        raise UserError(f"{where}: must be finite, got {v!r}", param=lead(where))
    # The one range check, for the options and the emulator's parameters too (every numeric key
    # has its physical range there: tests/test_settings_schema.py).
    check_range(key.name, v, where)
    return int(v) if integer else float(v)


_ADDRESS_RE = re.compile(r"^(I|Q|M|V|SM)[0-9]+\.[0-7]$")
_IDENT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _coerce(key: Key, v: Any, where: str) -> Any:
    """Type- and range-check one value; returns it in canonical Python form."""
    if key.kind == "float":
        return _check_number(key, v, where)
    if key.kind == "int":
        return _check_number(key, v, where, integer=True)
    if key.kind in ("str", "address", "ident"):
        if not isinstance(v, str):
            raise UserError(f"{where}: expected a string, got {_fmt_value(v)}", param=lead(where))
        if key.choices and v not in key.choices:
            raise UserError(f"{where}: must be one of {', '.join(key.choices)}; got {v!r}", param=lead(where))
        if key.kind == "address" and not _ADDRESS_RE.match(v):
            raise UserError(f"{where}: {v!r} is not an S7-200 bit address (e.g. I0.0, Q0.1, M1.7)", param=lead(where))
        if key.kind == "ident" and not _IDENT_RE.match(v):
            raise UserError(f"{where}: {v!r} is not a C identifier (a PSoC Creator instance name)", param=lead(where))
        return v
    if key.kind == "segments":
        if v == "auto":
            return v
        if isinstance(v, str):
            raise UserError(f'{where}: expected a whole number of segments or "auto", got {v!r}', param=lead(where))
        return _check_number(key, v, where, integer=True)
    if key.kind == "range":
        if not isinstance(v, list) or len(v) != 2:
            raise UserError(f"{where}: expected [min, max], got {_fmt_value(v)}", param=lead(where))
        lo, hi = (_check_number(key, x, where) for x in v)
        if not lo <= hi:
            raise UserError(f"{where}: min {lo:g} is above max {hi:g}", param=lead(where))
        return [lo, hi]
    if key.kind == "floats":
        if not isinstance(v, list) or not v:
            raise UserError(f"{where}: expected a non-empty list of numbers, got {_fmt_value(v)}", param=lead(where))
        return [_check_number(key, x, where) for x in v]
    if key.kind == "bands":
        if not isinstance(v, list):
            raise UserError(f"{where}: expected a list of [lo, hi] bands, got {_fmt_value(v)}", param=lead(where))
        out = []
        for b in v:
            if not isinstance(b, list) or len(b) != 2:
                raise UserError(f"{where}: each band must be [lo, hi], got {_fmt_value(b)}", param=lead(where))
            lo, hi = (_check_number(key, x, where) for x in b)
            if not lo < hi:
                raise UserError(f"{where}: band [{lo:g}, {hi:g}] is empty or inverted", param=lead(where))
            out.append([lo, hi])
        return out
    raise AssertionError(key.kind)  # pragma: no cover - schema bug


def _defaults() -> dict[tuple[str, str], Any]:
    """Every key at its built-in value (the :data:`CONFIG_PROFILE` profile)."""
    return {(k.section, k.name): k.value(CONFIG_PROFILE) for k in SCHEMA}


def default_config() -> Config:
    """The built-in default: the paper's Panamax crane."""
    return Config(_defaults())


def parse_config(text: str, path: str | Path) -> Config:
    """Parse and validate configuration text; ``path`` names the file in every error."""
    path = Path(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"config {path}: not valid TOML: {exc}", param="config") from None
    except (RecursionError, ValueError):
        data = parse_toml(text, f"config {path}")  # says what is wrong in one line
    if nesting_depth(data) > MAX_NESTING:
        raise UserError(f"config {path}: nested deeper than {MAX_NESTING} levels", param="config")
    lines = key_lines(text)

    def at(*keypath: str) -> str:
        line = lines.get(tuple(keypath))
        return f"{path}:{line}" if line else f"{path}"

    values = _defaults()
    for section, table in data.items():
        if section not in SCHEMA_BY_SECTION:
            hint = difflib.get_close_matches(section, SCHEMA_BY_SECTION, n=1)
            raise UserError(f"{at(section)}: unknown section [{section}]"
                            + (f"; did you mean [{hint[0]}]?" if hint else
                               f"; known: {', '.join(SCHEMA_BY_SECTION)}"))
        if not isinstance(table, dict):
            raise UserError(f"{at(section)}: {section} must be a table [{section}], not a value")
        known = SCHEMA_BY_SECTION[section]
        for name, v in table.items():
            if name not in known:
                hint = difflib.get_close_matches(name, known, n=1, cutoff=0.5)
                raise UserError(f"{at(section, name)}: [{section}] {name}: unknown key"
                                + (f"; did you mean {hint[0]}?" if hint else "")
                                + " (units are part of the names, e.g. _m, _s, _ms, _hz)")
            values[(section, name)] = _coerce(known[name], v, f"{at(section, name)}: [{section}] {name}")
    cfg = Config(values, path, lines)
    _check_consistency(cfg)
    return cfg


def _check_consistency(cfg: Config) -> None:
    """Relations between keys (each error names the key that breaks it)."""
    half_a = 0.5 * cfg["payload.container_height_m"]
    # The paper's R min (1.295 m) is a/2 with a rounded to 2.59 m (§2.4) while Table 1 has
    # a = 2.591 m: accept R down to 1 mm below a/2 (zero gap, within rounding).
    if cfg["envelope.offset_m"][0] < half_a - R_ROUNDING_TOLERANCE_M:
        raise UserError(f"{cfg.where('envelope', 'offset_m')}: R min {cfg['envelope.offset_m'][0]:g} m "
                        f"is below half the container height ({half_a:g} m): the container's top "
                        f"would be above the spreader joint")
    if cfg["envelope.nominal_offset_m"] < half_a - R_ROUNDING_TOLERANCE_M:
        raise UserError(f"{cfg.where('envelope', 'nominal_offset_m')}: R = "
                        f"{cfg['envelope.nominal_offset_m']:g} m is below half the container height "
                        f"({half_a:g} m)")
    hoist = cfg["maneuver.hoist_profile"]
    if hoist and not cfg.resolve_path(hoist).is_file():
        raise UserError(f"{cfg.where('maneuver', 'hoist_profile')}: file {cfg.resolve_path(hoist)} not found")
    params = cfg["drive.emulator_params_file"]
    if params and not cfg.resolve_path(params).is_file():
        raise UserError(f"{cfg.where('drive', 'emulator_params_file')}: file {cfg.resolve_path(params)} not found")
    tick_s = cfg["controller.tick_us"] * 1e-6
    if cfg["shaper.min_interval_s"] and cfg["shaper.min_interval_s"] < tick_s:
        raise UserError(f"{cfg.where('shaper', 'min_interval_s')}: {cfg['shaper.min_interval_s']:g} s "
                        f"is shorter than one controller tick ({tick_s:g} s)")


def load_config(path: str | Path) -> Config:
    """Read and validate a configuration file (UserError naming the file on any problem)."""
    text = read_user_text(path, "config", encoding="utf-8-sig", kind="config")  # a BOM (Windows editors) is not TOML
    return parse_config(text, Path(path))


def template_text(rig: str = "crane") -> str:
    """The commented template ``shapegen init --rig RIG`` writes (package data)."""
    if rig not in TEMPLATES:
        raise UserError(f"rig: must be one of {', '.join(TEMPLATES)}; got {rig!r}", param="rig")
    return resources.files("shapegen").joinpath("data", TEMPLATES[rig]).read_text(encoding="utf-8")


def design_bands_hz(cfg: Config, found=None) -> list[list[float]]:
    """The bands the band-guaranteed command is designed for: ``[shaper] bands_hz``, or (``[]``)
    the envelope's own f₁ and f₂ bands widened by ``band_margin_pct`` on both sides.

    ``found``: the envelope's bands (``{"f1_hz": [lo, hi], "f2_hz": [lo, hi]}``) if the caller
    computed them (the demo, on the multibody model); default the closed-form linear sweep
    over the configured grid (milliseconds; the two agree to < 0.1 % at small sway).
    """
    if cfg["shaper.bands_hz"]:
        return [list(b) for b in cfg["shaper.bands_hz"]]
    if found is None:
        from shapegen.dynamics.envelope import linear_sweep
        found = linear_sweep(cfg.crane(), cfg.lengths_m, cfg.offsets_m).bands()
    k = cfg["shaper.band_margin_pct"] / 100.0
    return [[found[m][0] * (1 - k), found[m][1] * (1 + k)] for m in ("f1_hz", "f2_hz")]


def config_from_args(args) -> Config:
    """The configuration a command runs with: ``--config``'s, or the built-in default."""
    cfg = getattr(args, "config_data", None)
    if cfg is not None:
        return cfg
    if getattr(args, "config", None):
        return load_config(args.config)
    return default_config()
