"""Sweeps over the operating envelope (ℓ, R): modal frequencies and maneuver residuals.

The linear sweep is one vectorised evaluation of the closed-form frequencies over the whole
grid. The multibody sweeps (frequency identification, maneuver residuals) run one task per
configuration in a process pool (both cores by default) and report progress on stderr.
Rows are ordered ℓ-major (for each ℓ, every R), the order of interfaces.md.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from shapegen.dynamics.crane import CraneParameters
from shapegen.errors import UserError
from shapegen.fileio import write_text_atomic
from shapegen.dynamics.linear import frequencies_hz
from shapegen.progress import Counter

#: The paper's physical grid (§4.2, Figure 11): ℓ 10…30 m step 5, R 1.295…3.295 m step 0.5.
PAPER_LENGTHS_M = (10.0, 15.0, 20.0, 25.0, 30.0)
PAPER_OFFSETS_M = (1.295, 1.795, 2.295, 2.795, 3.295)
METHODS = ("linear", "multibody", "masoud", "masoud-articulated")


def default_workers() -> int:
    """Both cores of the CI machine (or whatever this one has, at most 2 unless asked)."""
    return max(1, min(2, os.cpu_count() or 1))


def configurations(base: CraneParameters, lengths_m: Sequence[float],
                   offsets_m: Sequence[float]) -> list[CraneParameters]:
    """Every (ℓ, R) of the grid as validated parameters, ℓ-major. Bad values raise UserError
    before any work starts (an empty grid, a non-positive length, R < a/2)."""
    lengths = list(lengths_m)
    offsets = list(offsets_m)
    if not lengths:
        raise UserError("hoisting_length_m: empty grid", param="hoisting_length_m")
    if not offsets:
        raise UserError("offset_m: empty grid", param="offset_m")
    return [base.with_geometry(ell, r) for ell in lengths for r in offsets]


# ---------------------------------------------------------------------------------------------
# Parallel execution with progress
# ---------------------------------------------------------------------------------------------
def run_parallel(func: Callable, tasks: Sequence[tuple], workers: int | None = None,
                 label: str = "sweep", progress: bool = True, executor=None,
                 sizes: Sequence[int] | None = None) -> list:
    """``[func(*task) for task in tasks]`` in a process pool, in order, progress on stderr.

    ``executor`` (any :class:`concurrent.futures.Executor`, e.g. a dask client's, see
    :mod:`executors`) runs the tasks instead of the local pool; the results are the same.
    ``sizes``: how many items (configurations, maneuvers) each task stands for, so that
    progress counts items whatever the batching.
    """
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise UserError(f"workers: must be ≥ 1, got {workers}", param="workers")
    n = len(tasks)
    results: list = [None] * n
    sizes = [1] * n if sizes is None else list(sizes)
    counter = Counter(label, sum(sizes), enabled=progress)
    finished = [0]

    def report(index: int) -> None:
        finished[0] += sizes[index]
        counter.update(finished[0])

    if executor is None and (workers == 1 or n <= 1):
        for i, task in enumerate(tasks):
            results[i] = func(*task)
            report(i)
        return results
    from concurrent.futures import as_completed
    with contextlib.ExitStack() as stack:
        pool = executor or stack.enter_context(ProcessPoolExecutor(max_workers=min(workers, n)))
        futures = {pool.submit(func, *task): i for i, task in enumerate(tasks)}
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            report(futures[fut])
    return results


#: Records per batched integration. A batch's cost is nearly independent of its size (the
#: step loop's overhead dominates), so batches are large; the split depends on the grid only,
#: so local and cluster runs compute the same batches and give the same bits.
BATCH_CONFIGS = 64
#: The modules the multibody identification's result depends on (multibody_sweep(cache=True)).
IDENTIFY_CODE = ("shapegen.dynamics.envelope", "shapegen.dynamics.fixedstep", "shapegen.dynamics.identify",
                 "shapegen.dynamics.multibody", "shapegen.dynamics.linear", "shapegen.dynamics.crane",
                 "shapegen.errors")


def _chunks(items: Sequence, size: int = BATCH_CONFIGS) -> list[list]:
    items = list(items)
    return [items[i:i + size] for i in range(0, len(items), size)]


# ---------------------------------------------------------------------------------------------
# Frequency sweeps
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FrequencySweep:
    """f₁, f₂ over an (ℓ, R) grid; arrays are [len(lengths), len(offsets)]."""

    method: str
    lengths_m: np.ndarray
    offsets_m: np.ndarray
    f1_hz: np.ndarray
    f2_hz: np.ndarray

    def rows(self) -> list[dict]:
        """One row per grid point; a mode the model does not have (the single-body ``masoud``
        has no ringing mode) is null."""
        return [{"length_m": float(ell), "offset_m": float(r),
                 "f1_hz": _or_none(self.f1_hz[i, j]), "f2_hz": _or_none(self.f2_hz[i, j])}
                for i, ell in enumerate(self.lengths_m) for j, r in enumerate(self.offsets_m)]

    def bands(self) -> dict:
        """interfaces.md ``bands``: [min, max] of each mode over the grid (null: no such mode)."""
        return {name: ([float(v.min()), float(v.max())] if np.all(np.isfinite(v)) else None)
                for name, v in (("f1_hz", self.f1_hz), ("f2_hz", self.f2_hz))}

    def summary(self) -> dict:
        """Table 2/3 style: minimum, mean, maximum and relative variation (max−min)/min in %."""
        return {name: band_summary(values) for name, values in
                (("f1_hz", self.f1_hz), ("f2_hz", self.f2_hz)) if np.all(np.isfinite(values))}


def _residual_rows(configs, res, shaped: bool) -> list[dict]:
    """Rows of a residual sweep: ``res`` holds every configuration's unshaped figure, then (if
    ``shaped``) every shaped one, in configuration order."""
    rows = []
    for k, c in enumerate(configs):
        unshaped = res[k]
        row = {"length_m": c.hoisting_length_m, "offset_m": c.offset_m,
               "unshaped_pp_m": unshaped, "shaped_pp_m": None, "reduction_pct": None}
        if shaped:
            s = res[len(configs) + k]
            row["shaped_pp_m"] = s
            row["reduction_pct"] = 100.0 * (1.0 - s / unshaped) if unshaped > 0 else None
        rows.append(row)
    return rows


def _or_none(x) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def band_summary(values) -> dict:
    v = np.asarray(values, dtype=float)
    lo, hi = float(v.min()), float(v.max())
    return {"min": lo, "mean": float(v.mean()), "max": hi,
            "relative_variation_pct": 100.0 * (hi - lo) / lo}


def linear_sweep(base: CraneParameters, lengths_m, offsets_m) -> FrequencySweep:
    """Closed-form f₁, f₂ over the grid (one vectorised evaluation)."""
    configurations(base, lengths_m, offsets_m)  # validation of every grid point
    ell = np.asarray(lengths_m, dtype=float)
    r = np.asarray(offsets_m, dtype=float)
    f1, f2 = frequencies_hz(ell[:, None], r[None, :], base.mu, base.container_height_m,
                            base.container_width_m, base.g)
    return FrequencySweep("linear", ell, r, f1, f2)


def _identify_task(params: CraneParameters, amplitude_deg: float, method: str):
    from shapegen.dynamics.identify import identify_modes
    return identify_modes(params, amplitude_deg, method)


INTEGRATORS = ("rk4", "dop853")


def identify_batch(configs: Sequence[CraneParameters], amplitude_deg: float = 2.0,
                   method: str = "fit") -> list[tuple[float, float]]:
    """(f₁, f₂) of every configuration from free decays integrated in one batched RK4.

    The same tests as :func:`identify.identify_modes` (release, record length, sampling,
    spectrum peak and sinusoid fit), with every record of both modes stepped together by
    :mod:`fixedstep` instead of one DOP853 solve each (10× less CPU on the paper grid).
    """
    from shapegen.dynamics import fixedstep, identify
    from shapegen.dynamics.linear import single_pendulum_frequency_hz
    from shapegen.dynamics.multibody import container_relative_x_m
    if method not in identify.METHODS:
        raise UserError(f"method: must be one of {', '.join(identify.METHODS)}, got {method!r}")
    if not (math.isfinite(amplitude_deg) and 0 < abs(amplitude_deg) < 90):
        raise UserError(f"amplitude_deg: must be in (0, 90) degrees, got {amplitude_deg!r}")
    configs = list(configs)
    a = math.radians(amplitude_deg)
    rate = identify.SAMPLE_RATE_HZ
    samples = [int(round(identify.RECORD_PERIODS / float(single_pendulum_frequency_hz(
        c.hoisting_length_m, c.g)) * rate)) for c in configs]
    t = np.arange(max(samples)) / rate
    y0 = [[a, 0.0, 0.0, 0.0]] * len(configs) + [[0.0, 0.0, a, 0.0]] * len(configs)
    states = fixedstep.integrate(configs + configs, y0, t)
    out = []
    for i, (c, n) in enumerate(zip(configs, samples)):
        pair = []
        for mode, s in ((1, states[i, :n]), (2, states[len(configs) + i, :n])):
            sig = container_relative_x_m(c, s[:, 0], s[:, 2]) if mode == 1 else s[:, 2]
            peaks = identify.spectrum_peaks(t[:n], sig, count=2)
            pair.append(float(peaks[0]) if method == "fft"
                        else float(identify.fit_sinusoids(t[:n], sig, peaks)[0]))
        out.append(tuple(pair))
    return out


def multibody_sweep(base: CraneParameters, lengths_m, offsets_m, amplitude_deg: float = 2.0,
                    method: str = "fit", workers: int | None = None,
                    progress: bool = True, integrator: str = "rk4", executor=None,
                    cache: bool = False) -> FrequencySweep:
    """Free-decay identification of f₁, f₂ on the multibody model at every grid point.

    ``integrator="rk4"`` (default) steps the records in batches of :data:`BATCH_CONFIGS`
    configurations; ``"dop853"`` solves each configuration on its own. Either way the tasks
    go to a ``workers`` pool, or to ``executor``. ``cache=True`` keeps the frequencies in the
    user's cache directory (:mod:`shapegen.cachedir`), keyed by every configuration, the
    method and the source of :data:`IDENTIFY_CODE`: the same sweep again is looked up.
    """
    configs = configurations(base, lengths_m, offsets_m)
    if integrator not in INTEGRATORS:
        raise UserError(f"integrator: must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    key = None
    if cache:
        import dataclasses

        from shapegen import cachedir
        inputs = {"configs": [cachedir.plain(dataclasses.asdict(c)) for c in configs],
                  "amplitude_deg": float(amplitude_deg), "method": method, "integrator": integrator}
        key = cachedir.result_key("multibody-sweep", inputs, cachedir.code_hash(*IDENTIFY_CODE))
        res = cachedir.load_result(key)
    if key is None or res is None:
        if integrator == "rk4":
            chunks = _chunks(configs)
            parts = run_parallel(identify_batch, [(p, amplitude_deg, method) for p in chunks],
                                 workers, "sweep (multibody)", progress, executor, [len(p) for p in chunks])
            res = [pair for part in parts for pair in part]
        else:
            res = run_parallel(_identify_task, [(c, amplitude_deg, method) for c in configs], workers,
                               "sweep (multibody)", progress, executor)
        if key is not None:
            res = cachedir.store_result(key, [list(map(float, pair)) for pair in res])
    ell = np.asarray(lengths_m, dtype=float)
    r = np.asarray(offsets_m, dtype=float)
    f = np.asarray(res, dtype=float).reshape(ell.size, r.size, 2)
    return FrequencySweep("multibody", ell, r, f[..., 0], f[..., 1])


def frequency_sweep(base: CraneParameters, lengths_m, offsets_m, method: str = "linear",
                    workers: int | None = None, progress: bool = True,
                    executor=None) -> FrequencySweep:
    if method not in METHODS:
        raise UserError(f"method: must be one of {', '.join(METHODS)}, got {method!r}", param="method")
    if method == "linear":
        return linear_sweep(base, lengths_m, offsets_m)
    if method in ("masoud", "masoud-articulated"):
        return rope_sweep(base, lengths_m, offsets_m, method, workers=workers, progress=progress,
                          executor=executor)
    return multibody_sweep(base, lengths_m, offsets_m, workers=workers, progress=progress,
                           executor=executor)


def _rope_identify_task(model: str, configs, amplitude_deg: float):
    from shapegen.dynamics.masoud import identify_batch as rope_identify
    return [tuple(row) for row in rope_identify(model, configs, amplitude_deg)]


def _halves(items: Sequence) -> list[list]:
    """Two lockstep batches (one per core); the split depends on the grid only."""
    items = list(items)
    k = (len(items) + 1) // 2
    return [part for part in (items[:k], items[k:]) if part]


def rope_sweep(base: CraneParameters, lengths_m, offsets_m, model: str, amplitude_deg: float = 2.0,
               workers: int | None = None, progress: bool = True, executor=None) -> FrequencySweep:
    """Free-decay identification on a rope model (:mod:`masoud`) at every grid point, the
    double pendulum's recipe; every record of a batch is stepped in lockstep."""
    from shapegen.dynamics.masoud import check_geometry
    configs = configurations(base, lengths_m, offsets_m)
    check_geometry(base, lengths_m)
    parts = run_parallel(_rope_identify_task, [(model, p, amplitude_deg) for p in _halves(configs)],
                         workers, f"sweep ({model}, batches)", progress, executor)
    res = [pair for part in parts for pair in part]
    ell = np.asarray(lengths_m, dtype=float)
    r = np.asarray(offsets_m, dtype=float)
    f = np.asarray(res, dtype=float).reshape(ell.size, r.size, 2)
    return FrequencySweep(model, ell, r, f[..., 0], f[..., 1])


