"""The ``shapegen init`` templates (``shapegen/data/crane.toml``, ``lab.toml``), generated from
the settings schema.

The schema gives every key, its order, its value (the crane template is the built-in
configuration, the ``realistic`` profile) and its help; this module adds only what a template
says beyond that: the file's header, each section's introduction, and a trailing comment where
the rig has something more specific to say than the key's help. The lab rig's values are here
because they describe that one rig, not a default. ``python -m shapegen.settings.docs`` rewrites
the shipped files; a test fails when they are stale.
"""

from __future__ import annotations

from typing import Any

from shapegen.settings.schema import CONFIG_PROFILE, SCHEMA_BY_SECTION, TEMPLATES

# Where trailing comments start: the column the hand-written templates used.
_COMMENT_COLUMN = 38

_UNITS_NOTE = ("Options given on the command line override the values here. Units are part of every key's\n"
               "name (_m metres, _s seconds, _ms milliseconds, _us microseconds, _hz hertz, _kg kilograms)")

_HOIST_S7200 = (
    "The S7-200 listing's hoist input for a hoist-length schedule (render / emulate --schedule):\n"
    "the raw live range and the hoisting length at its ends. Outside the live range the reading is\n"
    "stale (a dead 4-20 mA loop reads about 0), 32767 / -32768 (overflow, wire break) invalid:\n"
    "both select the fallback table, as does a length outside the schedule's envelope.")
_HOIST_S7200_COMMENTS = {
    "hoist_s7200.input": "AIW0..AIW62, or a V word (VWn) a drive link writes",
    "hoist_s7200.raw_min": "4 mA on an EM 231 4-20 mA input",
    "hoist_s7200.raw_max": "20 mA",
    "hoist_s7200.length_at_raw_min_mm": "",
    "hoist_s7200.length_at_raw_max_mm": "",
    "hoist_s7200.raw_step": "12 bits left-justified in the 16-bit word",
}

_HOIST_PSOC5LP = (
    "The PSoC 5LP's hoist encoder for a hoist-length schedule (render SCHEDULE --target psoc5lp):\n"
    "an SSI absolute encoder read through an SPI Master, one 32-bit frame per reading. A reading\n"
    "flagged by the encoder, or older than max_age_ms, selects the fallback table.")
_HOIST_PSOC5LP_COMMENTS = {
    "hoist_psoc5lp.encoder": "SPI Master instance: HoistEnc_GetRxBufferSize() ...",
    "hoist_psoc5lp.read_function": "\"\" = HoistEnc_ReadRxData (bits 0-23 mm, bit 31 error)",
    "hoist_psoc5lp.max_age_ms": "staleness limit: the encoder stopped delivering",
}
_SCHEDULE = "The hoist-length schedule design (design --schedule hoist): one command per ℓ segment."
_SCHEDULE_COMMENTS = {"schedule.max_segments": "--segments auto designs 1 ... this many segments"}


class Rig:
    """What one template says beyond the schema.

    ``comments``: a key's trailing comment instead of its help ("" = none); ``notes``: comment
    lines above a key; ``values``: the rig's values where they are not the built-in
    configuration's; ``omit``: keys the rig leaves to the built-in value (crane-only knobs).
    """

    def __init__(self, header: str, sections: dict[str, str], comments: dict[str, str],
                 notes: dict[str, str] | None = None, values: dict[str, Any] | None = None,
                 omit: frozenset[str] = frozenset()):
        self.header, self.sections, self.comments = header, sections, comments
        self.notes, self.values, self.omit = notes or {}, values or {}, omit


