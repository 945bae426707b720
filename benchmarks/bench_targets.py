"""The performance targets of issue 11, each measured and printed next to its target.

    python3 benchmarks/bench_targets.py [--full] [--skip-demo] [--fresh] [--suite]

Figures are CPU seconds (user + system, children included), not wall time: the 2-core machines
this runs on are shared, and CPU time is what a loaded machine does not inflate (much). Each line
says PASS or MISS against the target:

- `shapegen --version` start-up ≤ 0.4 s;
- `shapegen emulate` of the ≈ 36 s Table 4 maneuver (hold 8 s, crane plant), whole process with a
  warm build cache ≥ 50× real time;
- one S7-200 emulation run (interrupt and scan strategies) ≥ 1000× real time;
- the band design of the paper's bands on the demo's 1 ms grid (no target: its CPU time);
- `shapegen demo --quick` ≤ 12 s CPU, and with ``--full`` the full demo ≤ 30 s CPU, both with
  the user's cache directory (builds, stored band designs and Cortex-M3 measurements: warm after
  a first run);
- with ``--fresh`` a first run into an empty cache directory (``--full --fresh``: the full demo,
  ≤ 40 s wall, the issue's first run on a fresh install; matplotlib's font cache is built by
  ``.ci/install``; its CPU time is printed without a target);
- with ``--suite`` the README's test command (``python3 -m pytest -n 2 -q``) into an empty cache
  directory, CI's condition: ≤ 180 s wall on an idle 2-core machine (a wall-time target, so run it
  on an idle machine; its CPU time is printed beside it).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _reference import reference_dir  # noqa: E402


def child_cpu(cmd, **kw):
    """(CPU s of the child process tree, CompletedProcess)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=1800, **kw)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed: {r.stderr.strip()[-500:]}")
    return cpu, r


def line(name, value, unit, target, ok):
    print(f"{name:58s} {value:10.3f} {unit:8s} target {target:12s} {'PASS' if ok else 'MISS'}")


def shapegen(*args):
    return [sys.executable, "-m", "shapegen", *map(str, args)]


def bench_startup():
    cpus = sorted(child_cpu(shapegen("--version"))[0] for _ in range(5))
    line("start-up: shapegen --version (median of 5)", cpus[2], "s CPU", "<= 0.4 s", cpus[2] <= 0.4)


def bench_emulate_process(table4):
    args = shapegen("emulate", table4, "--plant", "crane", "--hold", "8", "--json")
    child_cpu(args)                                   # warm the build cache
    runs = []
    for _ in range(3):
        cpu, r = child_cpu(args)
        doc = json.loads(r.stdout)
        span = doc["edges"][-1]["time_s"] + 20.0      # last edge + the 20 s residual window
        runs.append((cpu, span))
    cpu, span = sorted(runs)[1]
    line(f"emulate whole process, {span:.0f} s maneuver (median of 3)", span / cpu, "x real", ">= 50x",
         span / cpu >= 50)


def bench_s7(table4):
    """One S7-200 run (``emulate`` of the maneuver, no plant), native engine and interpreter."""
    from emulator.targets.psoc5lp import RenderedShaper
    from emulator.run import Setup, emulate
    from emulator.targets.s7200 import S7Target
    from shapegen.shaping.document import load_shaper
    t, a, meta = load_shaper(table4)
    saved = os.environ.get("SHAPEGEN_S7_ENGINE")
    try:
        with RenderedShaper(t, a, meta, "s7-200", 1000) as rs:
            s7 = S7Target(rs.directory)
            for strategy, scan in (("interrupt", (1.0, 1.0)), ("scan", (8.0, 12.0))):
                for engine in ("native", "compiled"):
                    os.environ["SHAPEGEN_S7_ENGINE"] = engine
                    setup = Setup(hold_s=8.0, plant="none", s7_strategy=strategy, scan_ms=scan)
                    emulate(s7, setup, seed=0)
                    cpus = []
                    for i in range(3):
                        c0 = time.process_time()
                        em = emulate(s7, setup, seed=i)
                        cpus.append(time.process_time() - c0)
                    span = float(em.level_times_s[-1]) + 20.0
                    c = sorted(cpus)[1]
                    name = f"S7-200 {strategy} run, {engine if engine == 'native' else 'interpreter'}, " \
                           f"{span:.0f} s emulated (median of 3)"
                    if engine == "native":      # the engine emulate runs: the target's
                        line(name, span / c, "x real", ">= 1000x", span / c >= 1000)
                    else:                       # the reference, for the ratio
                        print(f"{name:58s} {span / c:10.3f} x real   (the reference interpreter: no target)")
    finally:
        if saved is None:
            os.environ.pop("SHAPEGEN_S7_ENGINE", None)
        else:
            os.environ["SHAPEGEN_S7_ENGINE"] = saved


