"""The demo's figures: CPU time to write each PNG, plain ``savefig`` vs ``png_bytes``.

``savefig`` on a figure with a layout engine (constrained layout, or the placeholder that
``tight_layout()`` leaves) first draws the whole figure with drawing disabled so the engine can
place the axes, then draws it for real. ``shapegen.report.figures.png_bytes`` runs the engine
once and removes it, so the figure is drawn once, and encodes the pixels itself (an opaque
figure as RGB at zlib level 3). The demo's own figures now have fixed margins (no engine at
all), so for them the difference is the encoding. This benchmark builds the demo figures from
a real demo output (the numbers of its results.json, one emulation of its firmware) and writes
each both ways, checking that both PNGs decode to identical pixels.

Run: ``python3 benchmarks/bench_figures.py [--from DEMO_DIR] [--repeats N]`` from the repository
root; without ``--from`` it runs ``shapegen demo --quick`` into a temporary directory first.
"""

from __future__ import annotations

import argparse
import io
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from shapegen.report import demo_figures as dfig  # noqa: E402
from shapegen.report.figures import png_bytes, pyplot  # noqa: E402


def _figures(demo: Path):
    """(name, builder) for the demo's figures, from the demo's own numbers."""
    doc = json.loads((demo / "results.json").read_text())
    st = doc["steps"]
    m, sh, mv = st["modes"], st["shapers"], st["maneuvers"]
    bands = m["design_bands_hz"]
    commands = {n: (np.asarray(c["times_s"]), np.asarray(c["amplitudes"], float), c["label"])
                for n, c in sh["commands"].items() if "times_s" in c}
    names = list(commands)
    hoist = mv["hoisting"]
    lo, top = doc["config"]["envelope"]["hoisting_length_m"]     # the demo's default profile
    sched = mv["schedule"]
    out = [
        ("fig_modes", lambda: dfig.modes_figure(m["linear"]["rows"], m["multibody"]["rows"], bands)),
        ("fig_commands", lambda: dfig.commands_figure(commands, bands, sh["vtol"], sh["damping"])),
        ("fig_maneuvers", lambda: dfig.maneuvers_figure(pyplot(), mv["rows"], names)),
        ("fig_hoisting", lambda: dfig.hoisting_figure(hoist, top, max(lo, 0.5 * top), bands)),
        ("fig_schedule", lambda: dfig.schedule_figure(sched["segments"],
                                                      {"duration_s": sched["fallback_duration_s"]},
                                                      sched["rows"])),
    ]
    em = _emulation(demo, doc)
    if em is not None:
        from emulator.trace import trace_figure
        out.append(("emulation trace", lambda: trace_figure(em, "shapegen command on psoc5lp")))
    return out


def _emulation(demo: Path, doc: dict):
    """One emulation of the demo's shapegen/psoc5lp tree with the demo's setup (its trace figure)."""
    tree = demo / "firmware" / "shapegen" / "psoc5lp"
    if not tree.is_dir():
        return None
    from emulator.run import emulate
    from emulator.setup import setup_from_config
    from emulator.targets.psoc5lp import PsocTarget
    from shapegen.settings.config import default_config, load_config
    cfg = load_config(doc["config_file"]) if doc.get("config_file") else default_config()
    setup = setup_from_config(cfg, cfg["controller.tick_us"] * 1e-6, None)
    return emulate(PsocTarget(tree), setup, seed=cfg["disturbances.seed"])


def _legacy_png(fig) -> bytes:
    """savefig as the demo did before: the layout engine stays, savefig pays its pre-draw."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    pyplot().close(fig)
    return buf.getvalue()


def _pixels(png: bytes):
    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def _cpu(build, save, repeats: int) -> tuple[float, bytes]:
    times, png = [], b""
    for _ in range(repeats):
        c0 = time.process_time()
        png = save(build())
        times.append(time.process_time() - c0)
    return statistics.median(times), png


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--from", dest="demo", type=Path, help="a demo output directory")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        demo = args.demo
        if demo is None:
            demo = Path(tmp) / "demo"
            subprocess.run([sys.executable, "-m", "shapegen", "demo", "--quick", "--out", str(demo)],
                           cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        figures = _figures(demo)
        for _, build in figures:            # warm-up: fonts, imports, caches
            _legacy_png(build())
        print(f"{'figure':18s} {'before (ms CPU)':>16s} {'after (ms CPU)':>15s} {'saved':>7s}  PNG")
        total_a = total_b = 0.0
        same = True
        for name, build in figures:
            a, png_a = _cpu(build, _legacy_png, args.repeats)
            b, png_b = _cpu(build, png_bytes, args.repeats)
            total_a, total_b = total_a + a, total_b + b
            same_pixels = np.array_equal(_pixels(png_a), _pixels(png_b))
            same &= same_pixels
            print(f"{name:18s} {1e3 * a:16.0f} {1e3 * b:15.0f} {100 * (1 - b / a):6.0f} %  "
                  + ("identical pixels" if same_pixels else "DIFFERENT"))
        print(f"{'total':18s} {1e3 * total_a:16.0f} {1e3 * total_b:15.0f} "
              f"{100 * (1 - total_b / total_a):6.0f} %  (median of {args.repeats}, build + write)")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