CRANE = Rig(
    header=("shapegen configuration: the paper's Panamax quay crane (the built-in default).\n"
            "\n"
            "Use it with any subcommand:   shapegen demo --config crane.toml\n"
            "                              shapegen sweep --config crane.toml --json\n"
            f"{_UNITS_NOTE}:\n"
            "a key in another unit is an error, never a silent conversion."),
    sections={
        "payload": "The suspended assembly (paper §2.2, Table 1): spreader of mass m_s at the end of the\n"
                   "hoisting link, container of mass m hinged below it, centre of mass R below the joint.",
        "envelope": "The operating envelope the shaper must cover (paper §2.4, Table 3): ship-to-truck moves\n"
                    "change the hoisting length ℓ and, with the load, the offset R.",
        "maneuver": "The test maneuver of paper §4.2: 16 m at 2 m/s (the joystick held 8 s), then 20 s of free sway.",
        "shaper": "kind: \"band\"      one unity-magnitude command guaranteed over every band (shapegen's design)\n"
                  "      \"convolved\" the paper's method: one UM-EI per design frequency, convolved (Table 4)\n"
                  "      \"um-ei\", \"um-zv\", \"um-zvd\", \"um-2ei\": one UM shaper per design frequency, convolved\n"
                  "      \"ei\", \"zv\", \"zvd\", \"2ei\": positive shapers (not 0/1: no firmware, no emulation)",
        "drive": "The relay stage and drive between the controller output and the trolley.",
        "disturbances": "What the emulator adds to the ideal timing (`emulate`, demo step 5).",
        "io_s7200": "I/O map of the generated S7-200 listing (bit addresses; also its symbol table).",
        "hoist_s7200": _HOIST_S7200,
        "hoist_psoc5lp": _HOIST_PSOC5LP,
        "schedule": _SCHEDULE,
        "io_psoc5lp": "The same signals on the PSoC 5LP: PSoC Creator pin component instances (Pin_Run_Write() ...).",
        "psoc5lp": "PSoC Creator schematic: the tick interrupt and timer instances.",
    },
    comments={
        "rig.kind": "crane | lab: which emulated plant `emulate`/`demo` drive",
        "rig.name": "",
        "payload.container_mass_kg": "m",
        "payload.spreader_mass_kg": "m_s",
        "payload.container_height_m": "a (20-ft ISO container)",
        "payload.container_width_m": "d, the dimension along the trolley travel",
        "payload.container_length_m": "b, out of the plane of motion (reported only)",
        "payload.g_m_s2": "",
        "payload.spreader_rope_spacing_m": "w (the spreader spans the container's 2.438 m width)",
        "payload.trolley_rope_spacing_m": "d",
        "payload.model": "multibody (double pendulum) | masoud | masoud-articulated",
        "envelope.hoisting_length_m": "ℓ [min, max]",
        "envelope.offset_m": "R [min, max]; R ≥ a/2 or the container top is above the joint",
        "envelope.hoisting_length_points": "sweep grid over ℓ (5 x 5 = the paper's 25 configurations)",
        "envelope.offset_points": "sweep grid over R",
        "envelope.nominal_hoisting_length_m": "one operating point (`modes`, the emulated crane plant)",
        "envelope.nominal_offset_m": "",
        "maneuver.distance_m": "",
        "maneuver.trolley_speed_m_s": "",
        "maneuver.settle_s": "observation window after the trolley stops",
        "maneuver.max_hoist_speed_m_s": "hoisting while travelling (0: the hoist stands during the move);\n"
                                        "widens the segments of `design --schedule hoist`",
        "maneuver.hoist_profile": "\"\" = constant ℓ; or a CSV time_s,hoisting_length_m\n"
                                  "(time from the press, linear between rows, last row held;\n"
                                  "the rope models only)",
        "shaper.kind": "",
        "shaper.design_frequencies_hz": "paper §3 (mean frequencies)",
        "shaper.bands_hz": "[] = f1, f2 bands found over the [envelope] above,\n"
                           "widened by band_margin_pct; the paper's eqs. (21)-(22):\n"
                           "[[0.085449, 0.146484], [0.458620, 0.555420]]",
        "shaper.band_margin_pct": "this model vs the paper's Simscape bands: up to 2.0 %",
        "shaper.vtol": "residual vibration tolerance (5 %)",
        "shaper.damping": "damping ratio ζ assumed by the design",
        "shaper.max_impulses": "cap on the design's impulses; 0 = no cap",
        "controller.target": "psoc5lp | s7-200",
        "controller.tick_us": "timer tick; toggle instants are whole ticks",
        "controller.s7_timing": "S7-200: \"scan\" (OB1 vs a 1 ms timer) | \"interrupt\" (INT_0)",
        "controller.dead_time_ms": "direction change: standstill, then this dead time",
        "drive.relay_operate_ms": "",
        "drive.relay_release_ms": "",
        "drive.relay_operate_spread_ms": "contact timing spread (standard deviations)",
        "drive.relay_release_spread_ms": "",
        "drive.emulator_params_file": "motor/drive/relay details for the emulator; \"\" = built-in",
        "disturbances.jitter_us": "tick interrupt jitter on the PSoC",
        "disturbances.monte_carlo_runs": "runs per target in the demo's Monte Carlo",
        "disturbances.seed": "fixed seed: results are reproducible",
        "io_s7200.joystick_forward": "", "io_s7200.joystick_reverse": "",
        "io_s7200.mode_shaped": "1 = shaped, 0 = unshaped",
        "io_s7200.safety_relay": "1 = closed (safe); opening it stops the output at once",
        "io_s7200.run_output": "drive run: the shaped bang-off-bang command",
        "io_s7200.direction_forward": "", "io_s7200.direction_reverse": "",
        **_HOIST_S7200_COMMENTS,
        **_HOIST_PSOC5LP_COMMENTS,
        **_SCHEDULE_COMMENTS,
        **{f"io_psoc5lp.{sig}": "" for sig in SCHEMA_BY_SECTION["io_psoc5lp"]},
        "psoc5lp.isr_name": "isr_Tick_StartEx(...)",
        "psoc5lp.timer_name": "Timer_Tick_Start()",
        "psoc5lp.modbus_uart": "the second UART: the Modbus slave",
        "psoc5lp.timer_clock_hz": "",
        "psoc5lp.cpu_clock_hz": "Cortex-M3 core clock (emulate --cpu cortex-m3)",
    },
    notes={
        "payload.spreader_rope_spacing_m":
            "The rope geometry in the plane of motion (§2.4, eq. 14; the rope models only): the ropes run\n"
            "from the trolley sheaves d apart to the spreader bar points w apart. Equal = parallel ropes,\n"
            "the paper's Simscape suspension; d > w is a splayed (trapezoidal) reeving.",
    },
)

