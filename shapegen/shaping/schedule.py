"""Hoist-length-scheduled commands: one band-guaranteed UM command per hoisting-length segment.

The global sway mode f₁ depends mostly on the hoisting length ℓ, and a quay crane knows ℓ (the
hoist drive's absolute encoder). Splitting the ℓ range into segments lets each segment's command
cover only that segment's f₁ band (and its f₂ band), at the same guarantee V ≤ Vtol, so the
command — and every move — gets shorter. The full-envelope command stays in the schedule as the
fallback for a missing, stale or out-of-range hoist reading.

Each segment's bands are the linear model's modes over ℓ ∈ [lo − Δℓ, hi + Δℓ] × the whole R
range, where Δℓ = ``max_hoist_speed_m_s`` × the maneuver time (the hoisting the crane can do
while one command runs: the segment is latched at the press), then widened by
``band_margin_pct``. A given count splits the range into segments of equal f₁ ratio
(f₁ ≈ √(g/ℓ)/2π, so a geometric split of ℓ): every segment then asks the same relative f₁
width of its command. ``segments="auto"`` designs the geometric split of 1 … ``max_segments``
segments, moves the boundaries of the largest counts to shorten the worst segment
(:func:`minimax_boundaries`: the duration is not a function of the f₁ ratio alone — the band's
position against the fixed command's zeros matters under the dominance cap, and f₂ and R do
too), splits the widest segment of the partition with the shortest worst while tables are left
(:func:`split_for_mean`: a lower mean, the same worst) and keeps the fewest segments whose worst
and mean durations are within 1 % of the best.

Each segment's command also keeps V ≤ V_fixed + floor in its f₁ band, V_fixed being the fixed
full-envelope command's (the fallback's) V at the same frequency (``dominance``). Without it a
segment command spends its whole Vtol where the fixed command happens to sit far below it —
at ℓ ≈ 25 m the fixed command has a zero of V — and the crane then sways more with the shorter
command than with the longer one (issue 15's criterion: no configuration worse by > 10 %).

A schedule document (``"format": "shapegen.schedule/1"``) holds the envelope, the model, the
fallback and the segments, each segment a shaper document plus its ℓ interval and bands.
"""

from __future__ import annotations

import math
import os
from typing import Any, Callable, Sequence

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.dynamics.linear import frequencies_hz
from shapegen.errors import UserError
from shapegen.shaping.document import is_unity_magnitude, shaper_document

SCHEDULE_FORMAT = "shapegen.schedule/1"
GRID_POINTS = 17            # ℓ and R points per segment for its band (the linear model is exact
                            # and monotone enough that the corners dominate; 17 catches curvature)
AUTO_SAVING_MIN = 0.01      # one more segment must shorten the worst duration by ≥ 1 %
BOUNDARY_TOL_M = 1e-6       # contiguity tolerance of a hand-edited schedule
#: Each segment's command keeps V ≤ ratio·V_fallback + floor in its bands (see design_schedule).
DOMINANCE = (1.0, 0.0002)
GEOMETRIC = "equal f1 ratio (geometric in hoisting length)"
MINIMAX = "minimax (moved from the geometric split to equalise neighbouring durations)"
BOUNDARY_ROUNDS = 4         # auto: boundary moves per segment count (a bound: the search is a count)
MOVED_COUNTS = 2            # auto: the counts whose boundaries are moved (the largest that fit)
BISECTION_STEPS = 2         # pairs of designs per move (a halving, then a secant step)
BOUNDARY_DECIMALS = 3       # moved boundaries in whole millimetres (readable, and the same key twice)
DURATION_TOL_S = 1e-4       # a move must shorten the pair's worst by more than this
SPLIT_TRIES = 2             # auto: the widest segments tried per split (split_for_mean)
SPLIT = ("split (the partition with the shortest worst, its widest segments halved in f1 ratio: "
         "lower mean, same worst)")


