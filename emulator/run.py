"""One emulation: controller → relays → drive/motor → plant, and the figures users ask for.

Stages (each its own module; this one only wires them and measures):

1. the controller (the generated artifact: :mod:`emulator.targets.psoc5lp` on the timer model, or
   :mod:`emulator.targets.s7200` on the S7-200 interpreter) turns the operator script into output
   edges — run, direction forward, direction reverse;
2. the relay stage (:mod:`emulator.relay`) turns them into contact edges, and the contacts into
   the signed command the load sees;
3. the plant (:mod:`emulator.plants.crane` or :mod:`emulator.plants.lab`) responds; the residual
   sway is measured over ``window_s`` after the trolley has stopped, next to the same figure of
   the ideal actuator driven by the ideal quantised command.

Figures: the controller's run-output edges; the timing error of each against the ideal
quantised command (the rendered table's press/release superposition on the tick grid, with the
controller's documented early-release deferral); the switching intervals shorter than the
limit (``--min-interval-ms``, else the relays' minimum on/off times); relay operations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError
from shapegen.shaping.grid import maneuver_toggles, ticks_to_cover

from emulator.plants import crane as plant_crane

from emulator.plants import lab as plant_lab
from emulator.operator import OperatorScript, press_hold_release
from emulator.relay import RelayModel, drive_level, simulate_relays
from emulator.timer import TimerModel

PLANTS = ("none", "lab", "crane")
#: Time after the last ideal toggle for which the controller is run (relay delays, scans).
CONTROLLER_MARGIN_S = 0.5
#: Allowance for a direction-change dead time when sizing the run of a free-form script.
REVERSAL_DEAD_TIME_ALLOWANCE_S = 1.0


@dataclass(frozen=True)
class Setup:
    """Everything one emulation needs besides the controller and the random draw."""

    hold_s: float = 8.0
    shaped: bool = True
    timer: TimerModel = field(default_factory=lambda: TimerModel(1e-3))
    s7_strategy: str = "interrupt"
    scan_ms: tuple[float, float] = (1.0, 1.0)
    s7_instruction_us: float = 0.0
    relay_run: RelayModel = field(default_factory=RelayModel)
    relay_dir: RelayModel = field(default_factory=RelayModel)
    min_interval_s: float | None = None
    plant: str = "none"
    crane: CraneParameters = field(default_factory=CraneParameters)
    model: str = "multibody"          # the crane payload: multibody | masoud | masoud-articulated
    hoist: object = None              # shapegen.dynamics.constrained.RopeLength (rope models), or None
    drive: plant_crane.SpeedDrive = field(default_factory=plant_crane.SpeedDrive)
    lab: plant_lab.LabRig = field(default_factory=plant_lab.LabRig)
    window_s: float = 20.0
    max_step_s: float = plant_crane.DEFAULT_MAX_STEP_S
    random_phase: bool = True

    def __post_init__(self) -> None:
        if self.plant not in PLANTS:
            raise UserError(f"plant: must be one of {', '.join(PLANTS)}, got {self.plant!r}", param="plant")
        if not (math.isfinite(self.window_s) and self.window_s > 0):
            raise UserError(f"residual.window_s: must be positive, got {self.window_s!r}")
        if self.min_interval_s is not None and not (math.isfinite(self.min_interval_s)
                                                    and self.min_interval_s >= 0):
            raise UserError(f"min_interval_ms: must be a non-negative number, got {self.min_interval_s!r}", param="min_interval_ms")

    def script(self) -> OperatorScript:
        return press_hold_release(self.hold_s, "fwd", self.shaped)


@dataclass
class Emulation:
    """The result of one emulation (arrays in seconds from the press)."""

    controller_edges: dict
    contacts: dict
    level_times_s: np.ndarray
    levels: np.ndarray
    ideal_times_s: np.ndarray
    ideal_amplitudes: np.ndarray
    timing_errors_s: np.ndarray
    edge_count_mismatch: bool
    violations: list
    relay_operations: int
    lost_ticks: int
    t_controller_end_s: float
    residual_pp_m: float | None = None
    ideal_residual_pp_m: float | None = None
    plant_response: object = None
    ideal_response: object = None
    # The same errors with each transition's detection latency taken out (see
    # transition_errors): what the payload feels, since a common delay only shifts a transition.
    toggle_errors_s: np.ndarray | None = None
    latency_s: dict | None = None
    #: ``--cpu cortex-m3``: the processor's figures (isr_instructions, lost_interrupts, ...)
    cpu: dict | None = None
    #: a hoist-length-scheduled tree: the segment the press latched, the encoder reading, fault
    schedule: dict | None = None

    def summary(self) -> dict:
        """The ``emulate`` JSON keys (interfaces.md) plus a few extras."""
        t, lv = self.controller_edges["run"]
        err = self.timing_errors_s
        return {
            "edges": [{"time_s": _r(x), "level": int(bool(v))} for x, v in zip(t, lv)],
            "timing_error_s": {"max": _r(float(np.max(np.abs(err)))) if err.size else 0.0,
                               "rms": _r(float(np.sqrt(np.mean(err ** 2)))) if err.size else 0.0},
            "toggle_error_s": _max_rms(self.toggle_errors_s),
            "latency_s": self.latency_s,
            "interval_violations": self.violations,
            "relay_operations": int(self.relay_operations),
            "residual_pp_m": self.residual_pp_m,
            "ideal_residual_pp_m": self.ideal_residual_pp_m,
            "edge_count_mismatch": bool(self.edge_count_mismatch),
            "lost_ticks": int(self.lost_ticks),
            "relay_operations_by_relay": {k: int(c.operations) for k, c in self.contacts.items()},
            "direction_edges": {k: [{"time_s": _r(x), "level": int(bool(v))} for x, v in
                                    zip(*self.controller_edges[k])] for k in ("dir_fwd", "dir_rev")},
            "relay_contacts": {k: [{"time_s": _r(x), "level": int(bool(v))} for x, v in
                                   zip(c.times_s, c.levels)] for k, c in self.contacts.items()},
            **({"cpu": self.cpu} if self.cpu is not None else {}),
            **({"segment": self.schedule["segment"], "hoist_mm": self.schedule["hoist_mm"],
                "hoist_fault": self.schedule["hoist_fault"]} if self.schedule is not None else {}),
        }


def _max_rms(err) -> dict:
    err = np.zeros(0) if err is None else np.asarray(err, float)
    return {"max": _r(float(np.max(np.abs(err)))) if err.size else 0.0,
            "rms": _r(float(np.sqrt(np.mean(err ** 2)))) if err.size else 0.0}


def _r(x: float) -> float:
    """Seconds rounded to 1 ns: k·T computed in floating point lands on the grid exactly."""
    return float(round(float(x), 9))


# -------------------------------------------------------------------------------- reference

def ideal_command(reference_ticks, tick_s: float, min_safe_hold_ticks: int, hold_s: float,
                  shaped: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The ideal quantised command of a press at 0 held ``hold_s``: (times_s, amplitudes).

    The release is seen on the first tick at or after ``hold_s``; a release before the minimum
    safe hold is deferred to it (the core's documented early-release behaviour). Unshaped
    mode: run follows the joystick.
    """
    release_tick = _release_tick(tick_s, min_safe_hold_ticks, hold_s, shaped)
    if not shaped:
        return np.array([0.0, release_tick * tick_s]), np.array([1.0, -1.0])
    ticks = np.asarray(reference_ticks, dtype=np.int64)
    amps = np.where(np.arange(ticks.size) % 2 == 0, 1.0, -1.0)
    t, a = maneuver_toggles(ticks.astype(float), amps, float(release_tick))
    return np.rint(t).astype(np.int64) * tick_s, a


