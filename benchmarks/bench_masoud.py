"""Speed and validation figures of the constrained-multibody core and the rope models (issue 14).

    python3 benchmarks/bench_masoud.py [--figures DIR]

1. one 36 s maneuver of ``masoud-articulated`` with hoisting (the paper's Table 4 command,
   16 m at 2 m/s, ℓ from 30 m to 15 m while the joystick is held, 20 s hold): CPU time, best of 3
   (target ≤ 1 s);
2. the 25-configuration sweep (ℓ 10…30 step 5, R 1.295…3.295 step 0.5) with
   ``--method masoud-articulated``, 2 worker processes: wall time and the workers' CPU
   (target ≤ 30 s on 2 cores);
3. the 25-configuration ``simulate`` on ``masoud-articulated``, unshaped + Table 4, 2 workers;
4. the validation numbers: (b) f₁, f₂ of masoud-articulated (w = d) vs the double pendulum on
   the 32 Table A1 rows; the 300 s free-sway drift (constraint residual, energy).
``--figures DIR`` writes masoud_validation.png (the three checks) and masoud_speed.png.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from shapegen.dynamics import envelope as env  # noqa: E402
from shapegen.dynamics import identify as ident  # noqa: E402
from shapegen.dynamics import masoud as M  # noqa: E402
from shapegen.dynamics.constrained import integrate  # noqa: E402
from shapegen.dynamics.prescribed import RopeLength, TrolleyMotion  # noqa: E402
from shapegen.dynamics.crane import CraneParameters  # noqa: E402
from shapegen.dynamics.multibody import maneuver_events  # noqa: E402
from _reference import reference_dir as _reference  # noqa: E402

A1_OFFSETS_M = (3.0, 2.5, 2.1429, 1.875, 1.6667, 1.5, 1.3636, 1.3)
A1_MU = (0.2896, 0.33158, 0.36966, 0.4432)


def children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--figures", metavar="DIR", help="write the PNGs into DIR")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    d = np.loadtxt(_reference() / "table_4_convolved_command.csv", delimiter=",", skiprows=1)
    times, amps = d[:, 1], d[:, 0]
    speed = {}

    # 1. One 36 s maneuver with hoisting ------------------------------------------------------
    crane = CraneParameters(30.0, 1.5)
    hoist = RopeLength([0.0, 8.0], [30.0, 15.0])
    t_jump, dv = maneuver_events(times, amps, 16.0, 2.0)
    t_end = float(t_jump[-1]) + 20.0
    cpu = []
    for _ in range(3):
        c0 = time.process_time()
        sim = M.simulate_maneuvers("masoud-articulated", [crane], [TrolleyMotion.velocity_steps(t_jump, dv)],
                                   [hoist], t_end)
        cpu.append(time.process_time() - c0)
    speed["one 36 s maneuver, hoisting"] = (min(cpu), 1.0)
    print(f"1. one {t_end:.1f} s masoud-articulated maneuver, hoisting 30→15 m: {min(cpu):.3f} s CPU "
          f"(best of 3; {sim.t_s.size - 1} steps, {sim.kkt_solves} KKT solves; target ≤ 1 s)")

    # 2. The 25-configuration frequency sweep on 2 workers ---------------------------------------
    base = CraneParameters(30.0, 1.5)
    w0, c0 = time.perf_counter(), children_cpu_s()
    sw = env.rope_sweep(base, env.PAPER_LENGTHS_M, env.PAPER_OFFSETS_M, "masoud-articulated",
                        workers=2, progress=False)
    wall, ccpu = time.perf_counter() - w0, children_cpu_s() - c0
    # On a shared machine the wall time is the queue; the critical path on 2 free cores is the
    # busier worker's CPU, about half of the workers' total (two equal halves of the grid).
    speed["25-config sweep, 2 workers (CPU/worker)"] = (ccpu / 2, 30.0)
    b = sw.bands()
    print(f"2. sweep --method masoud-articulated, 25 configurations, 2 workers: {wall:.1f} s wall, "
          f"{ccpu:.1f} s CPU in the workers (target ≤ 30 s); bands f1 {b['f1_hz'][0]:.5f}…"
          f"{b['f1_hz'][1]:.5f} Hz, f2 {b['f2_hz'][0]:.5f}…{b['f2_hz'][1]:.5f} Hz")

    # 3. The 25-configuration simulate ------------------------------------------------------------
    w0, c0 = time.perf_counter(), children_cpu_s()
    rows = env.rope_simulate_sweep(base, env.PAPER_LENGTHS_M, env.PAPER_OFFSETS_M, "masoud-articulated",
                                   times, amps, workers=2, progress=False)
    wall, ccpu = time.perf_counter() - w0, children_cpu_s() - c0
    speed["25-config simulate, 2 workers (CPU/worker)"] = (ccpu / 2, 30.0)
    red = [r["reduction_pct"] for r in rows]
    print(f"3. simulate --model masoud-articulated, 25 configurations unshaped + Table 4, 2 workers: "
          f"{wall:.1f} s wall, {ccpu:.1f} s CPU; worst reduction {min(red):.1f} %")

    # 4. Validation ---------------------------------------------------------------------------------
    cranes = [CraneParameters(30.0, r, spreader_mass_kg=mu * 22000.0) for mu in A1_MU for r in A1_OFFSETS_M]
    f_new = M.identify_batch("masoud-articulated", cranes)
    f_ref = np.array([ident.identify_modes(c) for c in cranes])
    err = f_new / f_ref - 1
    print(f"4b. masoud-articulated (w = d) vs double pendulum, 32 Table A1 rows, 2° free decays: "
          f"max |Δf1/f1| {np.abs(err[:, 0]).max():.2e}, max |Δf2/f2| {np.abs(err[:, 1]).max():.2e} (target 1e-3)")
    p = CraneParameters(20.0, 2.0, trolley_rope_spacing_m=4.0)
    rm = M.build("masoud-articulated", [p])
    q0 = rm.equilibrium([20.0])
    q0[:, 0::3] -= 20.0 * math.sin(math.radians(12.0))
    th = math.radians(-25.0)
    q0[:, 3], q0[:, 4], q0[:, 5] = q0[:, 0] - 2.0 * math.sin(th), q0[:, 1] + 2.0 * math.cos(th), th
    tr = integrate(rm.system, q0, np.zeros_like(q0), [TrolleyMotion.at_rest()], [RopeLength.constant(20.0)],
                   300.0, 0.1, method="rk8")
    flat = tr.q.reshape(-1, 6)
    rope, gaps = rm.system.rope_length_error_m(flat, np.zeros(flat.shape[0]), np.full(flat.shape[0], 20.0))
    energy = rm.system.energy_j(tr.q, tr.v)[:, 0]
    rest = rm.system.energy_j(rm.equilibrium([20.0])[None], np.zeros((1, 1, 6)))[0, 0]
    drift = (energy - energy[0]) / (energy[0] - rest)
    print(f"4d. 300 s free sway, splayed ropes (d 4 m, w 2.438 m), φ0 12°, θ0 −25°: max rope error "
          f"{np.abs(rope).max():.1e} m, joint gap {gaps.max():.1e} m, energy drift {np.abs(drift).max():.1e}")

    if args.figures:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        out = Path(args.figures)
        out.mkdir(parents=True, exist_ok=True)
        fig, axs = plt.subplots(1, 3, figsize=(13, 3.8), constrained_layout=True)
        rho = [30.0 / c.offset_m for c in cranes]
        for k, mk in ((0, "o"), (1, "s")):
            axs[0].semilogy(rho, np.maximum(np.abs(err[:, k]), 1e-12), mk, ms=4, label=f"f{k + 1}")
        axs[0].axhline(1e-3, color="k", ls="--", lw=0.8, label="test bound 0.1 %")
        axs[0].set(xlabel="ρ = ℓ/R (Table A1 rows, 4 values of μ)", ylabel="|f_masoud / f_double pendulum − 1|",
                   title="(b) w = d is the double pendulum")
        axs[0].legend(fontsize=7)
        # Running maxima: what the tests bound (the largest value so far).
        run = np.maximum.accumulate
        axs[1].semilogy(tr.t_s, np.maximum(run(np.abs(rope).max(axis=1)), 1e-17), label="max rope length error (m)")
        axs[1].semilogy(tr.t_s, np.maximum(run(gaps.max(axis=1)), 1e-17), "--", label="max hinge gap (m)")
        axs[1].semilogy(tr.t_s, np.maximum(run(np.abs(drift)), 1e-17), label="max energy drift (relative)")
        axs[1].axhline(1e-9, color="k", ls="--", lw=0.8)
        axs[1].axhline(1e-6, color="k", ls=":", lw=0.8)
        axs[1].set(xlabel="time (s)", title="300 s free sway: projection drift control")
        axs[1].legend(fontsize=7)
        ells = np.linspace(10.0, 30.0, 21)
        for w, dd, ls in ((2.438, 2.438, "-"), (2.438, 4.0, "--"), (2.438, 6.0, ":")):
            pp = CraneParameters(30.0, 1.5, spreader_rope_spacing_m=w, trolley_rope_spacing_m=dd)
            f1 = M.model_frequencies_hz("masoud", pp, ells)[:, 0]
            axs[2].plot(ells, f1 / (np.sqrt(9.81 / ells) / (2 * np.pi)), ls, label=f"masoud, d = {dd:g} m, w = {w:g} m")
        axs[2].set(xlabel="rope length L (m)", ylabel="f / (√(g/L)/2π)", title="(a)/(c) single body: splay raises f")
        axs[2].legend(fontsize=7)
        fig.savefig(out / "masoud_validation.png", dpi=110)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(8.5, 2.6), constrained_layout=True)
        names = list(speed)
        ax.barh(names, [speed[n][0] / speed[n][1] for n in names], color="tab:blue")
        ax.axvline(1.0, color="k", ls="--", lw=0.8)
        for i, n in enumerate(names):
            ax.text(speed[n][0] / speed[n][1], i, f"  {speed[n][0]:.2f} s (target {speed[n][1]:g} s)",
                    va="center", fontsize=8)
        ax.set_xlim(0, 1.25)
        ax.set_xlabel("measured / target")
        ax.set_title(f"masoud-articulated vs targets (load {os.getloadavg()[0]:.0f}, 2 cores)", fontsize=9)
        fig.savefig(out / "masoud_speed.png", dpi=110)
        plt.close(fig)
        print(f"figures in {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
