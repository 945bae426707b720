"""The report's opening section: which machine the numbers below are for."""

from __future__ import annotations

from shapegen.pipeline.context import Run


def run(run: Run) -> None:
    cfg = run.cfg
    s = run.report.section("The machine")
    src = f"configuration file {cfg.path}" if cfg.path else "the built-in default (the paper's Panamax crane)"
    s.paragraph(f"Configuration: {src}. Every number below is also in results.json "
                "(each table cell carries its JSON pointer).")
    c = run.results.root.at("config")
    lo_hi = cfg["envelope.hoisting_length_m"], cfg["envelope.offset_m"]
    rows = [
        ("container mass m", c.num("payload", "container_mass_kg", fmt="g"), "kg"),
        ("spreader mass m_s", c.num("payload", "spreader_mass_kg", fmt="g"), "kg"),
        ("container height a", c.num("payload", "container_height_m", fmt="g"), "m"),
        ("container width d (along travel)", c.num("payload", "container_width_m", fmt="g"), "m"),
        ("hoisting length ℓ", f"{lo_hi[0][0]:g} … {lo_hi[0][1]:g}", "m"),
        ("offset R", f"{lo_hi[1][0]:g} … {lo_hi[1][1]:g}", "m"),
        ("maneuver", f"{cfg['maneuver.distance_m']:g} m at {cfg['maneuver.trolley_speed_m_s']:g} m/s, "
                     f"then {cfg['maneuver.settle_s']:g} s", ""),
        ("controller tick", c.num("controller", "tick_us", fmt="d"), "µs"),
    ]
    s.table(["parameter", "value", "unit"], rows)