def segment_bands_hz(base: CraneParameters, length_range_m: Sequence[float],
                     offset_range_m: Sequence[float], band_margin_pct: float = 0.0) -> list[list[float]]:
    """The f₁ and f₂ bands (Hz) of the linear model over an (ℓ, R) rectangle, widened.

    Parameters
    ----------
    base : CraneParameters
        Masses, container size and g of the crane (its ℓ and R are ignored).
    length_range_m, offset_range_m : (lo, hi)
        The hoisting-length and offset intervals (m).
    band_margin_pct : float
        Each band is widened by this percentage of its centre frequency on both sides.

    Returns
    -------
    list of [lo_hz, hi_hz]
        ``[[f1_lo, f1_hi], [f2_lo, f2_hi]]``.
    """
    L = np.linspace(float(length_range_m[0]), float(length_range_m[1]), GRID_POINTS)
    R = np.linspace(float(offset_range_m[0]), float(offset_range_m[1]), GRID_POINTS)
    LL, RR = np.meshgrid(L, R, indexing="ij")
    f1, f2 = frequencies_hz(LL, RR, base.mu, base.container_height_m, base.container_width_m, base.g)
    bands = []
    for f in (f1, f2):
        lo, hi = float(np.min(f)), float(np.max(f))
        pad = 0.5 * (lo + hi) * band_margin_pct / 100.0
        bands.append([lo - pad, hi + pad])
    return bands


def segment_boundaries_m(length_range_m: Sequence[float], segments: int) -> list[float]:
    """Boundaries that split [ℓ_min, ℓ_max] into ``segments`` pieces of equal f₁ ratio.

    Parameters
    ----------
    length_range_m : (lo, hi)
        The envelope's hoisting-length range (m).
    segments : int
        Number of segments, ≥ 1.

    Returns
    -------
    list of float
        ``segments + 1`` increasing lengths from ℓ_min to ℓ_max (m).
    """
    lo, hi = float(length_range_m[0]), float(length_range_m[1])
    # f₁ ∝ 1/√ℓ, so a geometric split of ℓ is a geometric split of f₁: every segment's f₁ band
    # has the same hi/lo ratio, the figure a command's duration-for-a-guarantee depends on.
    edges = np.geomspace(lo, hi, segments + 1)
    edges[0], edges[-1] = lo, hi
    return [float(x) for x in edges]


def _segment_entry(lo_m, hi_m, design_range, bands, result, vtol) -> dict:
    t, a, report = result
    doc = shaper_document(t, a, bands_hz=bands, worst_v_per_band=report["worst_v_per_band"],
                          design={"mode": "band", "bands_hz": bands, "vtol": vtol})
    entry = {"hoisting_length_m": [lo_m, hi_m], "design_length_m": list(design_range),
             "bands_hz": bands, "impulses": doc["impulses"], "duration_s": doc["duration_s"],
             "toggles": len(doc["impulses"]), "min_interval_s": doc["min_interval_s"],
             "unity_magnitude": doc["unity_magnitude"],
             "worst_v_per_band": report["worst_v_per_band"]}
    if "quantisation" in report:
        entry["quantisation"] = report["quantisation"]
    if "reference" in report:
        entry["fallback_dominance"] = report["reference"]
    return entry


def _design_in_worker(job):
    """One segment's band design in a worker process (module level: it is pickled by name)."""
    kwargs, cache = job
    from shapegen.shaping.banddesign import design_band_command
    return design_band_command(cache=cache, **kwargs)


