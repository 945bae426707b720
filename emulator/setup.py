"""The one builder of the emulator's :class:`~emulator.run.Setup`.

``shapegen emulate`` (from its options) and the demo (from a configuration) describe the same
machine and disturbances in different words; both resolve them to :class:`EmulationSettings` and
build the :class:`~emulator.run.Setup` here, so a relay, drive or lab-rig detail of the emulator
parameter file means the same in both. A setting left at None takes the parameter file's value.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from shapegen.dynamics.crane import CraneParameters

from emulator import params as P
from emulator.run import Setup


@dataclass(frozen=True)
class EmulationSettings:
    """One emulation's resolved settings, in the units of their keys (None: the parameter file's)."""

    hold_s: float
    crane: CraneParameters = field(default_factory=CraneParameters)
    shaped: bool = True
    plant: str = "none"
    model: str = "multibody"
    hoist: Any = None
    s7_strategy: str = "interrupt"
    jitter_us: float | None = None
    scan_ms: tuple[float, float] | None = None
    relay_operate_ms: float | None = None
    relay_release_ms: float | None = None
    relay_operate_spread_ms: float | None = None
    relay_release_spread_ms: float | None = None
    #: shortest switching interval the relays and drive reproduce (None: not checked)
    min_interval_ms: float | None = None
    speed_m_s: float | None = None
    window_s: float | None = None
    #: lab-rig fields that replace the parameter file's (e.g. the pendulum of the configured payload)
    lab: dict = field(default_factory=dict)


def _ms(x: float | None) -> float | None:
    return None if x is None else x * 1e-3


def _us(x: float | None) -> float | None:
    return None if x is None else x * 1e-6


def _relay(params: dict, which: str, s: EmulationSettings):
    r = P.relay_model(params, which, _ms(s.relay_operate_ms), _ms(s.relay_release_ms))
    spreads = {k: v * 1e-3 for k, v in (("operate_spread_s", s.relay_operate_spread_ms),
                                         ("release_spread_s", s.relay_release_spread_ms)) if v is not None}
    return replace(r, **spreads) if spreads else r


def plant_models(params: dict, s: EmulationSettings) -> dict:
    """The relay, drive and plant models (everything of a Setup but the timer and the script)."""
    lab = P.lab_rig(params)
    if s.lab:
        lab = replace(lab, **s.lab)
    return dict(relay_run=_relay(params, "run", s), relay_dir=_relay(params, "direction", s),
                plant=s.plant, crane=s.crane, drive=P.speed_drive(params, s.speed_m_s), lab=lab,
                window_s=float(params["residual"]["window_s"]) if s.window_s is None else s.window_s,
                max_step_s=float(params["residual"]["max_step_ms"]) * 1e-3)


def bench_models(params: dict, s: EmulationSettings) -> dict:
    """The models the virtual bench controller (``shapegen emulate --serve``) evaluates each
    maneuver on, keyed as :func:`emulator.virtual_bench.serve.serve` reads them."""
    kw = plant_models(params, s)
    return {"run": kw["relay_run"], "dir": kw["relay_dir"], "plant": kw["plant"], "crane": kw["crane"],
            "drive": kw["drive"], "rig": kw["lab"], "window_s": kw["window_s"],
            "max_step_s": kw["max_step_s"]}


def build_setup(params: dict, s: EmulationSettings, tick_s: float) -> Setup:
    """The :class:`~emulator.run.Setup` of one emulation on a controller ticking every ``tick_s``."""
    return Setup(hold_s=s.hold_s, shaped=s.shaped,
                 timer=P.timer_model(params, tick_s, _us(s.jitter_us)),
                 s7_strategy=s.s7_strategy,
                 scan_ms=P.scan_range_ms(params) if s.scan_ms is None else tuple(s.scan_ms),
                 s7_instruction_us=float(params["s7"]["instruction_us"]),
                 min_interval_s=_ms(s.min_interval_ms), model=s.model, hoist=s.hoist,
                 random_phase=bool(params["timer"]["random_phase"]), **plant_models(params, s))


def config_settings(cfg, strategy: str | None = None) -> EmulationSettings:
    """The demo's emulation of a configured machine (:class:`shapegen.settings.config.Config`):
    its disturbances, its drive, and — on the lab rig — a pendulum that is the configured payload
    (rope ℓ + R to the centre of mass, hook plus payload mass); motor, gear and friction come from
    the emulator's parameter file."""
    return EmulationSettings(
        hold_s=cfg.press_hold_s, crane=cfg.crane(), shaped=True, plant=cfg["rig.kind"],
        s7_strategy=strategy or cfg["controller.s7_timing"],
        jitter_us=cfg["disturbances.jitter_us"], scan_ms=tuple(cfg["disturbances.scan_ms"]),
        relay_operate_ms=cfg["drive.relay_operate_ms"], relay_release_ms=cfg["drive.relay_release_ms"],
        relay_operate_spread_ms=cfg["drive.relay_operate_spread_ms"],
        relay_release_spread_ms=cfg["drive.relay_release_spread_ms"],
        min_interval_ms=cfg["drive.min_switching_interval_ms"],
        speed_m_s=cfg["maneuver.trolley_speed_m_s"], window_s=cfg["maneuver.settle_s"],
        lab={"pendulum_length_m": cfg["envelope.nominal_hoisting_length_m"] + cfg["envelope.nominal_offset_m"],
             "pendulum_mass_kg": cfg["payload.container_mass_kg"] + cfg["payload.spreader_mass_kg"],
             "g": cfg["payload.g_m_s2"]})


def config_params(cfg) -> dict:
    """The emulator parameters a configuration names (``[drive] emulator_params_file``)."""
    pfile = cfg["drive.emulator_params_file"]
    if not pfile:
        return P.load_params(None)
    return P.load_params(cfg.resolve_path(pfile), cfg.where("drive", "emulator_params_file"))


def setup_from_config(cfg, tick_s: float, strategy: str | None = None) -> Setup:
    """The demo's :class:`~emulator.run.Setup` for the configured machine at one tick."""
    return build_setup(config_params(cfg), config_settings(cfg, strategy), tick_s)

