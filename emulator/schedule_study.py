"""Scheduled vs fixed on the emulator: the same press, the generated firmware of both, the crane.

Issue 15's criterion: at every configuration (ℓ, R) the scheduled controller's residual sway may
exceed the fixed controller's by at most 10 % of the fixed residual, and on average it is lower.
Both controllers are the generated PSoC 5LP cores (the schedule's tree with the hoist-encoder
input fed the configuration's ℓ, and a tree of the schedule's fallback table alone, which is
the fixed full-envelope command), run through the relay and drive models into the nonlinear
crane payload.

The hold. An operator's press shorter than a command's minimum safe hold is stretched by the
firmware (the release waits until the running sum of press and release can stay 0 or 1): with
an 8 s press the 9.4 s fixed command releases at its end, 1.4 s late, and travels 2.9 m
farther than the scheduled one. The residual of a move is then V × |2 sin(π f T_release)| per
mode, and the two controllers compare different moves — at some ℓ the late release happens to
cancel the fixed command's pendulum sway, at others the on-time one cancels the scheduled
command's. :func:`compare` therefore judges the commands at the same hold, long enough for
both (``max(hold, every min safe hold)``: the same release instant, the same travel), and
reports the as-pressed comparison beside it.

:func:`hoist_latch_cost` is the hoisting-during-travel study: the segment is latched at the
press (the firmware never switches tables mid-command) while ℓ follows a hoist profile on a
rope model; the latched segment's residual against the segment of the final length and the
fixed command.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.dynamics.prescribed import RopeLength

from emulator.run import Setup, attach_plant, crane_residuals, emulate_controller, release_start_s

#: The criterion: scheduled ≤ fixed + CRITERION_MARGIN × fixed at every configuration.
CRITERION_MARGIN = 0.10


@dataclass
class Controllers:
    """The two rendered, compiled controllers of one schedule (see :func:`render_pair`)."""

    scheduled: object
    fixed: object
    _renders: tuple = ()

    def cleanup(self) -> None:
        for r in self._renders:
            r.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.cleanup()

    @property
    def common_hold_ticks(self) -> int:
        """The shortest hold (ticks) that neither controller stretches, in any segment."""
        msh = [int(self.fixed.min_safe_hold_ticks)]
        msh += [int(s["min_safe_hold_ticks"]) for s in self.scheduled.schedule["segments"]]
        return max(msh)


def render_pair(doc: dict, tick_us: int = 1000, psoc_options=None) -> Controllers:
    """Render and build the schedule's tree and the fixed (fallback-only) tree, psoc5lp."""
    from emulator.targets.psoc5lp import PsocTarget, RenderedSchedule, RenderedShaper
    sched = RenderedSchedule(doc, tick_us, psoc_options)
    try:
        fb = doc["fallback"]
        fixed = RenderedShaper([i["time_s"] for i in fb["impulses"]], [i["amplitude"] for i in fb["impulses"]],
                               {"bands_hz": fb["bands_hz"]}, "psoc5lp", tick_us, psoc_options)
    except BaseException:
        sched.cleanup()
        raise
    try:
        # The two compilers at once (a first run builds both libraries; gcc is a subprocess):
        # the fixed tree's on a thread while this one loads the schedule's.
        with ThreadPoolExecutor(max_workers=1) as other:
            fixed_target = other.submit(PsocTarget, fixed.directory)
            scheduled = PsocTarget(sched.directory)    # its error first; the block waits for the other
            fixed_ctl = fixed_target.result()
        return Controllers(scheduled, fixed_ctl, (sched, fixed))
    except BaseException:
        sched.cleanup()
        fixed.cleanup()
        raise


_PLANT_FIELDS = ("plant", "crane", "drive", "window_s", "max_step_s", "model", "hoist", "lab")