class _SegmentDesigner:
    """Segment designs by ℓ interval: remembered for the call, looked up in the user's store,
    and the rest of each batch computed — in worker processes when there are several.

    Every design is a function of its inputs only (one BLAS thread, a seed count, never a time),
    and a batch's results are taken in the order asked, so the search that asks for them takes
    the same path with 1 worker or 2.
    """

    def __init__(self, design_fn, cache, workers, common, say):
        self.design_fn, self.cache, self.workers = design_fn, cache, max(1, int(workers))
        self.common, self.say = common, say
        self.memo: dict = {}
        self.pool = None

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()
            self.pool = None

    def design(self, jobs: list[tuple[tuple, Any, str]]) -> list:
        """``jobs``: (bands, reference or None, label); returns each job's (times, amps, report)."""
        keys = [(tuple(round(x, 9) for b in bands for x in b), ref) for bands, ref, _ in jobs]
        todo = []
        for key, (bands, ref, label) in zip(keys, jobs):
            if key in self.memo or any(key == k for k, _, _ in todo):
                continue
            kwargs = {"bands_hz": [list(b) for b in bands], **self.common}
            if ref is not None:
                kwargs["reference"] = ref
            if self.design_fn is None and self.cache:
                from shapegen.shaping.banddesign import load_stored_band_command
                hit = load_stored_band_command(**kwargs)
                if hit is not None:
                    self.memo[key] = hit
                    continue
            todo.append((key, kwargs, label))
        for _, _, label in todo:
            self.say(label)
        if len(todo) > 1 and self.workers > 1 and self.design_fn is None:
            if self.pool is None:
                from concurrent.futures import ProcessPoolExecutor
                self.pool = ProcessPoolExecutor(max_workers=self.workers)
            results = list(self.pool.map(_design_in_worker, [(kw, self.cache) for _, kw, _ in todo]))
        else:
            results = [self._here(kw) for _, kw, _ in todo]
        for (key, _, _), res in zip(todo, results):
            self.memo[key] = res
        return [self.memo[k] for k in keys]

    def _here(self, kw):
        if self.design_fn is None:
            return _design_in_worker((kw, self.cache))
        kw = dict(kw)
        bands = kw.pop("bands_hz")
        kw = {k: v for k, v in kw.items() if k in ("damping", "tick_s", "reference")}
        return self.design_fn(bands, self.common["vtol"], self.common["min_interval_s"], **kw)


def design_schedule(base: CraneParameters, length_range_m, offset_range_m, vtol: float,
                    min_interval_s: float, segments: int | str = "auto", max_segments: int = 6,
                    max_total_toggles: int | None = None, max_hoist_speed_m_s: float = 0.0,
                    maneuver_time_s: float = 8.0, band_margin_pct: float = 0.0, damping: float = 0.0,
                    tick_s: float | None = None, progress: Callable[[str], None] | None = None,
                    design_fn: Callable | None = None,
                    dominance: tuple[float, float] | None = DOMINANCE, cache: bool = False,
                    workers: int | None = None, boundary_rounds: int = BOUNDARY_ROUNDS) -> dict:
    """A hoist-length schedule of band-guaranteed UM commands, with the full-envelope fallback.

    Parameters
    ----------
    base : CraneParameters
        The crane's masses, container and g.
    length_range_m, offset_range_m : (lo, hi)
        The operating envelope (m).
    vtol : float
        Residual vibration every command guarantees in its bands (fraction).
    min_interval_s : float
        Shortest interval between toggles (s).
    segments : int or "auto"
        Number of segments (boundaries of equal f₁ ratio), or ``"auto"``: choose the count
        (1 … ``max_segments``) and move the boundaries to shorten the worst segment
        (:func:`minimax_boundaries`), split for the mean (:func:`split_for_mean`); the fewest
        segments whose worst and mean durations are within 1 % of the best.
    max_segments : int
        Upper bound of ``auto``.
    max_total_toggles : int, optional
        The target's table capacity: the toggles of all segments plus the fallback must fit.
    max_hoist_speed_m_s : float
        Hoisting speed the crane may use while a command runs; widens each segment's ℓ range.
    maneuver_time_s : float
        Press-to-release time of a typical move (distance / speed), s; with the command duration
        it bounds how far ℓ can move while one (latched) command runs.
    band_margin_pct : float
        Widening of every band (percent of its centre).
    damping : float
        Damping ratio ζ of the modes.
    tick_s : float, optional
        Controller tick: commands designed on the grid and V checked after quantisation.
    dominance : (ratio, floor) or None
        Each segment's command also keeps V(f) ≤ ratio·V_fallback(f) + floor everywhere in its
        bands (:class:`~shapegen.shaping.banddesign.ReferenceCap`): the scheduled command never
        leaves more residual than the fixed one would at the same configuration. None: Vtol only.
    cache : bool
        Keep every segment's design in the user's cache directory (``design_band_command``'s
        ``cache``; ignored with a ``design_fn``): the same schedule is then looked up, not searched.
    workers : int, optional
        Processes for the designs of one search step that are not in the store (default: both
        cores, at most 2). The schedule is the same for any count.
    boundary_rounds : int
        ``auto``: boundary moves tried per segment count (each a bisection of one boundary,
        :data:`BISECTION_STEPS` pairs of designs); 0 keeps the geometric split (no moves and
        no split for the mean).

    Returns
    -------
    dict
        The ``shapegen.schedule/1`` document (without the file-level provenance).
    """
    lo_env, hi_env = float(length_range_m[0]), float(length_range_m[1])
    if not (0 < lo_env < hi_env and math.isfinite(hi_env)):
        raise UserError(f"hoisting_length_m: need 0 < min < max, got {list(length_range_m)}")
    if segments == "auto" and (int(max_segments) != max_segments or max_segments < 1):
        raise UserError(f"max_segments: need a whole number ≥ 1, got {max_segments!r}")
    if segments != "auto" and (isinstance(segments, str) or int(segments) != segments or segments < 1):
        raise UserError(f"segments: need a whole number ≥ 1 or 'auto', got {segments!r}")
    if int(boundary_rounds) != boundary_rounds or boundary_rounds < 0:
        raise UserError(f"boundary_rounds: need a whole number ≥ 0, got {boundary_rounds!r}")
    if workers is None:
        workers = max(1, min(2, os.cpu_count() or 1))
    say = progress or (lambda _msg: None)
    common = {"vtol": vtol, "min_interval_s": min_interval_s, "damping": damping, "tick_s": tick_s}
    designer = _SegmentDesigner(design_fn, cache, workers, common, say)
    try:
        return _design_schedule(designer, base, (lo_env, hi_env), offset_range_m, vtol, min_interval_s,
                                segments, int(max_segments), max_total_toggles, max_hoist_speed_m_s,
                                maneuver_time_s, band_margin_pct, damping, tick_s, dominance,
                                int(boundary_rounds))
    finally:
        designer.close()