def bench_design():
    from shapegen.shaping.banddesign import design_band_command
    c0 = time.process_time()
    design_band_command([(0.085449, 0.146484), (0.458620, 0.555420)], 0.05, 0.2, tick_s=1e-3)
    c = time.process_time() - c0
    print(f"{'band design, paper bands, 1 ms grid (demo step 2)':58s} {c:10.3f} s CPU")


def bench_demo(quick: bool, fresh: bool = False):
    """One demo run; ``fresh``: into an empty cache directory (no build, no stored design or
    measurement: a first run after the install), else with the user's (warm) cache."""
    with tempfile.TemporaryDirectory(prefix="bench-targets-") as tmp:
        env = dict(os.environ)
        if fresh:
            cache = Path(tmp) / "cache"
            cache.mkdir(mode=0o700)
            env["SHAPEGEN_CACHE_DIR"] = str(cache)
        def demo(out):
            return shapegen("demo", "--out", Path(tmp) / out, "--json", *(["--quick"] if quick else []))
        if not fresh:
            # "Warm" must mean warm for this variant: the test suite or the other variant may have
            # evicted or never stored this one's builds, designs and measurements.
            child_cpu(demo("warm-up"), env=env)
        w0 = time.perf_counter()
        cpu, r = child_cpu(demo("out"), env=env)
        wall = time.perf_counter() - w0
        timing = json.loads((Path(tmp) / "out" / "results.json").read_text())["timing_s"]
    name = f"demo {'--quick' if quick else '(full)'}, {'empty' if fresh else 'warm'} cache"
    if fresh:
        # the first-run target is wall time; the CPU targets are for the demo a user reruns
        if not quick:
            line(f"{name}: first run, wall", wall, "s wall", "<= 40 s", wall <= 40.0)
        print(f"{name + ': CPU':58s} {cpu:10.3f} s CPU    (no target: it builds, designs and measures everything)")
    else:
        target = 12.0 if quick else 30.0
        line(f"{name}", cpu, "s CPU", f"<= {target:g} s", cpu <= target)
    print(f"    wall {wall:.1f} s, load {os.getloadavg()[0]:.1f}; steps (wall s): "
          + ", ".join(f"{k} {v:.1f}" for k, v in timing.items()))


def bench_suite():
    """The README's test command on an empty cache directory (CI's condition): wall ≤ 180 s."""
    with tempfile.TemporaryDirectory(prefix="bench-suite-") as tmp:
        env = {**os.environ, "SHAPEGEN_CACHE_DIR": tmp}
        w0 = time.perf_counter()
        cpu, r = child_cpu([sys.executable, "-m", "pytest", "-n", "2", "-q", "-p", "no:cacheprovider"], env=env)
        wall = time.perf_counter() - w0
    summary = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else ""
    line("test suite, -n 2, empty cache", wall, "s wall", "<= 180 s", wall <= 180.0)
    print(f"    {summary}; {cpu:.1f} s CPU, load {os.getloadavg()[0]:.1f} at the end")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="also the full demo (minutes)")
    ap.add_argument("--skip-demo", action="store_true", help="leave out the demo runs")
    ap.add_argument("--fresh", action="store_true",
                    help="also a first run into an empty cache directory (with --full: the full demo)")
    ap.add_argument("--suite", action="store_true",
                    help="also the test suite into an empty cache directory (minutes; run it idle)")
    args = ap.parse_args()
    table4 = str(reference_dir() / "table_4_convolved_command.csv")
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f} (figures are CPU time)")
    bench_startup()
    bench_emulate_process(table4)
    bench_s7(table4)
    bench_design()
    if not args.skip_demo:
        if args.fresh:
            bench_demo(quick=not args.full, fresh=True)
        bench_demo(quick=True)
        if args.full:
            bench_demo(quick=False)
    if args.suite:
        bench_suite()


if __name__ == "__main__":
    main()