def _residuals(runs, rng_seed: int = 0) -> list:
    """Emulate each (controller, setup) — in order, as it is set up at the call — then integrate
    their plants in one batch (:func:`emulator.run.attach_plant`; the runs must share the plant:
    crane, drive, window, rope model and hoist). On the multibody plant each run's residual is
    the one it gets alone (every run has its own steps; tested); a rope model shares one step
    grid over the batch, so there a run's residual depends on its batch."""
    ems = [emulate_controller(c, s, np.random.default_rng(rng_seed)) for c, s in runs]
    first = runs[0][1]
    for _, s in runs[1:]:
        if any(getattr(s, f, None) is not getattr(first, f, None) for f in _PLANT_FIELDS):
            raise ValueError("runs of one plant batch need the same plant (the same objects)")
    attach_plant(first, ems, with_ideal=False)
    return ems


def compare(pair: Controllers, configs, setup: Setup, hold_s: float | None = None,
            as_pressed: bool = True) -> dict:
    """Residual sway of the scheduled and the fixed controller at every configuration.

    Parameters
    ----------
    pair : Controllers
        From :func:`render_pair`.
    configs : sequence of CraneParameters
        The configurations (ℓ, R and the payload).
    setup : Setup
        The emulation (plant ``crane``, drive, relays, disturbances); its ``crane`` is replaced
        per configuration and its ``hold_s`` is the operator's press.
    hold_s : float, optional
        The hold both are judged at; default ``max(setup.hold_s, every min safe hold)``.
    as_pressed : bool
        Also emulate both at the operator's ``setup.hold_s`` (keys ``pressed_*``).

    Returns
    -------
    dict
        ``rows`` (per configuration: ℓ, R, segment, fixed/scheduled residual at the common
        hold and as pressed, PASS/FAIL of each), ``hold_s``, ``pressed_hold_s``, and the
        summary (``failures``, means, ``passes``) of both.
    """
    tick = pair.fixed.tick_s
    common = max(setup.hold_s, pair.common_hold_ticks * tick) if hold_s is None else float(hold_s)
    rows, setups, ems, slots = [], [], [], []
    # The controllers first (the schedule's hoist input set per configuration), then every
    # run's payload in one batch: the payload of a run does not depend on the other runs.
    for c in configs:
        seg = pair.scheduled.set_hoist(c.hoisting_length_m)
        row = {"length_m": float(c.hoisting_length_m), "offset_m": float(c.offset_m), "segment": int(seg)}
        for key, hold in (("", common), ("pressed_", setup.hold_s))[:2 if as_pressed else 1]:
            s = replace(setup, crane=c, hold_s=hold)
            for which, controller in (("scheduled", pair.scheduled), ("fixed", pair.fixed)):
                setups.append(s)
                ems.append(emulate_controller(controller, s, np.random.default_rng(0)))
                slots.append((row, f"{key}{which}_pp_m"))
                row[f"{key}{which}_release_s"] = _release_s(controller, hold)
        rows.append(row)
    for (row, name), pp in zip(slots, crane_residuals(setups, ems)):
        row[name] = float(pp)
    for row in rows:
        for key in ("", "pressed_")[:2 if as_pressed else 1]:
            row[f"{key}pass"] = bool(row[f"{key}scheduled_pp_m"]
                                     <= (1.0 + CRITERION_MARGIN) * row[f"{key}fixed_pp_m"])
    out = {"hold_s": common, "pressed_hold_s": float(setup.hold_s), "criterion_margin": CRITERION_MARGIN,
           "rows": rows}
    for key in ("", "pressed_")[:2 if as_pressed else 1]:
        fixed = np.array([r[f"{key}fixed_pp_m"] for r in rows])
        sched = np.array([r[f"{key}scheduled_pp_m"] for r in rows])
        fails = [i for i, r in enumerate(rows) if not r[f"{key}pass"]]
        out[f"{key}summary"] = {"failures": len(fails), "failing_rows": fails,
                                "mean_fixed_pp_m": float(fixed.mean()), "mean_scheduled_pp_m": float(sched.mean()),
                                "better_on_average": bool(sched.mean() < fixed.mean()),
                                "passes": bool(not fails and sched.mean() < fixed.mean())}
    return out


def _release_s(controller, hold_s: float) -> float:
    """When the release transition starts (the firmware's stretch of a short press)."""
    return float(release_start_s(controller.tick_s, controller.min_safe_hold_ticks, hold_s))