def schedule_stored(base: CraneParameters, length_range_m, offset_range_m, vtol: float, min_interval_s: float,
                    band_margin_pct: float = 0.0, damping: float = 0.0, tick_s: float | None = None,
                    **_design_kw) -> bool:
    """Whether :func:`design_schedule` ``(cache=True)`` with these arguments finds its first
    design, the full-envelope fallback, in the result store (the other keywords of
    design_schedule are accepted and do not change that design). False for inputs it refuses."""
    try:
        from shapegen.shaping.banddesign import band_command_stored
        env = (float(length_range_m[0]), float(length_range_m[1]))
        return band_command_stored(segment_bands_hz(base, env, offset_range_m, band_margin_pct), vtol,
                                   min_interval_s, damping=damping, tick_s=tick_s)
    except UserError:
        return False


def _design_schedule(designer, base, env, offset_range_m, vtol, min_interval_s, segments, max_segments,
                     max_total_toggles, max_hoist_speed_m_s, maneuver_time_s, band_margin_pct, damping,
                     tick_s, dominance, boundary_rounds) -> dict:
    lo_env, hi_env = env
    fallback_bands = segment_bands_hz(base, env, offset_range_m, band_margin_pct)
    fb, = designer.design([(fallback_bands, None, "fallback: the full envelope")])
    fallback = _segment_entry(lo_env, hi_env, env, fallback_bands, fb, vtol)
    fb_times, fb_amps = tuple(float(x) for x in fb[0]), tuple(float(x) for x in fb[1])
    # ℓ can move by this much while one latched command runs (press → end of the release transition)
    dl = max_hoist_speed_m_s * (maneuver_time_s + fallback["duration_s"])

    def job(lo, hi, label):
        design_range = (max(lo_env, lo - dl), min(hi_env, hi + dl))
        bands = segment_bands_hz(base, design_range, offset_range_m, band_margin_pct)
        reference = None
        if dominance is not None:
            from shapegen.shaping.banddesign import ReferenceCap
            # f₁'s band only: the pendular mode carries the residual sway (its share of
            # the container's sway is ≥ 97 % at every configuration of the default crane);
            # f₂ keeps the plain Vtol.
            reference = ReferenceCap(fb_times, fb_amps, float(dominance[0]), float(dominance[1]),
                                     within_hz=(tuple(bands[0]),))
        return (bands, reference, label), design_range

    def segments_of(plans: list[list[float]], what: str) -> list[list[dict]]:
        """Each plan's (a list of edges) segment entries, all their designs as one batch."""
        jobs, ranges = [], []
        for edges in plans:
            n = len(edges) - 1
            for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
                j, rng = job(lo, hi, f"{what}, {n} segment{'s' if n > 1 else ''}: "
                                     f"segment {i + 1}/{n}, ℓ {lo:.2f}-{hi:.2f} m")
                jobs.append(j)
                ranges.append((lo, hi, rng))
        results = iter(zip(designer.design(jobs), jobs, ranges))
        out = []
        for edges in plans:
            segs = []
            for _ in range(len(edges) - 1):
                res, (bands, _, _), (lo, hi, rng) = next(results)
                segs.append(_segment_entry(lo, hi, rng, bands, res, vtol))
            out.append(segs)
        return out

    def summary(segs: list[dict], how: str) -> dict:
        toggles = int(sum(s["toggles"] for s in segs) + fallback["toggles"])
        return {"segments": len(segs), "worst_duration_s": max(float(s["duration_s"]) for s in segs),
                "mean_duration_s": _mean_duration_s(segs),
                "toggles": toggles,
                "fits": max_total_toggles is None or toggles <= max_total_toggles,
                "boundaries": how,
                "boundaries_m": edges_m(segs)}

    pareto = []
    how = GEOMETRIC
    if segments == "auto":
        counts = range(1, max_segments + 1)

        def geometric():
            if max_total_toggles is None:   # every count in one batch: both workers busy
                yield from segments_of([segment_boundaries_m(env, n) for n in counts], "geometric split")
            else:                           # count by count: the loop's break ends the designs too
                for n in counts:
                    yield from segments_of([segment_boundaries_m(env, n)], "geometric split")
        plans = []              # (row, segments) of every partition tried
        for segs in geometric():
            row = summary(segs, GEOMETRIC)
            pareto.append(row)
            if not row["fits"]:
                break
            plans.append((row, segs))
        # Boundaries moved for the largest count that fits and the next smaller one (fewer
        # segments only lengthen the mean), the second only while the first is the one chosen.
        for start_row, start in sorted(plans, key=lambda p: -p[0]["segments"])[:MOVED_COUNTS]:
            n = start_row["segments"]
            if n < 2 or boundary_rounds == 0:
                break
            segs = minimax_boundaries(start, lambda p: segments_of(p, "moving boundaries"),
                                      boundary_rounds)
            row = summary(segs, MINIMAX)
            if not (row["fits"] and row["worst_duration_s"] < start_row["worst_duration_s"]):
                # The worst segment is as short as any that holds its part of the envelope:
                # fewer segments could only match it, at a longer mean.
                break
            pareto.append(row)
            plans.append((row, segs))
            if _choose(plans)[0]["segments"] != n:
                break
        # The shortest worst segment is often reached with fewer segments than the tables
        # allow (their boundaries moved towards it, one segment left wide): split for the mean.
        row0, segs0 = min(plans, key=lambda p: (p[0]["worst_duration_s"], p[0]["segments"]))
        if row0["segments"] < max_segments and boundary_rounds > 0:
            segs = split_for_mean(segs0, lambda p: segments_of(p, "splitting for the mean"), max_segments)
            row = summary(segs, SPLIT)
            if len(segs) > len(segs0) and row["fits"]:
                pareto.append(row)
                plans.append((row, segs))
        chosen_row, chosen = _choose(plans)
        how = chosen_row["boundaries"]
    else:
        n = int(segments)
        chosen, = segments_of([segment_boundaries_m(env, n)], "geometric split")
        chosen_row = summary(chosen, GEOMETRIC)
        pareto.append(chosen_row)
        if not chosen_row["fits"]:
            raise UserError(f"segments: {n} segments need {chosen_row['toggles']} toggles with the "
                            f"fallback; the target holds {max_total_toggles}")
    return {"format": SCHEDULE_FORMAT,
            "envelope": {"hoisting_length_m": [lo_env, hi_env],
                         "offset_m": [float(offset_range_m[0]), float(offset_range_m[1])]},
            "model": "linear",
            "design": {"vtol": vtol, "min_interval_s": min_interval_s, "damping": damping,
                       "band_margin_pct": band_margin_pct, "max_hoist_speed_m_s": max_hoist_speed_m_s,
                       "maneuver_time_s": maneuver_time_s, "hoist_widening_m": dl,
                       "tick_s": tick_s, "boundaries": how,
                       "fallback_dominance": None if dominance is None else
                       {"ratio": float(dominance[0]), "floor": float(dominance[1])}},
            "fallback": fallback,
            "segments": chosen,
            "worst_duration_s": chosen_row["worst_duration_s"],
            "mean_duration_s": chosen_row["mean_duration_s"],
            "saving_vs_fallback_pct": {
                "worst": 100.0 * (1 - chosen_row["worst_duration_s"] / fallback["duration_s"]),
                "mean": 100.0 * (1 - chosen_row["mean_duration_s"] / fallback["duration_s"])},
            "pareto": pareto}