# ---------------------------------------------------------------------------------------------
# Maneuver (simulate) sweep
# ---------------------------------------------------------------------------------------------
def _residual_task(params: CraneParameters, times, amps, distance_m, speed_m_s, hold_s):
    from shapegen.dynamics.multibody import maneuver_residual
    return maneuver_residual(params, times, amps, distance_m, speed_m_s, hold_s)


def maneuver_residuals_batch(configs: Sequence[CraneParameters], shaper_times=None, shaper_amps=None,
                             distance_m: float = 16.0, speed_m_s: float = 2.0,
                             hold_s: float = 20.0) -> list[float]:
    """:func:`multibody.maneuver_residual` of every configuration, integrated in one batch.

    Every configuration sees the same velocity jumps and the same hold window (sampled as in
    ``maneuver_residual``), so one batched RK4 (:mod:`fixedstep`) steps them all together.
    """
    from shapegen.dynamics import fixedstep
    from shapegen.dynamics.multibody import RESIDUAL_RATE_HZ, container_relative_x_m, maneuver_events
    for name, value in (("distance_m", distance_m), ("speed_m_s", speed_m_s), ("hold_s", hold_s)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{name}: must be a positive finite number, got {value!r}")
    configs = list(configs)
    t_jump, dv = maneuver_events(shaper_times, shaper_amps, distance_m, speed_m_s)
    t_stop = float(t_jump[-1])
    n = int(math.ceil(hold_s * RESIDUAL_RATE_HZ))
    t_hold = np.linspace(t_stop, t_stop + hold_s, n + 1)
    states = fixedstep.integrate(configs, np.zeros((len(configs), 4)), t_hold, t_jump, dv)
    out = []
    for c, s in zip(configs, states):
        rel = container_relative_x_m(c, s[:, 0], s[:, 2])
        out.append(float(rel.max() - rel.min()))
    return out


def _rope_residual_task(model, configs, times, amps, distance_m, speed_m_s, hold_s, hoist):
    from shapegen.dynamics.masoud import maneuver_residuals
    return [float(x) for x in maneuver_residuals(model, configs, times, amps, distance_m, speed_m_s,
                                                 hold_s, hoist)]


def _commands(shaper_times, shaper_amps):
    """The commands a residual sweep runs: unshaped, then the shaper if given. Returns
    (shaped, times, amplitudes, [(times, amplitudes) per command]); None for unshaped."""
    shaped = shaper_times is not None
    t = a = None
    if shaped:
        t = [float(x) for x in shaper_times]
        a = [float(x) for x in shaper_amps]
    return shaped, t, a, [(None, None)] + ([(t, a)] if shaped else [])


def rope_simulate_sweep(base: CraneParameters, lengths_m, offsets_m, model: str, shaper_times=None,
                        shaper_amps=None, distance_m: float = 16.0, speed_m_s: float = 2.0,
                        hold_s: float = 20.0, hoist=None, workers: int | None = None,
                        progress: bool = True, executor=None) -> list[dict]:
    """``simulate`` rows on a rope model (:mod:`masoud`), optionally hoisting during travel.

    With a hoist profile the grid is over R only: ℓ(t) is the profile, each row's
    ``length_m`` is ℓ at the press, and the row adds the hoisting range and the frozen-length
    frequencies the payload passes through between the press and the trolley's stop
    (``hoisting_length_m``, ``f1_hz``, ``f2_hz``: [min, max])."""
    from shapegen.dynamics.masoud import check_geometry, frequency_range_hz
    from shapegen.dynamics.multibody import maneuver_events
    if hoist is not None:
        l0 = float(hoist.evaluate(np.zeros(1), hoist.piece(np.zeros(1)))[0][0])
        lengths_m = [l0]
        check_geometry(base, hoist.length_m)
    configs = configurations(base, lengths_m, offsets_m)
    check_geometry(base, lengths_m)
    shaped, t, a, shapes = _commands(shaper_times, shaper_amps)
    tasks = [(model, part, st, sa, distance_m, speed_m_s, hold_s, hoist) for st, sa in shapes
             for part in _halves(configs)]
    parts = run_parallel(_rope_residual_task, tasks, workers, f"simulate ({model}, batches)",
                         progress, executor)
    res = [pp for part in parts for pp in part]
    rows = _residual_rows(configs, res, shaped)
    if hoist is not None:
        t_stop = float(maneuver_events(t, a, distance_m, speed_m_s)[0][-1])
        for c, row in zip(configs, rows):
            row.update(frequency_range_hz(model, c, hoist, 0.0, t_stop))
    return rows


def simulate_sweep(base: CraneParameters, lengths_m, offsets_m, shaper_times=None,
                   shaper_amps=None, distance_m: float = 16.0, speed_m_s: float = 2.0,
                   hold_s: float = 20.0, workers: int | None = None,
                   progress: bool = True, integrator: str = "rk4", executor=None) -> list[dict]:
    """interfaces.md ``simulate`` rows: unshaped (and shaped) residual peak-to-peak per (ℓ, R).

    ``integrator="rk4"`` (default): the unshaped maneuvers in batches of
    :data:`BATCH_CONFIGS` configurations, the shaped ones in others
    (:func:`maneuver_residuals_batch`). ``"dop853"``: each maneuver its own task. The tasks
    go to one ``workers`` pool (unshaped and shaped together), or to ``executor``.
    """
    configs = configurations(base, lengths_m, offsets_m)
    if integrator not in INTEGRATORS:
        raise UserError(f"integrator: must be one of {', '.join(INTEGRATORS)}, got {integrator!r}")
    shaped, t, a, shapes = _commands(shaper_times, shaper_amps)
    if integrator == "rk4":
        tasks = [(part, st, sa, distance_m, speed_m_s, hold_s) for st, sa in shapes
                 for part in _chunks(configs)]
        parts = run_parallel(maneuver_residuals_batch, tasks, workers, "simulate", progress,
                             executor, [len(t[0]) for t in tasks])
        res = [pp for part in parts for pp in part]
    else:
        tasks = [(c, st, sa, distance_m, speed_m_s, hold_s) for st, sa in shapes for c in configs]
        res = run_parallel(_residual_task, tasks, workers, "simulate", progress, executor)
    return _residual_rows(configs, res, shaped)


# ---------------------------------------------------------------------------------------------
# CSV tables
# ---------------------------------------------------------------------------------------------
def rows_csv(rows: list[dict], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow(["" if row[c] is None else (f"{row[c]:.9g}" if isinstance(row[c], float)
                                                else row[c]) for c in columns])
    return buf.getvalue()


def write_rows_csv(path, rows: list[dict], columns: Sequence[str], option: str = "csv") -> None:
    write_text_atomic(path, rows_csv(rows, columns), option)


def validate_rows_finite(rows: list[dict]) -> None:
    """JSON output must not contain NaN (allow_nan=False): fail loudly rather than print junk."""
    for row in rows:
        for k, v in row.items():
            if isinstance(v, float) and not math.isfinite(v):  # pragma: no cover - defensive
                raise RuntimeError(f"non-finite {k} in row {row}")