def envelope_monte_carlo(scheduled_dir, fixed_dir, setup: Setup, runs: int, envelope, seed: int = 0,
                         executor=None, progress=None, target: str = "psoc5lp") -> dict:
    """A Monte Carlo over ℓ and R (:class:`emulator.montecarlo.Envelope`) of the scheduled and
    the fixed controller: the same seed, so run i of both has the same (ℓ, R) and the same
    disturbances; residual percentiles of each, of their ratio, and the criterion run by run.

    ``target``: both directories are rendered for it (``psoc5lp``: the host-built core, its
    hoist-encoder input; ``s7-200``: the listing of ``setup.s7_strategy``, its analog hoist
    input). A run's segment is the one the controller itself latched at the press.
    ``progress(done, total)`` counts the runs of both studies (2 × runs).
    """
    from emulator.montecarlo import ControllerSpec, percentiles, run_monte_carlo
    done = {"scheduled": 0, "fixed": 0}

    def step(which):
        def cb(n, _total):
            done[which] = n
            if progress:
                progress(done["scheduled"] + done["fixed"], 2 * runs)
        return cb
    res = {}
    for which, directory in (("scheduled", scheduled_dir), ("fixed", fixed_dir)):
        res[which] = run_monte_carlo(ControllerSpec(target, str(directory)), setup, runs, seed,
                                     executor=executor, progress=step(which), envelope=envelope)
    rs, rf = res["scheduled"].runs, res["fixed"].runs
    ratio = [s["residual_pp_m"] / f["residual_pp_m"] for s, f in zip(rs, rf) if f["residual_pp_m"] > 0]
    fails = [s["run"] for s, f in zip(rs, rf)
             if s["residual_pp_m"] > (1.0 + CRITERION_MARGIN) * f["residual_pp_m"]]
    segments = {}
    for s, f in zip(rs, rf):
        g = segments.setdefault(str(s["segment"]), {"runs": 0, "scheduled": [], "fixed": []})
        g["runs"] += 1
        g["scheduled"].append(s["residual_pp_m"])
        g["fixed"].append(f["residual_pp_m"])
    fixed = ControllerSpec(target, str(fixed_dir)).load()
    sched = ControllerSpec(target, str(scheduled_dir)).load()
    common_s = max([int(fixed.min_safe_hold_ticks)]
                   + [int(g["min_safe_hold_ticks"]) for g in sched.schedule["segments"]]) * fixed.tick_s
    return {"runs": runs, "seed": seed,
            # a press shorter than a command's minimum safe hold is stretched by the firmware:
            # below common_hold_s the two controllers make different moves
            "fixed_release_s": _release_s(fixed, setup.hold_s), "common_hold_s": common_s,
            "envelope": {"hoisting_length_m": list(envelope.hoisting_length_m),
                         "offset_m": list(envelope.offset_m), "distribution": "uniform"},
            "hold_s": float(setup.hold_s),
            "scheduled": res["scheduled"].summary(), "fixed": res["fixed"].summary(),
            "ratio_scheduled_to_fixed": percentiles(ratio),
            "criterion_margin": CRITERION_MARGIN, "criterion_failures": len(fails),
            "criterion_failing_runs": fails[:50],
            "by_segment": {k: {"runs": g["runs"], "scheduled_p50_pp_m": float(np.median(g["scheduled"])),
                               "fixed_p50_pp_m": float(np.median(g["fixed"]))}
                           for k, g in sorted(segments.items(), key=lambda kv: int(kv[0]))},
            "draws": [{"run": s["run"], "length_m": s["length_m"], "offset_m": s["offset_m"],
                       "segment": s["segment"], "scheduled_pp_m": s["residual_pp_m"],
                       "fixed_pp_m": f["residual_pp_m"]} for s, f in zip(rs, rf)]}