def _choose(plans: list[tuple[dict, list]]) -> tuple[dict, list]:
    """The partition auto keeps: of those whose worst duration is within AUTO_SAVING_MIN of the
    best and whose mean is within it of the best mean among those, the fewest segments (then
    the shortest worst, then the shortest mean). One more table must shorten the worst or the
    mean move by ≥ 1 %; with the dominance cap the worst segment is often nearly the same at
    several counts, while the mean still falls."""
    worst = min(r["worst_duration_s"] for r, _ in plans)
    near = [p for p in plans if p[0]["worst_duration_s"] <= worst * (1 + AUTO_SAVING_MIN)]
    mean = min(r["mean_duration_s"] for r, _ in near)
    return min((p for p in near if p[0]["mean_duration_s"] <= mean * (1 + AUTO_SAVING_MIN)),
               key=lambda p: (p[0]["segments"], p[0]["worst_duration_s"], p[0]["mean_duration_s"]))


def edges_m(segs: list[dict]) -> list[float]:
    """The boundaries of contiguous segment entries, the envelope's ends included."""
    return [segs[0]["hoisting_length_m"][0]] + [s["hoisting_length_m"][1] for s in segs]


def _secant(x0, g0, x1, g1, limit):
    """Where the line through (x0, g0), (x1, g1) crosses zero, kept between x0 and ``limit``."""
    x = x1 - g1 * (x1 - x0) / (g1 - g0) if g1 != g0 else limit
    lo, hi = min(x0, limit), max(x0, limit)
    return min(max(x, lo), hi)


