"""Build cache figures: ``shapegen emulate`` (psoc5lp; renders the SHAPER into a fresh
temporary directory every run, then host-builds it) and ``shapegen build`` with an empty
cache (cold), then with the entries of the first run (warm), then for another shaper
(``sibling``: a tree that differs in shaper_table.h, so only the units that include it are
compiled, the other objects come from the cache). Each run is a separate process; wall time
and the process's CPU time (user + sys of the child) are reported.

    python benchmarks/bench_cache.py [--runs 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _reference import reference_dir as _reference  # noqa: E402


def _timed(args, env, cwd) -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "shapegen", *map(str, args)], env=env, cwd=cwd,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"shapegen {' '.join(map(str, args))} failed: {proc.stderr.strip()}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="warm runs per command (default 3)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    shaper = _reference() / "table_4_convolved_command.csv"
    sibling = _reference() / "um_ei_low_0.1160hz.csv"
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        env = {**os.environ, "PYTHONPATH": str(ROOT), "SHAPEGEN_CACHE_DIR": str(tmp / "cache")}
        for src, fw in ((shaper, tmp / "fw"), (sibling, tmp / "fw2")):
            subprocess.run([sys.executable, "-m", "shapegen", "render", str(src), "--target", "psoc5lp",
                            "--out", str(fw)], env=env, check=True, capture_output=True)
        commands = {"emulate": (["emulate", shaper, "--target", "psoc5lp", "--json"],
                                ["emulate", sibling, "--target", "psoc5lp", "--json"]),
                    "build": (["build", tmp / "fw", "--json"], ["build", tmp / "fw2", "--json"])}
        for name, (cmd, other) in commands.items():
            env_cmd = {**env, "SHAPEGEN_CACHE_DIR": str(tmp / f"cache-{name}")}
            cold = _timed(cmd, env_cmd, tmp)
            warm = [_timed(cmd, env_cmd, tmp) for _ in range(args.runs)]
            near = _timed(other, env_cmd, tmp)
            out[name] = {"cold_wall_s": cold[0], "cold_cpu_s": cold[1],
                         "warm_wall_s": statistics.median(w for w, _ in warm),
                         "warm_cpu_s": statistics.median(c for _, c in warm),
                         "sibling_wall_s": near[0], "sibling_cpu_s": near[1]}
    if args.json:
        print(json.dumps(out, indent=2))
        return
    print(f"{'command':10s} {'cold wall':>10s} {'cold CPU':>9s} {'warm wall':>10s} {'warm CPU':>9s} "
          f"{'sibling wall':>13s} {'sibling CPU':>12s}")
    for name, r in out.items():
        print(f"{name:10s} {r['cold_wall_s']:9.2f}s {r['cold_cpu_s']:8.2f}s "
              f"{r['warm_wall_s']:9.2f}s {r['warm_cpu_s']:8.2f}s "
              f"{r['sibling_wall_s']:12.2f}s {r['sibling_cpu_s']:11.2f}s")


if __name__ == "__main__":
    main()
