"""Monte Carlo over the disturbance distributions: many emulations, percentiles of the figures.

Run i draws every random quantity (tick phase, jitter and latency samples, masked stretches,
relay delay spreads and bounce, the PLC's scan times) from ``np.random.default_rng([seed, i])``,
so a study is reproducible whatever the chunking or the executor. Runs are split into chunks;
a chunk runs its controllers one by one (the compiled core or the interpreter) and then
integrates all its crane plants in ONE vectorised batch (:func:`emulator.plants.crane.integrate_payload`).

Over the envelope (:class:`Envelope`): run i also draws its hoisting length ℓ and offset R,
uniformly over the envelope, from its own stream ``np.random.default_rng([seed, i, 1])`` (the
disturbance stream is untouched, so run i sees the same disturbances with or without the
envelope, and two controllers studied with one seed see the same (ℓ, R) run by run). A
scheduled controller's hoist encoder reads that ℓ; each run's plant has its own geometry, so
the plants of such a chunk are integrated one by one.

Any :class:`concurrent.futures.Executor` can run the chunks — by default a
:class:`~concurrent.futures.ProcessPoolExecutor` over both cores; a ``dask.distributed``
client's ``client.get_executor()`` takes a large study to a cluster unchanged. The workers
receive only picklable descriptions (the rendered directory's path and the setup).
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from shapegen.errors import UserError

from emulator.plants import crane as plant_crane

from emulator.plants import lab as plant_lab
from emulator.run import Setup, attach_plant, emulate_controller, ideal_command, ideal_crane_profile

PERCENTILES = (5, 25, 50, 75, 95)
DEFAULT_WORKERS = 2
_CONTROLLERS: dict = {}
#: One controller run at a time per process: a loaded controller is shared by the chunks of a
#: threaded executor (dask workers are threads), and both its Python state (a scheduled tree's
#: hoist reading) and the compiled core's static state belong to one run. The plants, the
#: expensive part, still integrate in parallel.
_CONTROLLER_LOCK = threading.Lock()


@dataclass(frozen=True)
class ControllerSpec:
    """A picklable handle on a rendered directory; :meth:`load` builds/loads it once per process."""

    target: str
    directory: str
    cpu: str = "host"
    cpu_clock_hz: float = 64e6

    def load(self):
        # keyed by the files' modification times too: an edited tree is loaded afresh
        d = Path(self.directory)
        stamp = tuple(sorted((p.name, p.stat().st_mtime_ns) for p in d.iterdir() if p.is_file())) \
            if d.is_dir() else ()
        key = (self.target, self.directory, stamp, self.cpu, self.cpu_clock_hz)
        c = _CONTROLLERS.get(key)
        if c is None:
            if self.target == "psoc5lp" and self.cpu == "cortex-m3":
                from emulator.targets.cortexm3 import Cm3Target
                c = Cm3Target(self.directory, cpu_clock_hz=self.cpu_clock_hz)
            elif self.target == "psoc5lp":
                from emulator.targets.psoc5lp import PsocTarget
                c = PsocTarget(self.directory)
            else:
                from emulator.targets.s7200 import S7Target
                c = S7Target(self.directory)
            _CONTROLLERS[key] = c
        return c


@dataclass(frozen=True)
class Envelope:
    """Draw each run's hoisting length and offset uniformly over these ranges (m)."""

    hoisting_length_m: tuple
    offset_m: tuple
    hoist_fault: str = "none"

    def __post_init__(self) -> None:
        for name in ("hoisting_length_m", "offset_m"):
            lo, hi = (float(x) for x in getattr(self, name))
            if not (0 < lo <= hi and np.isfinite(hi)):
                raise UserError(f"envelope.{name}: need 0 < min ≤ max, got [{lo:g}, {hi:g}]")

    def draw(self, seed: int, run: int) -> tuple[float, float]:
        rng = np.random.default_rng([int(seed), int(run), 1])
        length = float(rng.uniform(*self.hoisting_length_m))
        offset = float(rng.uniform(*self.offset_m))
        return length, offset


def _envelope_runs(controller, setup: Setup, seed: int, indices, envelope: Envelope):
    ems, draws = [], []
    for i in indices:
        length, offset = envelope.draw(seed, i)
        s = replace(setup, crane=replace(setup.crane, hoisting_length_m=length, offset_m=offset))
        segment = None
        with _CONTROLLER_LOCK:
            if getattr(controller, "schedule", None) is not None:
                segment = controller.set_hoist(length, envelope.hoist_fault)
            em = emulate_controller(controller, s, np.random.default_rng([seed, int(i)]), monte_carlo=True)
        if em.schedule is not None:
            # what the controller latched (the core's or the listing's own report), not the rule's prediction
            segment = int(em.schedule["segment"])
        attach_plant(s, [em], with_ideal=False)
        ems.append(em)
        draws.append({"length_m": length, "offset_m": offset, "segment": segment})
    return ems, draws