def _release_tick(tick_s: float, min_safe_hold_ticks: int, hold_s: float, shaped: bool) -> int:
    """The tick the release transition starts on: the first at or after ``hold_s``, deferred
    to the minimum safe hold in shaped mode."""
    release_tick = ticks_to_cover(hold_s, tick_s)
    return max(release_tick, int(min_safe_hold_ticks)) if shaped else release_tick


def release_start_s(tick_s: float, min_safe_hold_ticks: int, hold_s: float, shaped: bool = True) -> float:
    """When the ideal release transition starts (the same rule as :func:`ideal_command`)."""
    return _release_tick(tick_s, min_safe_hold_ticks, hold_s, shaped) * tick_s


def transition_errors(errors_s, ideal_times_s, release_s: float):
    """Split the edge errors into each transition's latency and its toggle errors.

    A controller sees the press (and an operator's release) only when it next samples its inputs
    — a PLC at its next input read, up to a scan later — and every toggle of that transition is
    then late by the same amount. That common delay shifts the transition as a whole and leaves
    the vibration cancellation intact; the toggle errors relative to the transition's first edge
    are what degrade it (issue 5: "errors grow to about one scan and no further").

    Returns (toggle_errors_s, {"press": s, "release": s | None}).
    """
    err = np.asarray(errors_s, float)
    it = np.asarray(ideal_times_s, float)
    if err.size == 0 or err.size != it.size:
        return np.zeros(0), {"press": None, "release": None}
    rel = it >= release_s - 1e-12
    lat_press = float(err[~rel][0]) if np.any(~rel) else None
    lat_release = float(err[rel][0]) if np.any(rel) else None
    out = err.copy()
    if lat_press is not None:
        out[~rel] -= lat_press
    if lat_release is not None:
        out[rel] -= lat_release
    return out, {"press": None if lat_press is None else _r(lat_press),
                 "release": None if lat_release is None else _r(lat_release)}


