"""Wall-clock time of `shapegen demo` (quick and full) on this machine, per step.

Usage: python benchmarks/bench_demo.py [--full] [--config FILE]
Prints the per-step times from results.json (``timing_s``) and the total wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(quick: bool, config: str | None) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as tmp:
        out = Path(tmp) / "out"
        cmd = [sys.executable, "-m", "shapegen", "demo", "--json", "--out", str(out)]
        cmd += ["--quick"] if quick else []
        cmd += ["--config", config] if config else []
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(proc.stderr[-2000:])
        res = json.loads(proc.stdout)
        size = (out / "report.html").stat().st_size
    return {"wall_s": wall, "timing_s": res["timing_s"], "report_bytes": size,
            "status": {k: v["status"] for k, v in res["steps"].items()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="also time the full demo")
    ap.add_argument("--config", help="configuration file (default: the Panamax crane)")
    a = ap.parse_args()
    print(f"cpus: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    for quick in ([True, False] if a.full else [True]):
        r = run(quick, a.config)
        print(f"demo {'--quick' if quick else '(full)'}: {r['wall_s']:.1f} s wall, report {r['report_bytes'] / 1e6:.2f} MB")
        for step, t in r["timing_s"].items():
            print(f"  {step:16s} {t:7.1f} s   {r['status'].get(step, '')}")


if __name__ == "__main__":
    main()
