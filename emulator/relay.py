"""The relay stage between the controller's outputs and the drive/motor.

An electromechanical relay turns a coil edge into a contact edge after the armature travel:

- **operate** (pick-up) delay t_op ~ N(mean, σ) truncated at 0, drawn per operation; a coil
  pulse shorter than the operate delay never closes the contact (the armature falls back);
- **release** (drop-out) delay t_rel ~ N(mean, σ) truncated at 0; a coil gap shorter than the
  release delay never opens the contact;
- **contact bounce**: after each make the contact re-opens ``bounce_count`` times within
  ``bounce_s`` (decreasing bounces, randomised); a bounce is not an operation;
- **minimum on/off times**: the datasheet's shortest contact on and off intervals the relay (and
  the load behind it) reproduces; shorter contact intervals are reported as violations by the
  caller (:mod:`emulator.run`), they are not silently repaired here;
- **operations**: one per make (relays wear out by operations; the count is reported).

Direction relays carry an electrical **interlock**: each coil is wired through the normally-
closed auxiliary contact of the other relay, so a direction coil can only energise once the other
relay's armature has dropped out. The pair is therefore simulated jointly, event by event.

Edges are few (tens per maneuver), so this is an exact event-driven simulation in plain Python.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from shapegen.errors import UserError


@dataclass(frozen=True)
class RelayModel:
    """One relay's timing. All times in seconds."""

    operate_s: float = 0.0
    operate_spread_s: float = 0.0
    release_s: float = 0.0
    release_spread_s: float = 0.0
    bounce_count: int = 0
    bounce_s: float = 0.0
    min_on_s: float = 0.0
    min_off_s: float = 0.0

    OPTIONS = {"operate_s": "--relay-operate-ms", "release_s": "--relay-release-ms"}

    def __post_init__(self) -> None:
        for name in ("operate_s", "operate_spread_s", "release_s", "release_spread_s", "bounce_s",
                     "min_on_s", "min_off_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                option = self.OPTIONS.get(name, f"relay.{name}")
                raise UserError(f"{option}: a delay must be a non-negative finite number, got {v!r}")
        if not (isinstance(self.bounce_count, int) and self.bounce_count >= 0):
            raise UserError(f"relay.bounce_count: must be a non-negative integer, got {self.bounce_count!r}")

    @property
    def is_ideal(self) -> bool:
        return (self.operate_s == self.release_s == self.operate_spread_s == self.release_spread_s
                == 0 and self.bounce_count == 0)

    def draw_operate(self, rng: np.random.Generator) -> float:
        return _truncated(rng, self.operate_s, self.operate_spread_s)

    def draw_release(self, rng: np.random.Generator) -> float:
        return _truncated(rng, self.release_s, self.release_spread_s)

    def bounce_edges(self, t_make: float, rng: np.random.Generator) -> list[tuple[float, bool]]:
        """Open/close edges of the bounces after a make at ``t_make`` (excluding the make).

        Bounce k (of n) opens for a time ∝ 2^(−k) and closes again; the n bounces fill
        ``bounce_s``. Each bounce is jittered by ±25 % so no two makes look alike.
        """
        n = self.bounce_count
        if n == 0 or self.bounce_s == 0:
            return []
        weights = 0.5 ** np.arange(n) * rng.uniform(0.75, 1.25, n)
        spans = self.bounce_s * weights / weights.sum()      # closed + open period of each bounce
        out, t = [], t_make
        for span in spans:
            out.append((t + 0.5 * span, False))              # contact lifts off
            out.append((t + span, True))                     # and lands again
            t += span
        return out


def _truncated(rng: np.random.Generator, mean: float, spread: float) -> float:
    if spread == 0:
        return mean
    return max(0.0, float(rng.normal(mean, spread)))


@dataclass
class ContactTrace:
    """A relay's contact: edge times and levels (including bounce), and the operations."""

    times_s: np.ndarray
    levels: np.ndarray
    operations: int
    coil_times_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    coil_levels: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))

    def level_at(self, t_s) -> np.ndarray:
        """Contact level (right-continuous) at the query times; open before the first edge."""
        idx = np.searchsorted(self.times_s, np.asarray(t_s, float), side="right") - 1
        lv = np.concatenate([[False], self.levels.astype(bool)])
        return lv[idx + 1]