def timing_errors(edge_times, edge_levels, ideal_times, ideal_amplitudes) -> tuple[np.ndarray, bool]:
    """Error of each controller edge against the ideal command's edge.

    Paired in order when the edge sequences match; otherwise each ideal edge is paired with the
    nearest controller edge of the same direction (and the mismatch is flagged).
    """
    t = np.asarray(edge_times, float)
    lv = np.asarray(edge_levels, bool)
    it = np.asarray(ideal_times, float)
    il = np.cumsum(ideal_amplitudes) > 0.5
    if t.size == it.size and np.array_equal(lv, il):
        return t - it, False
    errs = []
    for level in (True, False):
        a, b = t[lv == level], it[il == level]
        if a.size == 0 or b.size == 0:
            continue
        j = np.clip(np.searchsorted(a, b), 1, a.size - 1) if a.size > 1 else np.zeros(b.size, int)
        cand = np.stack([a[np.maximum(j - 1, 0)], a[j]])
        best = cand[np.argmin(np.abs(cand - b), axis=0), np.arange(b.size)]
        errs.append(best - b)
    return (np.concatenate(errs) if errs else np.zeros(0)), True


def interval_violations(edge_times, edge_levels, on_limit_s: float, off_limit_s: float) -> list[dict]:
    """Intervals between consecutive edges shorter than the limit for that level (ON or OFF)."""
    t = np.asarray(edge_times, float)
    lv = np.asarray(edge_levels, bool)
    out = []
    if t.size < 2:
        return out
    gaps = np.diff(t)
    for i, g in enumerate(gaps):
        limit = on_limit_s if lv[i] else off_limit_s
        if limit > 0 and g < limit - 1e-12:
            out.append({"time_s": _r(t[i]), "interval_s": _r(g), "limit_s": _r(limit)})
    return out


# -------------------------------------------------------------------------------- stages

def run_controller(controller, setup: Setup, script: OperatorScript, t_end_s: float,
                   rng: np.random.Generator, monte_carlo: bool):
    """Stage 1: the generated artifact under the timing model of its target."""
    if controller.target == "psoc5lp":
        timer = setup.timer
        if monte_carlo and setup.random_phase:
            timer = replace(timer, phase_s=float(rng.uniform(0.0, timer.period_s)))
        return controller.run(script, t_end_s, timer, rng)
    seed = int(rng.integers(0, 2**31 - 1))
    return controller.run(script, t_end_s, setup.s7_strategy, setup.scan_ms, seed,
                          setup.s7_instruction_us)