def hoist_latch_cost(pair: Controllers, setup: Setup, hoist, hold_s: float | None = None,
                     memo: dict | None = None) -> dict:
    """What the latched segment costs when the hoist moves during the command.

    The scheduled controller latches the segment of ℓ at the press (ℓ(0) of ``hoist``) and runs
    that table to its end while the rope follows ``hoist`` (a
    :class:`~shapegen.dynamics.prescribed.RopeLength`, on the rope model ``setup.model``). Three
    controllers see the same hoisting move: the scheduled one latched at the press, the same
    firmware fed the final length instead (the segment that would match where the payload ends
    up), and the fixed full-envelope command; plus the latched segment with the rope held at
    ℓ(0) (no hoisting: the static reference).

    Returns
    -------
    dict
        ``press_length_m``, ``final_length_m``, ``latched_segment``, ``final_segment``,
        ``hold_s`` and the residuals ``latched_pp_m``, ``final_segment_pp_m``, ``fixed_pp_m``,
        ``static_latched_pp_m``.

    ``memo``: a dict shared by calls on one ``pair`` (the static reference of one press length
    is the same run for every hoist profile). Within a call and through ``memo`` a run the same
    as one already made (the same controller, hoist reading, setup and rope) is not repeated:
    at zero speed the hoisting move is the static one, and the final length's segment the
    latched one.
    """
    if setup.model == "multibody":
        from shapegen.errors import UserError
        raise UserError("model: hoisting during travel needs a rope model (masoud or masoud-articulated)", param="model")
    l0, l1 = float(hoist.length_m[0]), float(hoist.length_m[-1])
    common = max(setup.hold_s, pair.common_hold_ticks * pair.fixed.tick_s) if hold_s is None else float(hold_s)
    moving = replace(setup, crane=replace(setup.crane, hoisting_length_m=l0), hoist=hoist, hold_s=common)
    static = replace(moving, hoist=None)
    latched = pair.scheduled.set_hoist(l0)
    out = {"press_length_m": l0, "final_length_m": l1, "hold_s": common, "model": setup.model,
           "latched_segment": int(latched)}

    memo = {} if memo is None else memo

    def residual(role: str, s: Setup) -> float:
        # One run per plant batch: the rope model steps a batch on one grid holding every run's
        # piece boundaries, so batching these would move their residuals (by ~1e-5).
        controller = getattr(pair, role)
        rope = s.hoist if s.hoist is not None else RopeLength.constant(s.crane.hoisting_length_m)
        key = (role, getattr(controller, "hoist", None), replace(s, hoist=None),
               tuple(rope.t_s.tolist()), tuple(rope.length_m.tolist()))
        if key not in memo:
            memo[key] = float(_residuals([(controller, s)])[0].residual_pp_m)
        return memo[key]
    out["latched_pp_m"] = residual("scheduled", moving)
    out["static_latched_pp_m"] = residual("scheduled", static)
    out["final_segment"] = int(pair.scheduled.set_hoist(l1))
    out["final_segment_pp_m"] = residual("scheduled", moving)
    out["fixed_pp_m"] = residual("fixed", moving)
    pair.scheduled.set_hoist(l0)
    return out


def constant_speed_hoist(length_m: float, speed_m_s: float, duration_s: float):
    """ℓ(t) from ``length_m`` at ``speed_m_s`` (+ pays rope out, − hoists up) for ``duration_s``,
    then held: the simplest hoisting-during-travel profile (a zero speed is the static rope)."""
    from shapegen.dynamics.prescribed import RopeLength
    if speed_m_s == 0.0:
        return RopeLength.constant(length_m)
    return RopeLength(np.array([0.0, float(duration_s)]),
                      np.array([float(length_m), float(length_m) + float(speed_m_s) * float(duration_s)]))


def drive_residual_vibration(times_s, amplitudes, freqs_hz, drive, tail_s: float = 3.0) -> np.ndarray:
    """V of a command as the payload receives it through a speed drive: |∫ v̇ e^{−jωt} dt| / v_max
    of the drive's velocity response (:meth:`~emulator.plants.crane.SpeedDrive.profile`: pieces
    a = A + B e^{−(t − tᵢ)/τ} and velocity jumps, integrated in closed form) to the command's
    levels, for every frequency (undamped). An ideal drive gives the command's own V; a drive
    that cannot finish a pulse before the next toggle gives more."""
    t = np.asarray(times_s, float)
    levels = np.cumsum(np.asarray(amplitudes, float))
    prof = drive.profile(t, levels, float(t[-1]) + tail_s + drive.settle_s())
    t0 = prof.t0_s
    t1 = np.append(t0[1:], prof.t_end_s)
    w = 2 * np.pi * np.atleast_1d(np.asarray(freqs_hz, float))[:, None]
    e0, e1 = np.exp(-1j * w * t0), np.exp(-1j * w * t1)
    z = (prof.dv * e0).sum(axis=1)
    z += (prof.A * (e1 - e0) / (-1j * w)).sum(axis=1)
    if prof.inv_tau > 0:
        decay = np.exp(-(t1 - t0) * prof.inv_tau)
        z += (prof.B * (decay * e1 - e0) / (-(prof.inv_tau + 1j * w))).sum(axis=1)
    return np.abs(z) / drive.speed_m_s