def minimax_boundaries(segs: list[dict], design: Callable[[list[list[float]]], list[list[dict]]],
                       rounds: int = BOUNDARY_ROUNDS) -> list[dict]:
    """Move the boundaries of a partition to shorten its worst segment.

    Each round takes the worst segment and the boundary it shares with its shorter neighbour,
    and bisects that boundary's position (in ln ℓ, between where it is and the worst segment's
    middle) for where the two durations cross: a segment's duration grows with its band, so
    shrinking the worst one shortens it and lengthens the neighbour, and the minimax partition
    has neighbours of equal duration. Every bisection step designs the two changed segments
    (one batch: two workers). The best position seen is kept; a boundary that cannot lower the
    pair's worst (the worst segment's duration set by a feature of its band that any segment
    holding it pays, e.g. the fixed command's zero of V under the dominance cap) is not tried
    again until a neighbouring boundary moves. Stops after ``rounds`` rounds or when neither
    boundary of the worst segment can move.

    Parameters
    ----------
    segs : list of segment entries
        The starting partition (contiguous).
    design : callable
        ``design([edges, ...])`` → the segment entries of each list of edges.
    rounds : int
        Upper bound of boundary moves.

    Returns
    -------
    list of segment entries
        The partition found (``segs`` itself if no move shortened its worst segment).
    """
    segs = list(segs)
    stuck: set[int] = set()            # boundary b sits between segments b − 1 and b
    for _ in range(rounds):
        durs = [s["duration_s"] for s in segs]
        k = int(np.argmax(durs))
        choices = [b for b in (k, k + 1) if 0 < b < len(segs) and b not in stuck]
        if not choices:
            break
        # the boundary shared with the shorter neighbour (it has the most room to grow)
        b = min(choices, key=lambda b: (durs[b - 1] if b == k else durs[b], b))
        j = b - 1 if b == k else b                      # the neighbour that grows
        edges = edges_m(segs)
        x0 = math.log(edges[b])
        far = 0.5 * (math.log(edges[k]) + math.log(edges[k + 1]))   # the worst segment's middle
        best = (durs[k], None)        # (the longer of the pair, their segments) of the best position
        near, g_near = x0, durs[k] - durs[j]      # g: worst minus neighbour, > 0 where it starts
        x = 0.5 * (near + far)
        for _step in range(BISECTION_STEPS):
            pos = round(math.exp(x), BOUNDARY_DECIMALS)
            if not edges[b - 1] < pos < edges[b + 1] or pos == edges[b]:
                break
            new, = design([edges[:b] + [pos] + edges[b + 1:]])
            pair = max(new[k]["duration_s"], new[j]["duration_s"])
            if pair < best[0] - DURATION_TOL_S:
                best = (pair, new)
            if new[k]["duration_s"] >= durs[k] - DURATION_TOL_S:
                break           # shrinking did not shorten it: its length is set by what it still holds
            g = new[k]["duration_s"] - new[j]["duration_s"]
            if g > 0:           # the worst segment still the longer: the crossing lies further in
                x_next = _secant(near, g_near, x, g, far) if g < g_near else 0.5 * (x + far)
                near, g_near = x, g
            else:               # crossed: between the last point short of it and this one
                far = x
                x_next = _secant(near, g_near, x, g, x)
            x = x_next
        if best[1] is None:
            stuck.add(b)
            continue
        segs = best[1]
        stuck.discard(b - 1)
        stuck.discard(b + 1)
    return segs