def emulate_controller(controller, setup: Setup, rng: np.random.Generator,
                       monte_carlo: bool = False, script: OperatorScript | None = None) -> Emulation:
    """Stages 1–2 and the controller-side figures (no plant)."""
    script = setup.script() if script is None else script
    tick_s = controller.tick_s
    ideal_t, ideal_a = ideal_command(controller.reference_ticks, tick_s, controller.min_safe_hold_ticks,
                                     setup.hold_s, setup.shaped)
    if script.simple_hold_s is not None:
        # room for late edges: relay-free margin plus 5 % slip (lost ticks, a slow crystal)
        t_end = 1.05 * float(ideal_t[-1]) + CONTROLLER_MARGIN_S
    else:
        # after the operator's last action a maneuver may still start (after a dead time) and
        # run a deferred release: leave room for a safe hold plus a whole release transition
        tail_s = (controller.min_safe_hold_ticks + int(controller.reference_ticks[-1])) * tick_s
        t_end = float(script.end_s) + tail_s + REVERSAL_DEAD_TIME_ALLOWANCE_S + CONTROLLER_MARGIN_S
    run = run_controller(controller, setup, script, t_end, rng, monte_carlo)
    edges = run.edges
    commands = {"run": edges["run"], "dir_fwd": edges["dir_fwd"], "dir_rev": edges["dir_rev"]}
    models = {"run": setup.relay_run, "dir_fwd": setup.relay_dir, "dir_rev": setup.relay_dir}
    contacts = simulate_relays(commands, models, rng, interlock=("dir_fwd", "dir_rev"))
    lt, lv = drive_level(contacts)
    toggle_errs, latency = None, None
    if script.simple_hold_s is not None:
        errs, mismatch = timing_errors(*edges["run"], ideal_t, ideal_a)
        if not mismatch:
            toggle_errs, latency = transition_errors(
                errs, ideal_t, release_start_s(tick_s, controller.min_safe_hold_ticks, setup.hold_s,
                                               setup.shaped))
    else:
        errs, mismatch = np.zeros(0), False
    if setup.min_interval_s is not None:
        on_lim = off_lim = setup.min_interval_s
    else:
        on_lim, off_lim = setup.relay_run.min_on_s, setup.relay_run.min_off_s
    viol = interval_violations(*edges["run"], on_lim, off_lim)
    ops = sum(c.operations for c in contacts.values())
    return Emulation(edges, contacts, lt, lv, ideal_t, ideal_a, errs, mismatch, viol, ops,
                     run.lost_ticks, t_end, toggle_errors_s=toggle_errs, latency_s=latency,
                     cpu=(run.info or {}).get("cpu"), schedule=(run.info or {}).get("schedule"))


def _stop_time(level_times, settle_s: float) -> float:
    return (float(level_times[-1]) if len(level_times) else 0.0) + settle_s


def crane_profiles(setup: Setup, emulations) -> tuple[list, list]:
    """Acceleration profiles of the emulated drives and their residual-window starts."""
    profiles, starts = [], []
    settle = setup.drive.settle_s()
    for em in emulations:
        t_stop = _stop_time(em.level_times_s, settle)
        profiles.append(setup.drive.profile(em.level_times_s, em.levels, t_stop + setup.window_s))
        starts.append(t_stop)
    return profiles, starts


def ideal_crane_profile(setup: Setup, ideal_t, ideal_a):
    t_stop = float(ideal_t[-1])
    return (plant_crane.AccelProfile.velocity_steps(ideal_t, setup.drive.speed_m_s * np.asarray(ideal_a),
                                                    t_stop + setup.window_s), t_stop)