LAB = Rig(
    header=("shapegen configuration: a laboratory rig (paper §4.3) — relay-switched DC motor, belt-driven\n"
            "trolley, a small payload on a rope, an S7-200 PLC switching the motor relay.\n"
            "\n"
            "Use it with any subcommand:   shapegen demo --config lab.toml\n"
            f"{_UNITS_NOTE}.\n"
            "Measure your rig and edit: the rope length and the payload's centre of mass matter most."),
    sections={
        "payload": "A compact payload on a hook: the same two-body model as the crane (hook = \"spreader\").",
        "envelope": "Rope length ℓ and hook-to-centre-of-mass R as mounted (ℓ + R ≈ 0.967 m: f ≈ 0.507 Hz).",
        "shaper": "The lab shaper targets the pendulum mode; the hook's ringing (several Hz) is barely excited.",
        "hoist_s7200": _HOIST_S7200,
        "hoist_psoc5lp": _HOIST_PSOC5LP,
        "schedule": _SCHEDULE,
    },
    comments={
        "rig.kind": "the emulator's lab plant: DC motor + trolley + pendulum",
        "rig.name": "",
        "payload.container_mass_kg": "the payload (with the hook: the emulated 0.5 kg pendulum)",
        "payload.spreader_mass_kg": "hook / clamp at the rope's end",
        "payload.container_width_m": "along the trolley travel",
        "envelope.offset_m": "R ≥ a/2",
        "maneuver.distance_m": "along the rail: held 3 s ≈ 1.5 pendulum periods (worst case)",
        "maneuver.trolley_speed_m_s": "the motor's speed at full relay voltage",
        "shaper.kind": "band | convolved | um-ei | um-zv | um-zvd | um-2ei (0/1 commands)",
        "shaper.design_frequencies_hz": "the measured pendulum frequency (one UM-EI for \"convolved\")",
        "shaper.bands_hz": "±8 % around it: rope length and payload uncertainty",
        "shaper.min_interval_s": "relay contacts: keep toggles ≥ 100 ms apart",
        "controller.target": "the paper's CPU-214",
        "controller.s7_timing": "timed interrupt 0 at 1 ms (or \"scan\")",
        "drive.relay_operate_spread_ms": "contact timing spread (standard deviations)",
        "drive.emulator_params_file": "motor/drive/relay details for the emulator; \"\" = built-in",
        "disturbances.scan_ms": "a small OB1 on a CPU-214",
        **_HOIST_S7200_COMMENTS,
        **_HOIST_PSOC5LP_COMMENTS,
        **_SCHEDULE_COMMENTS,
        "psoc5lp.modbus_uart": "the second UART: the Modbus slave",
        "psoc5lp.cpu_clock_hz": "Cortex-M3 core clock (emulate --cpu cortex-m3)",
    },
    values={
        "rig.kind": "lab", "rig.name": "Laboratory rig (relay, DC motor, S7-200)",
        "payload.container_mass_kg": 0.45, "payload.spreader_mass_kg": 0.05,
        "payload.container_height_m": 0.06, "payload.container_width_m": 0.06,
        "payload.container_length_m": 0.06,
        "envelope.hoisting_length_m": [0.85, 0.95], "envelope.offset_m": [0.03, 0.06],
        "envelope.hoisting_length_points": 3, "envelope.offset_points": 3,
        "envelope.nominal_hoisting_length_m": 0.92, "envelope.nominal_offset_m": 0.047,
        "maneuver.distance_m": 2.25, "maneuver.trolley_speed_m_s": 0.75, "maneuver.settle_s": 10.0,
        "shaper.design_frequencies_hz": [0.507], "shaper.bands_hz": [[0.47, 0.55]],
        "shaper.band_margin_pct": 0.0, "shaper.min_interval_s": 0.1,
        "controller.target": "s7-200",
        "drive.relay_operate_ms": 8.0, "drive.relay_release_ms": 4.0,
        "drive.min_switching_interval_ms": 30.0,
        "disturbances.scan_ms": [2.0, 5.0],
    },
    # The rope geometry and the hoist while travelling belong to the quay crane's models.
    omit=frozenset({"payload.spreader_rope_spacing_m", "payload.trolley_rope_spacing_m", "payload.model",
                    "maneuver.max_hoist_speed_m_s", "maneuver.hoist_profile"}),
)