def _mean_duration_s(segs: list[dict]) -> float:
    """Over the envelope: each segment's duration weighted by its share of the ℓ range."""
    spans = [s["hoisting_length_m"][1] - s["hoisting_length_m"][0] for s in segs]
    return sum(s["duration_s"] * w for s, w in zip(segs, spans)) / sum(spans)


def split_for_mean(segs: list[dict], design: Callable[[list[list[float]]], list[list[dict]]],
                   max_segments: int, tries: int = SPLIT_TRIES) -> list[dict]:
    """Split segments of a partition, while tables are left, to lower its mean duration.

    Each step tries the ``tries`` widest segments (in metres: the mean weighs each segment by
    its share of the ℓ range) and keeps the first split at the geometric middle (equal f₁
    ratio) whose two halves are no longer than the partition's worst segment and that lowers
    the mean: the worst stays what it was, the moves of the split part get shorter.

    Parameters
    ----------
    segs : list of segment entries
        The starting partition (contiguous).
    design : callable
        ``design([edges, ...])`` → the segment entries of each list of edges.
    max_segments : int
        Upper bound of the count.
    tries : int
        Splits tried per step.

    Returns
    -------
    list of segment entries
        The partition found (``segs`` itself if no split helped).
    """
    segs = list(segs)
    worst = max(s["duration_s"] for s in segs)
    while len(segs) < max_segments:
        edges = edges_m(segs)
        order = sorted(range(len(segs)), key=lambda i: (edges[i] - edges[i + 1], i))
        for i in order[:tries]:
            mid = round(math.sqrt(edges[i] * edges[i + 1]), BOUNDARY_DECIMALS)
            if not edges[i] < mid < edges[i + 1]:
                continue
            new, = design([edges[:i + 1] + [mid] + edges[i + 1:]])
            halves = max(new[i]["duration_s"], new[i + 1]["duration_s"])
            lower = _mean_duration_s(new) < _mean_duration_s(segs) - DURATION_TOL_S
            if halves <= worst + DURATION_TOL_S and lower:
                segs = new
                break
        else:
            break
    return segs