def attach_plant(setup: Setup, emulations: list, with_ideal: bool = True, keep_response: bool = False,
                 ideal_residual: float | None = None) -> None:
    """Stage 3 for a batch of emulations (the crane batch is integrated in one pass)."""
    if setup.plant == "none" or not emulations:
        return
    ref = emulations[0]
    if setup.plant == "crane":
        profiles, starts = crane_profiles(setup, emulations)
        if with_ideal:
            ip, istart = ideal_crane_profile(setup, ref.ideal_times_s, ref.ideal_amplitudes)
            profiles.append(ip)
            starts.append(istart)
        batch = plant_crane.integrate_payload(setup.crane, profiles, setup.max_step_s,
                                              setup.model, setup.hoist)
        pp = batch.residual_pp_m(np.array(starts))
        for i, em in enumerate(emulations):
            em.residual_pp_m = float(pp[i])
            if keep_response:
                em.plant_response = _crane_response(batch, i)
        ideal = float(pp[-1]) if with_ideal else ideal_residual
        for em in emulations:
            em.ideal_residual_pp_m = ideal
        if keep_response and with_ideal:
            ref.ideal_response = _crane_response(batch, len(profiles) - 1)
        return
    rig = setup.lab
    settle = 10.0 * rig.mechanical_time_constant_s + 10.0 * rig.armature_inductance_h / rig.armature_resistance_ohm
    for em in emulations:
        t_stop = _stop_time(em.level_times_s, settle)
        resp = plant_lab.simulate_rig(rig, em.level_times_s, em.levels, t_stop + setup.window_s)
        em.residual_pp_m = resp.residual_pp_m(t_stop)
        if keep_response:
            em.plant_response = resp
    if with_ideal:
        t_stop = float(ref.ideal_times_s[-1])
        iresp = plant_lab.simulate_ideal(rig, ref.ideal_times_s, ref.ideal_amplitudes, t_stop + setup.window_s)
        ideal_residual = iresp.residual_pp_m(t_stop)
        if keep_response:
            ref.ideal_response = iresp
    for em in emulations:
        em.ideal_residual_pp_m = ideal_residual


def crane_residuals(setups, emulations) -> np.ndarray:
    """Stage 3 without the ideal reference for emulations that each have their own setup
    (a sweep over configurations): the residual peak-to-peak (m) of each, also stored on it.

    The multibody runs that share a step bound are integrated in one batch, each with its own
    crane, drive profile and step grid, so each residual is bit for bit the one of
    ``attach_plant(setup, [em], with_ideal=False)``. The rope models step a batch on one shared
    grid, so they run one by one (batching them would move the grid and the results).
    """
    out = np.empty(len(emulations))
    groups: dict = {}
    for i, (setup, em) in enumerate(zip(setups, emulations)):
        if setup.plant != "crane":
            raise ValueError("crane_residuals: the setups must have the crane plant")
        if setup.model == "multibody":
            groups.setdefault(float(setup.max_step_s), []).append(i)
        else:
            attach_plant(setup, [em], with_ideal=False)
            out[i] = em.residual_pp_m
    for max_step, idx in groups.items():
        profiles, starts = [], []
        for i in idx:
            (p,), (t0,) = crane_profiles(setups[i], [emulations[i]])
            profiles.append(p)
            starts.append(t0)
        batch = plant_crane.integrate_payload([setups[i].crane for i in idx], profiles, max_step)
        for i, pp in zip(idx, batch.residual_pp_m(np.array(starts))):
            emulations[i].residual_pp_m = out[i] = float(pp)
    return out


@dataclass(frozen=True)
class PlantTrace:
    """Uniform view of a plant response for traces and plots."""

    t_s: np.ndarray
    trolley_x_m: np.ndarray
    trolley_v_m_s: np.ndarray
    rel_x_m: np.ndarray


def _crane_response(batch, i) -> PlantTrace:
    t = batch.t_s[i]
    prof = batch.profiles[i]
    keep = np.concatenate([[True], np.diff(t) > 0])        # drop the zero-length padding
    x, v = prof.kinematics(t[keep])
    return PlantTrace(t[keep], x, v, batch.rel_x_m[i][keep])


def emulate(controller, setup: Setup, seed: int = 0, keep_response: bool = True) -> Emulation:
    """One emulation with the plant (the ``emulate`` command without ``--runs``)."""
    rng = np.random.default_rng(seed)
    em = emulate_controller(controller, setup, rng)
    attach_plant(setup, [em], with_ideal=True, keep_response=keep_response)
    return em