def run_chunk(spec: ControllerSpec, setup: Setup, seed: int, indices, ideal_residual: float | None,
              envelope: Envelope | None = None) -> list[dict]:
    """Emulate runs ``indices`` (controller one by one, plants in one batch); their figures."""
    controller = spec.load()
    if envelope is not None:
        ems, draws = _envelope_runs(controller, setup, seed, indices, envelope)
    else:
        with _CONTROLLER_LOCK:
            ems = [emulate_controller(controller, setup, np.random.default_rng([seed, int(i)]), monte_carlo=True)
                   for i in indices]
        attach_plant(setup, ems, with_ideal=False, ideal_residual=ideal_residual)
        draws = [{} for _ in indices]
    out = []
    for i, em, draw in zip(indices, ems, draws):
        err = np.abs(em.timing_errors_s)
        tog = np.abs(em.toggle_errors_s) if em.toggle_errors_s is not None else np.zeros(0)
        out.append({"run": int(i),
                    "toggle_error_max_s": float(tog.max()) if tog.size else 0.0,
                    "timing_error_max_s": float(err.max()) if err.size else 0.0,
                    "timing_error_rms_s": float(np.sqrt(np.mean(err ** 2))) if err.size else 0.0,
                    "interval_violations": len(em.violations),
                    "relay_operations": int(em.relay_operations),
                    "lost_ticks": int(em.lost_ticks),
                    "edge_count_mismatch": bool(em.edge_count_mismatch),
                    "residual_pp_m": em.residual_pp_m, **draw})
    return out


def ideal_residual(spec: ControllerSpec, setup: Setup) -> float | None:
    """The ideal-actuator residual: the same for every run (it depends on no disturbance)."""
    if setup.plant == "none":
        return None
    c = spec.load()
    t, a = ideal_command(c.reference_ticks, c.tick_s, c.min_safe_hold_ticks, setup.hold_s, setup.shaped)
    if setup.plant == "crane":
        prof, start = ideal_crane_profile(setup, t, a)
        batch = plant_crane.integrate_payload(setup.crane, [prof], setup.max_step_s,
                                              setup.model, setup.hoist)
        return float(batch.residual_pp_m(np.array([start]))[0])
    t_stop = float(t[-1])
    return plant_lab.simulate_ideal(setup.lab, t, a, t_stop + setup.window_s).residual_pp_m(t_stop)


def percentiles(values) -> dict | None:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return None
    pct = np.percentile(v, PERCENTILES)
    out = {f"p{p}": float(x) for p, x in zip(PERCENTILES, pct)}
    out.update({"mean": float(v.mean()), "max": float(v.max()), "min": float(v.min())})
    return out


@dataclass
class MonteCarloResult:
    runs: list[dict]
    seed: int
    ideal_residual_pp_m: float | None

    def summary(self) -> dict:
        r = self.runs
        return {
            "runs": len(r),
            "seed": self.seed,
            "percentiles": list(PERCENTILES),
            "timing_error_max_s": percentiles(x["timing_error_max_s"] for x in r),
            "toggle_error_max_s": percentiles(x["toggle_error_max_s"] for x in r),
            "timing_error_rms_s": percentiles(x["timing_error_rms_s"] for x in r),
            "residual_pp_m": percentiles(x["residual_pp_m"] for x in r),
            "ideal_residual_pp_m": self.ideal_residual_pp_m,
            "relay_operations": percentiles(x["relay_operations"] for x in r),
            "interval_violations": percentiles(x["interval_violations"] for x in r),
            "lost_ticks": percentiles(x["lost_ticks"] for x in r),
            "edge_count_mismatches": int(sum(x["edge_count_mismatch"] for x in r)),
        }


def run_monte_carlo(spec: ControllerSpec, setup: Setup, runs: int, seed: int = 0,
                    executor: cf.Executor | None = None, chunks: int | None = None,
                    progress=None, envelope: Envelope | None = None) -> MonteCarloResult:
    """``runs`` emulations with disturbances drawn per run; chunks go to ``executor``.

    Without an executor a process pool of :data:`DEFAULT_WORKERS` is used (small studies run
    in-process: a pool costs more than it saves below a few runs). ``progress(done, total)``
    is called as chunks complete. ``envelope``: draw ℓ and R per run (no single ideal residual
    then: each run has its own geometry).
    """
    if not (isinstance(runs, int) and runs >= 1):
        raise UserError(f"monte_carlo_runs: must be a positive integer, got {runs!r}", param="monte_carlo_runs")
    ideal = ideal_residual(spec, setup) if envelope is None else None
    if chunks is None:
        workers = getattr(executor, "_max_workers", None) or DEFAULT_WORKERS
        # Enough chunks for progress every 5 % (and, at ~100 runs a chunk, every second or two)
        # without the per-chunk set-up dominating; results depend on the seed only.
        chunks = max(1, min(runs, max(int(workers), 20, -(-runs // 100))))
    bounds = np.linspace(0, runs, chunks + 1).round().astype(int)
    parts = [list(range(bounds[i], bounds[i + 1])) for i in range(chunks) if bounds[i + 1] > bounds[i]]
    results: list[dict] = []
    own = None
    if executor is None and runs >= 8 and (os.cpu_count() or 1) > 1:
        own = executor = cf.ProcessPoolExecutor(max_workers=DEFAULT_WORKERS)
    try:
        if executor is None:
            for p in parts:
                results += run_chunk(spec, setup, seed, p, ideal, envelope)
                if progress:
                    progress(len(results), runs)
        else:
            futures = [executor.submit(run_chunk, spec, setup, seed, p, ideal, envelope) for p in parts]
            for f in cf.as_completed(futures):
                results += f.result()
                if progress:
                    progress(len(results), runs)
    finally:
        if own is not None:
            own.shutdown()
    results.sort(key=lambda x: x["run"])
    return MonteCarloResult(results, seed, ideal)