RIGS: dict[str, Rig] = {"crane": CRANE, "lab": LAB}
assert RIGS.keys() == TEMPLATES.keys()


def _comment_lines(text: str) -> list[str]:
    return [f"# {line}".rstrip() for line in text.splitlines()] if text else []


def render_template(rig: str) -> str:
    """The text ``shapegen init --rig RIG`` writes: every key of the schema the rig sets, in the
    schema's order, with its value and its comment (the rig's, else the key's help)."""
    from shapegen.settings.docs import toml_value
    r = RIGS[rig]
    out = _comment_lines(r.header)
    for section, keys in SCHEMA_BY_SECTION.items():
        out += ["", f"[{section}]", *_comment_lines(r.sections.get(section, ""))]
        for name, k in keys.items():
            if k.dotted in r.omit:
                continue
            out += _comment_lines(r.notes.get(k.dotted, ""))
            value = r.values.get(k.dotted, k.value(CONFIG_PROFILE))
            line = f"{name} = {toml_value(value)}"
            comment = r.comments.get(k.dotted, k.help).splitlines()
            if comment:
                line = line.ljust(_COMMENT_COLUMN - 1) + " # " + comment[0]
            out.append(line)
            out += [" " * _COMMENT_COLUMN + "# " + more for more in comment[1:]]
    return "\n".join(out) + "\n"