def check_schedule(doc: Any, where: str) -> dict:
    """Validate a (possibly hand-edited) schedule document; errors name ``where`` and the segment.

    Parameters
    ----------
    doc : object
        The parsed JSON.
    where : str
        The file, as errors should name it.

    Returns
    -------
    dict
        ``doc``, checked: segments sorted, contiguous, inside the envelope, each a UM command with
        impulses sorted from 0; a fallback present.
    """
    if not isinstance(doc, dict) or doc.get("format") != SCHEDULE_FORMAT:
        raise UserError(f"{where}: not a {SCHEDULE_FORMAT} document")
    env = doc.get("envelope", {}).get("hoisting_length_m") if isinstance(doc.get("envelope"), dict) else None
    if not (isinstance(env, list) and len(env) == 2 and all(isinstance(v, (int, float)) for v in env)
            and 0 < env[0] < env[1]):
        raise UserError(f"{where}: envelope.hoisting_length_m must be [min, max] with 0 < min < max")
    if not isinstance(doc.get("fallback"), dict):
        raise UserError(f"{where}: no fallback command (the full-envelope table used when the hoist "
                        f"reading is invalid, stale or outside the envelope)")
    _check_command(doc["fallback"], f"{where}: fallback")
    segs = doc.get("segments")
    if not isinstance(segs, list) or not segs:
        raise UserError(f"{where}: segments must be a non-empty list")
    prev_hi = float(env[0])
    for i, seg in enumerate(segs, 1):
        name = f"{where}: segment {i}"
        if not isinstance(seg, dict):
            raise UserError(f"{name}: must be an object")
        rng = seg.get("hoisting_length_m")
        if not (isinstance(rng, list) and len(rng) == 2 and all(isinstance(v, (int, float)) for v in rng)
                and all(math.isfinite(v) for v in rng) and rng[0] < rng[1]):
            raise UserError(f"{name}: hoisting_length_m must be [lo, hi] with lo < hi")
        if rng[0] < prev_hi - BOUNDARY_TOL_M:
            raise UserError(f"{name}: ℓ {rng[0]:g}-{rng[1]:g} m overlaps the previous segment "
                            f"(which ends at {prev_hi:g} m)")
        if rng[0] > prev_hi + BOUNDARY_TOL_M:
            raise UserError(f"{name}: gap from {prev_hi:g} m to {rng[0]:g} m (segments must be contiguous)")
        prev_hi = float(rng[1])
        _check_command(seg, name)
    if abs(prev_hi - env[1]) > BOUNDARY_TOL_M:
        raise UserError(f"{where}: the segments end at {prev_hi:g} m, the envelope at {env[1]:g} m")
    return doc


def _check_command(entry: dict, name: str) -> None:
    imps = entry.get("impulses")
    if not isinstance(imps, list) or len(imps) < 2:
        raise UserError(f"{name}: impulses must be a list of at least two {{time_s, amplitude}}")
    try:
        t = np.array([float(i["time_s"]) for i in imps])
        a = np.array([float(i["amplitude"]) for i in imps])
    except (TypeError, KeyError, ValueError):
        raise UserError(f"{name}: every impulse needs numeric time_s and amplitude") from None
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(a))):
        raise UserError(f"{name}: impulse times and amplitudes must be finite")
    if t[0] != 0 or np.any(np.diff(t) <= 0):
        raise UserError(f"{name}: impulse times must start at 0 and increase")
    if not is_unity_magnitude(a):
        raise UserError(f"{name}: not a unity-magnitude command (running sum must stay 0 or 1)")
