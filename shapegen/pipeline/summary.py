"""The human summary on stdout (and the report's Summary bullets): one or two lines per step,
the headline numbers quoted from results.json, or the reason a step did not run."""

from __future__ import annotations

import os
from pathlib import Path


def summary_lines(results: dict, out: str | os.PathLike) -> list[str]:
    """The human summary on stdout: one or two lines per step, the report's headline numbers."""
    st = results["steps"]
    lines = [f"shapegen demo ({'quick' if results['quick'] else 'full'}) -> {Path(out) / 'report.html'}"]

    def status(key: str) -> str | None:
        s = st.get(key, {})
        return None if s.get("status") == "ok" else f"{s.get('status', 'not run')}: {s.get('reason', '')}"

    m = st.get("modes", {})
    if status("modes"):
        lines.append(f"1 modes      {status('modes')}")
    else:
        for model in ("linear", "multibody"):
            b = m.get(model, {}).get("bands")
            if b:
                lines.append(f"1 modes      {model:9s} f1 {b['f1_hz'][0]:.4f}-{b['f1_hz'][1]:.4f} Hz, "
                             f"f2 {b['f2_hz'][0]:.4f}-{b['f2_hz'][1]:.4f} Hz")
    if status("shapers"):
        lines.append(f"2 commands   {status('shapers')}")
    else:
        for name, c in st["shapers"]["commands"].items():
            if c.get("status") == "unavailable":
                lines.append(f"2 commands   {name:9s} unavailable: {c['reason']}")
                continue
            lines.append(f"2 commands   {name:9s} {c['toggles']:3d} toggles, {c['duration_s']:.3f} s, "
                         f"min interval {c['min_interval_s']:.3f} s, worst V per band "
                         + " / ".join(f"{100 * v:.1f} %" for v in c["worst_v_per_band_quantized"]))
    mv = st.get("maneuvers", {})
    if status("maneuvers"):
        lines.append(f"3 maneuvers  {status('maneuvers')}")
    else:
        for name, sm in mv.get("summary", {}).items():
            lines.append(f"3 maneuvers  {name:9s} residual {sm['min_pp_m']:.3g}-{sm['max_pp_m']:.3g} m p-p, "
                         f"reduction ≥ {sm['min_reduction_pct']:.1f} %" if sm.get("min_reduction_pct") is not None
                         else f"3 maneuvers  {name:9s} residual {sm['min_pp_m']:.3g}-{sm['max_pp_m']:.3g} m p-p")
        hs = mv.get("hoisting", {}).get("rows", [])
        for name in dict.fromkeys(r["command"] for r in hs):
            sel = [r for r in hs if r["command"] == name]
            lines.append(f"3 hoisting   {name:9s} residual {max(r['hoisting_pp_m'] for r in sel):.3g} m p-p "
                         f"hoisting vs {max(r['constant_end_pp_m'] for r in sel):.3g} m held at the end length")
        sc = mv.get("schedule")
        if sc:
            crit = sc["criterion"]["model"]
            lines.append(f"3 schedule   {len(sc['segments'])} ℓ segments, worst {sc['worst_duration_s']:.3f} s, "
                         f"mean {sc['mean_duration_s']:.3f} s vs fixed {sc['fallback_duration_s']:.3f} s "
                         f"({sc['saving_pct']['worst']:.1f} % / {sc['saving_pct']['mean']:.1f} % shorter), "
                         f"residual ≤ 1.1 × fixed at {len(sc['rows']) - crit['failures']}/{len(sc['rows'])} "
                         f"configurations")
    fw = st.get("firmware", {})
    if status("firmware"):
        lines.append(f"4 firmware   {status('firmware')}")
    else:
        for line in fw.get("summary_lines", []):
            lines.append(f"4 firmware   {line}")
    em = st.get("emulation", {})
    if status("emulation"):
        lines.append(f"5 emulation  {status('emulation')}")
    else:
        for line in em.get("summary_lines", []):
            lines.append(f"5 emulation  {line}")
    lines.append(f"6 report     {len(results['files'])} files, {results['timing_s'].get('total', 0):.1f} s")
    return lines