#: Frequencies per band at which :func:`machine_check` evaluates V (the demo's table uses the same).
MACHINE_CHECK_POINTS = 41


def relay_shifted_times(times_s, amplitudes, operate_s: float = 0.0, release_s: float = 0.0) -> np.ndarray:
    """The command's edges as the drive's run input sees them: every switch-on ``operate_s``
    later, every switch-off ``release_s`` later (the relays' mean delays; a UM command's
    amplitudes are +1 on and -1 off). An interval the delays would close keeps 1 µs, so the
    edge order, and with it the levels, stay the command's."""
    t = np.asarray(times_s, float) + np.where(np.asarray(amplitudes, float) > 0, operate_s, release_s)
    for i in range(1, t.size):
        t[i] = max(t[i], t[i - 1] + 1e-6)
    return t


def machine_check(doc: dict, drive, vtol: float, operate_s: float = 0.0, release_s: float = 0.0,
                  points: int = MACHINE_CHECK_POINTS) -> dict:
    """Every table of a schedule (fallback first) as the payload receives it through the relays'
    mean delays and the speed drive: the worst V over each of its design bands
    (:func:`drive_residual_vibration` at ``points`` frequencies per band, undamped) and whether
    it keeps ``vtol``. The band design assumes velocity steps at the toggles; this says what a
    given machine makes of the result, without changing it."""
    def one(name: str, entry: dict) -> dict:
        t = [float(i["time_s"]) for i in entry["impulses"]]
        a = [float(i["amplitude"]) for i in entry["impulses"]]
        ts = relay_shifted_times(t, a, operate_s, release_s)
        worst = [float(np.max(drive_residual_vibration(ts, a, np.linspace(lo, hi, points), drive)))
                 for lo, hi in entry["bands_hz"]]
        ideal = [float(np.max(drive_residual_vibration(t, a, np.linspace(lo, hi, points), _IDEAL_DRIVE)))
                 for lo, hi in entry["bands_hz"]]
        iv = np.diff(t)
        return {"table": name, "hoisting_length_m": entry.get("hoisting_length_m"),
                "shortest_interval_s": float(iv.min()) if iv.size else None,
                "worst_v_per_band": worst, "velocity_step_v_per_band": ideal,
                "pass": bool(max(worst) <= vtol)}
    tables = [one("fallback", doc["fallback"])]
    tables += [one(f"segment {i}", s) for i, s in enumerate(doc["segments"], 1)]
    ramp_s = drive.speed_m_s / drive.accel_limit_m_s2 if np.isfinite(drive.accel_limit_m_s2) else 0.0
    def limit(v):       # JSON has no infinity: null = not limiting
        return float(v) if np.isfinite(v) else None
    return {"drive": {"speed_m_s": drive.speed_m_s, "accel_limit_m_s2": limit(drive.accel_limit_m_s2),
                      "bandwidth_hz": limit(drive.bandwidth_hz), "ramp_s": ramp_s, "settle_s": drive.settle_s()},
            "relay_operate_ms": 1e3 * operate_s, "relay_release_ms": 1e3 * release_s,
            "vtol": vtol, "points_per_band": points, "tables": tables,
            "failures": sum(not t["pass"] for t in tables)}


def _ideal_drive():
    from emulator.plants.crane import SpeedDrive
    return SpeedDrive(speed_m_s=1.0)


_IDEAL_DRIVE = _ideal_drive()
