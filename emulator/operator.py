"""The operator in the loop: joystick press/hold/release, reversal, mode switch, E-stop.

A script is a time-ordered list of input changes ``(time_s, input, level)`` over the controller's
four inputs (the core contract's ``sg_inputs_t``):

- ``joy_fwd`` / ``joy_rev`` — joystick forward / reverse held;
- ``shaped`` — mode switch (True = shaped, False = unshaped/direct);
- ``safety_ok`` — safety relay closed (False = E-stop).

Initial levels: joystick neutral, mode as given, safety closed. Times are seconds from the first
press (the emulation's origin). Scripts are built by the helpers below, scripted or random.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shapegen.errors import UserError

INPUTS = ("joy_fwd", "joy_rev", "shaped", "safety_ok")


@dataclass(frozen=True)
class OperatorScript:
    """Input changes of one emulation and the initial input levels."""

    events: tuple[tuple[float, str, bool], ...]
    initial: tuple[tuple[str, bool], ...] = (("joy_fwd", False), ("joy_rev", False),
                                             ("shaped", True), ("safety_ok", True))
    #: (press, release) instants of the simple maneuver this script is, if it is one (the
    #: ideal command is then the shaper's press/release superposition).
    simple_hold_s: float | None = None

    def __post_init__(self) -> None:
        for t, name, _lv in self.events:
            if name not in INPUTS:
                raise UserError(f"operator: unknown input {name!r} (one of {', '.join(INPUTS)})")
            if not math.isfinite(t):
                raise UserError(f"operator: event time must be finite, got {t!r}")
        times = [e[0] for e in self.events]
        if times != sorted(times):
            object.__setattr__(self, "events", tuple(sorted(self.events, key=lambda e: e[0])))

    @property
    def initial_levels(self) -> dict[str, bool]:
        return dict(self.initial)

    @property
    def end_s(self) -> float:
        return max((e[0] for e in self.events), default=0.0)

    def edges(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Changes of one input: (times, levels), redundant events dropped."""
        level = self.initial_levels[name]
        t_out, l_out = [], []
        for t, n, lv in self.events:
            if n == name and bool(lv) != level:
                level = bool(lv)
                t_out.append(t)
                l_out.append(level)
        return np.array(t_out, float), np.array(l_out, bool)

    def with_events(self, *extra: tuple[float, str, bool]) -> "OperatorScript":
        return OperatorScript(tuple(sorted(self.events + tuple(extra), key=lambda e: e[0])),
                              self.initial, None)


def press_hold_release(hold_s: float, direction: str = "fwd", shaped: bool = True) -> OperatorScript:
    """One press at t = 0 held ``hold_s`` seconds, then released (the ``emulate`` maneuver).

    An early release is simply a short ``hold_s``: the controller's documented early-release
    behaviour then decides what the output does.
    """
    if not (math.isfinite(hold_s) and hold_s > 0):
        raise UserError(f"hold_s: must be a positive finite number of seconds, got {hold_s!r}", param="hold_s")
    if direction not in ("fwd", "rev"):
        raise UserError(f"operator: direction must be 'fwd' or 'rev', got {direction!r}")
    joy = f"joy_{direction}"
    initial = (("joy_fwd", False), ("joy_rev", False), ("shaped", bool(shaped)), ("safety_ok", True))
    return OperatorScript(((0.0, joy, True), (float(hold_s), joy, False)), initial, float(hold_s))


def reversal(hold_s: float, gap_s: float, hold2_s: float, shaped: bool = True) -> OperatorScript:
    """Forward press/hold/release, a pause of ``gap_s``, then reverse press/hold/release.

    A short gap asks for a direction change before the trolley is at standstill; the controller's
    interlock and dead time decide when reverse motion may start.
    """
    fwd = press_hold_release(hold_s, "fwd", shaped)
    t2 = hold_s + gap_s
    return OperatorScript(fwd.events + ((t2, "joy_rev", True), (t2 + hold2_s, "joy_rev", False)),
                          fwd.initial, None)


def with_estop(script: OperatorScript, t_open_s: float, t_close_s: float | None = None) -> OperatorScript:
    """The safety relay opens at ``t_open_s`` (E-stop) and, optionally, closes again later."""
    extra = [(float(t_open_s), "safety_ok", False)]
    if t_close_s is not None:
        extra.append((float(t_close_s), "safety_ok", True))
    return script.with_events(*extra)


def with_mode_switch(script: OperatorScript, t_s: float, shaped: bool) -> OperatorScript:
    return script.with_events((float(t_s), "shaped", bool(shaped)))


@dataclass(frozen=True)
class RandomOperator:
    """A random operator: maneuvers with random holds, pauses, directions, early releases and
    occasional E-stops (for soak tests and Monte Carlo of operator behaviour)."""

    maneuvers: int = 3
    hold_s: tuple[float, float] = (2.0, 10.0)
    pause_s: tuple[float, float] = (0.5, 15.0)
    reverse_probability: float = 0.3
    early_release_probability: float = 0.2
    early_release_hold_s: tuple[float, float] = (0.05, 2.0)
    estop_probability: float = 0.05
    shaped: bool = True

    def draw(self, rng: np.random.Generator) -> OperatorScript:
        events: list[tuple[float, str, bool]] = []
        t = 0.0
        for _ in range(self.maneuvers):
            joy = "joy_rev" if rng.random() < self.reverse_probability else "joy_fwd"
            if rng.random() < self.early_release_probability:
                hold = rng.uniform(*self.early_release_hold_s)
            else:
                hold = rng.uniform(*self.hold_s)
            events += [(t, joy, True), (t + hold, joy, False)]
            if rng.random() < self.estop_probability:
                t_stop = t + rng.uniform(0.0, hold + 5.0)
                events += [(t_stop, "safety_ok", False), (t_stop + rng.uniform(0.5, 3.0), "safety_ok", True)]
            t += hold + rng.uniform(*self.pause_s)
        initial = (("joy_fwd", False), ("joy_rev", False), ("shaped", self.shaped), ("safety_ok", True))
        return OperatorScript(tuple(sorted(events, key=lambda e: e[0])), initial, None)