class _RelayState:
    """Armature state machine of one relay inside the joint event simulation."""

    def __init__(self, model: RelayModel):
        self.m = model
        self.coil = False
        self.contact = False        # main contact (after the armature moved; ignores bounce)
        self.pending: tuple[int, bool] | None = None   # (generation, target level)
        self.gen = 0
        self.edges: list[tuple[float, bool]] = []
        self.coil_edges: list[tuple[float, bool]] = []
        self.operations = 0


def simulate_relays(commands: dict[str, tuple[np.ndarray, np.ndarray]], models: dict[str, RelayModel],
                    rng: np.random.Generator, interlock: tuple[str, str] | None = None
                    ) -> dict[str, ContactTrace]:
    """Contact traces of relays driven by controller outputs.

    Parameters
    ----------
    commands : name → (edge times, levels) of the controller output driving that relay's coil
        (all outputs start low).
    models : name → relay timing.
    rng : random generator for the spreads and bounce.
    interlock : a pair of names whose coils are each wired through the other's NC contact.
    """
    relays = {name: _RelayState(models[name]) for name in commands}
    partner = {}
    if interlock is not None:
        a, b = interlock
        partner = {a: b, b: a}
    heap: list[tuple[float, int, int, str, str, bool, int]] = []
    seq = 0
    for name, (times, levels) in commands.items():
        for t, lv in zip(np.asarray(times, float), np.asarray(levels).astype(bool)):
            # Commands before armature events at the same instant (priority 0 < 1).
            heap.append((float(t), 0, seq, "cmd", name, bool(lv), 0))
            seq += 1
    heapq.heapify(heap)
    cmd = {name: False for name in commands}

    def coil_should_be(name: str) -> bool:
        other = partner.get(name)
        return cmd[name] and not (other is not None and relays[other].contact)

    def update_coil(name: str, t: float) -> None:
        nonlocal seq
        r = relays[name]
        want = coil_should_be(name)
        if want == r.coil:
            return
        r.coil = want
        r.coil_edges.append((t, want))
        r.gen += 1                       # any pending armature movement is overtaken
        if want != r.contact:
            delay = r.m.draw_operate(rng) if want else r.m.draw_release(rng)
            r.pending = (r.gen, want)
            heapq.heappush(heap, (t + delay, 1, seq, "arm", name, want, r.gen))
            seq += 1
        else:
            r.pending = None             # coil back before the armature moved: swallowed

    while heap:
        t, _, _, kind, name, level, gen = heapq.heappop(heap)
        r = relays[name]
        if kind == "cmd":
            cmd[name] = level
            update_coil(name, t)
            continue
        if r.pending is None or r.pending[0] != gen:
            continue                     # stale: the coil changed again first
        r.pending = None
        r.contact = level
        r.edges.append((t, level))
        if level:
            r.operations += 1
            r.edges.extend(r.m.bounce_edges(t, rng))
        other = partner.get(name)
        if other is not None:
            update_coil(other, t)        # the NC auxiliary contact just changed

    out = {}
    for name, r in relays.items():
        e = sorted(r.edges, key=lambda x: x[0])
        ce = r.coil_edges
        out[name] = ContactTrace(np.array([x[0] for x in e]), np.array([x[1] for x in e], dtype=bool),
                                 r.operations, np.array([x[0] for x in ce]),
                                 np.array([x[1] for x in ce], dtype=bool))
    return out


def drive_level(traces: dict[str, ContactTrace], run: str = "run", fwd: str = "dir_fwd",
                rev: str = "dir_rev") -> tuple[np.ndarray, np.ndarray]:
    """The signed command the load sees: run · (fwd − rev) ∈ {−1, 0, 1}, as edges.

    Both direction contacts closed (impossible with the interlock, but a broken model must not
    hide it) counts as 0: the changeover wiring then shorts the motor.
    Returns (times, levels) with levels the value from each time on; starts at 0.
    """
    names = [n for n in (run, fwd, rev) if n in traces]
    times = np.unique(np.concatenate([traces[n].times_s for n in names] + [np.empty(0)]))
    if times.size == 0:
        return np.empty(0), np.empty(0)
    run_l = traces[run].level_at(times) if run in traces else np.ones(times.size, bool)
    f = traces[fwd].level_at(times) if fwd in traces else np.ones(times.size, bool)
    r = traces[rev].level_at(times) if rev in traces else np.zeros(times.size, bool)
    level = run_l.astype(float) * (f.astype(float) - r.astype(float))
    keep = np.concatenate([[level[0] != 0.0], np.diff(level) != 0])
    return times[keep], level[keep]
