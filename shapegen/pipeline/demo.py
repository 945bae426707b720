"""The whole job in one pipeline: envelope → bands → commands → maneuvers → firmware → emulation → report.

``shapegen demo`` runs, for one configured crane or lab rig (the paper's Panamax crane by
default):

1. the payload's modes over the operating envelope, linear and multibody → the two bands;
2. the paper's convolved UM-EI command and shapegen's configured (band-guaranteed) command side
   by side: toggles, duration, shortest interval, worst V per band, before and after the tick;
3. the nonlinear maneuver sweep (16 m at 2 m/s on the crane) for both → residual table;
4. rendering both firmware targets and building the PSoC one (sizes, ISR cost vs an FIR);
5. emulating both targets with realistic disturbances, and a small Monte Carlo;
6. ``DIR/report.html`` (self-contained) with the PNGs, CSVs, ``results.json``, VCD and the
   rendered firmware trees.

Each step calls the module that owns the work (dynamics, shapers, firmware, emulator); this
module only sequences them, keeps their numbers in one JSON document and lays out the report.
A step whose module is not available says so in the report and in ``results.json``
(``"status": "unavailable"``) instead of showing numbers that were not computed. Everything
is seeded, so two runs with one configuration give identical ``results.json`` apart from
``timing_s``.
"""

from __future__ import annotations

import csv
import importlib
import io
import json
import math
import os
import re
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from shapegen._version import __version__
from shapegen.settings.config import Config
from shapegen.errors import UserError
from shapegen.fileio import (atomic_directory, check_output_dir, output_files, write_json_atomic,
                     write_text_atomic)
from shapegen.report.html import Num, Report, Section

RESULTS_FORMAT = "shapegen.demo/1"
V_GRID_POINTS = 4001          # dense frequency grid for "worst V in the band"
QUICK_GRID = 2                # ℓ and R points of the --quick envelope (its corners)
QUICK_RUNS = 4                # Monte Carlo runs of the --quick demo (per target)
SCHEDULE_MAX_SEGMENTS = 4     # the full demo's hoist schedule: auto over 1 … 4 segments


class StepUnavailable(Exception):
    """A step's module is not (yet) part of this installation: reported, never faked."""


def _need(module: str, *names: str):
    """Import the dotted ``module`` and return the named attributes."""
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise StepUnavailable(f"module {exc.name} is not available in this installation") from None
    missing = [n for n in names if not hasattr(mod, n)]
    if missing:
        raise StepUnavailable(f"{mod.__name__} has no {', '.join(missing)}")
    out = tuple(getattr(mod, n) for n in names)
    return out[0] if len(out) == 1 else out


def _jsonable(x: Any) -> Any:
    """numpy scalars/arrays → Python; non-finite floats → None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    write_text_atomic(path, buf.getvalue())


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


# Line style of each command in the maneuver figure: unshaped, then the shaped commands in order.
MANEUVER_STYLES = (("-", "solid"), ("--", "dashed"), (":", "dotted"))


def maneuvers_figure(plt, rows, names):
    """Residual sway (left) and reduction (right) vs ℓ: one colour per R, one line style per
    command. Each panel's legend names both encodings, so either panel reads alone."""
    from matplotlib.lines import Line2D

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    offsets = sorted({r["offset_m"] for r in rows})
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
    shaped_styles = [ls for ls, _ in MANEUVER_STYLES[1:len(names) + 1]]
    for c, R in zip(colors, offsets):
        sel = sorted((r for r in rows if r["offset_m"] == R), key=lambda r: r["length_m"])
        L = [r["length_m"] for r in sel]
        ax.semilogy(L, [r["unshaped_pp_m"] for r in sel], "-o", color=c, ms=3)
        for nm, ls in zip(names, shaped_styles):
            ax.semilogy(L, [max(r[f"{nm}_pp_m"], 1e-6) for r in sel], ls, color=c)
            ax2.plot(L, [r[f"{nm}_reduction_pct"] for r in sel], ls + "o", color=c, ms=3)
    by_colour = [Line2D([], [], color=c, lw=2, label=f"R = {R:.3g} m") for c, R in zip(colors, offsets)]

    def by_style(commands):
        return [Line2D([], [], color="0.35", ls=ls, label=f"{nm} ({word})")
                for nm, (ls, word) in commands]
    styled = list(zip(["unshaped", *names], MANEUVER_STYLES))
    # R inside (where the left panel leaves room, as before), the line styles in one row
    # above each panel.
    for a, commands in ((ax2, styled[1:]), (ax, styled)):
        a.legend(handles=by_style(commands), fontsize=7, ncol=len(commands), loc="lower left",
                 bbox_to_anchor=(0, 1.0), frameon=False)
    styles = ax.get_legend()
    ax.legend(handles=by_colour, fontsize=7, loc="upper left")
    ax.add_artist(styles)            # a second legend replaces the first unless re-added
    styles.set_clip_on(False)        # add_artist clips to the axes; this one sits above them
    ax.set_xlabel("hoisting length ℓ (m)")
    ax.set_ylabel("residual sway p-p (m)")
    ax.grid(alpha=0.3, which="both")
    ax2.set_xlabel("hoisting length ℓ (m)")
    ax2.set_ylabel("reduction (%)")
    ax2.grid(alpha=0.3)
    return fig


@dataclass
class Demo:
    """One run of the pipeline into ``out`` (a fresh directory)."""

    cfg: Config
    out: Path
    quick: bool = False
    progress: Callable[[str], None] = lambda msg: None
    results: dict = field(default_factory=dict)
    report: Report | None = None

    # Shared state between steps -----------------------------------------------------------
    commands: dict = field(default_factory=dict)      # name → (times, amps, label)
    bands_hz: list = field(default_factory=list)

    @property
    def lengths_m(self) -> np.ndarray:
        return np.linspace(*self.cfg["envelope.hoisting_length_m"], QUICK_GRID) if self.quick \
            else self.cfg.lengths_m

    @property
    def offsets_m(self) -> np.ndarray:
        return np.linspace(*self.cfg["envelope.offset_m"], QUICK_GRID) if self.quick \
            else self.cfg.offsets_m

    @property
    def tick_s(self) -> float:
        return self.cfg["controller.tick_us"] * 1e-6

    def path(self, *parts: str) -> Path:
        p = self.out.joinpath(*parts)
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def rel(self, p: Path) -> str:
        return p.relative_to(self.out).as_posix()

    # ------------------------------------------------------------------------------------
    def run(self) -> dict:
        cfg = self.cfg
        self.report = Report(f"shapegen demo — {cfg['rig.name']}",
                             "Unity-magnitude anti-sway shaping, from the payload's modes to the "
                             "emulated firmware." + (" Quick variant (reduced grids)." if self.quick else ""))
        self.results = {
            "format": RESULTS_FORMAT, "shapegen_version": __version__, "quick": self.quick,
            "config_file": str(cfg.path) if cfg.path else None, "config": cfg.as_dict(),
            "steps": {}, "files": [], "timing_s": {},
        }
        self._intro()
        steps = [("modes", "Modes over the operating envelope", self.step_modes),
                 ("shapers", "Commands: the paper's convolved UM-EI and shapegen's design", self.step_shapers),
                 ("maneuvers", "Nonlinear maneuver sweep", self.step_maneuvers),
                 ("firmware", "Firmware: rendered, built, measured", self.step_firmware),
                 ("emulation", "Emulated controllers with realistic disturbances", self.step_emulation)]
        for i, (key, title, fn) in enumerate(steps, start=1):
            section = self.report.section(f"{i}. {title}")
            t0 = time.perf_counter()
            self.progress(f"[{i}/6] {title} ...")
            try:
                data = fn(section) or {}
                data = {"status": "ok", **data}
            except StepUnavailable as exc:
                section.unavailable(f"Step {i}", str(exc))
                data = {"status": "unavailable", "reason": str(exc)}
            except UserError as exc:
                raise UserError(f"step {i} ({key}): {exc}{self._config_hint(str(exc))}") from None
            except Exception as exc:  # a bug in a step: report it, keep the other steps
                tb = traceback.format_exc()
                write_text_atomic(self.path("logs", f"step{i}_{key}.txt"), tb)
                reason = f"{exc.__class__.__name__}: {exc} (traceback in logs/step{i}_{key}.txt)"
                section.unavailable(f"Step {i}", f"it failed — {reason}")
                data = {"status": "failed", "reason": reason}
            dt = time.perf_counter() - t0
            self.results["steps"][key] = _jsonable(data)
            self.results["timing_s"][key] = round(dt, 3)
            self.progress(f"[{i}/6] {title}: {data['status']} ({dt:.1f} s)")
        self.progress("[6/6] writing report.html, results.json ...")
        self._files_section()
        summary = self.report.insert_section(0, "Summary")
        summary.paragraph("What each step found (details, tables and figures below). A step marked "
                          "unavailable or failed was not computed; no number stands in for it.")
        names = {"1": "modes", "2": "commands", "3": "maneuvers", "4": "firmware", "5": "emulation"}
        bullets = []
        for line in summary_lines(self.results, self.out)[1:-1]:
            step, _, rest = line.partition(" ")
            bullets.append(f"Step {step}, {' '.join(rest.split()[1:]) if rest.split()[0] == names.get(step) else rest}")
        self.report.bullets(summary, bullets)
        write_json_atomic(self.path("results.json"), _jsonable(self.results))
        self.report.write(self.path("report.html"))
        return self.results

    def _config_hint(self, message: str) -> str:
        """Point a step's option-named error at the configuration keys that set those options."""
        if self.cfg.path is None:
            return ""
        from shapegen.settings.config import CLI_MAP
        wheres = []
        for m in CLI_MAP:
            if re.search(re.escape(m.option) + r"(?![\w-])", message):
                for k in m.keys:
                    w = self.cfg.where(*k.split(".", 1))
                    if w not in wheres:
                        wheres.append(w)
        return f" (set in the configuration: {'; '.join(wheres)})" if wheres else ""

    def _intro(self) -> None:
        cfg = self.cfg
        s = self.report.section("The machine")
        src = f"configuration file {cfg.path}" if cfg.path else "the built-in default (the paper's Panamax crane)"
        s.paragraph(f"Configuration: {src}. Every number below is also in results.json "
                    "(each table cell carries its JSON pointer).")
        p = "/config"
        rows = [
            ("container mass m", Num(cfg["payload.container_mass_kg"], "g", f"{p}/payload/container_mass_kg"), "kg"),
            ("spreader mass m_s", Num(cfg["payload.spreader_mass_kg"], "g", f"{p}/payload/spreader_mass_kg"), "kg"),
            ("container height a", Num(cfg["payload.container_height_m"], "g", f"{p}/payload/container_height_m"), "m"),
            ("container width d (along travel)", Num(cfg["payload.container_width_m"], "g",
                                                     f"{p}/payload/container_width_m"), "m"),
            ("hoisting length ℓ", f"{cfg['envelope.hoisting_length_m'][0]:g} … "
                                  f"{cfg['envelope.hoisting_length_m'][1]:g}", "m"),
            ("offset R", f"{cfg['envelope.offset_m'][0]:g} … {cfg['envelope.offset_m'][1]:g}", "m"),
            ("maneuver", f"{cfg['maneuver.distance_m']:g} m at {cfg['maneuver.trolley_speed_m_s']:g} m/s, "
                         f"then {cfg['maneuver.settle_s']:g} s", ""),
            ("controller tick", Num(cfg["controller.tick_us"], "d", f"{p}/controller/tick_us"), "µs"),
        ]
        s.table(["parameter", "value", "unit"], rows)

    # ------------------------------------------------------------------------------------
    # Step 1
    # ------------------------------------------------------------------------------------
    def step_modes(self, s: Section) -> dict:
        cfg = self.cfg
        linear_sweep, multibody_sweep = _need("shapegen.dynamics.envelope", "linear_sweep", "multibody_sweep")
        base = cfg.crane()
        lin = linear_sweep(base, self.lengths_m, self.offsets_m)
        lin_rows = lin.rows()
        out: dict = {"linear": {"rows": lin_rows, "bands": lin.bands(), "summary": lin.summary()}}
        _write_csv(self.path("modes_linear.csv"), lin_rows)
        mb = multibody_sweep(base, self.lengths_m, self.offsets_m, progress=False)
        mb_rows = mb.rows()
        out["multibody"] = {"rows": mb_rows, "bands": mb.bands(), "summary": mb.summary()}
        _write_csv(self.path("modes_multibody.csv"), mb_rows)

        # The bands the design must cover: the envelope's own (multibody), widened by the
        # configured margin (the default), or the configured ones (e.g. the paper's eqs. 21-22).
        found = out["multibody"]["bands"]
        from shapegen.settings.config import design_bands_hz
        self.bands_hz = design_bands_hz(cfg, found)
        margin = cfg["shaper.band_margin_pct"]
        if cfg["shaper.bands_hz"]:
            source = "configuration [shaper] bands_hz"
        else:
            source = "envelope" + (f" ± {margin:g} %" if margin else "")
            out["design_band_margin_pct"] = margin
        out["design_bands_hz"] = self.bands_hz
        out["design_bands_source"] = source
        covered = [bool(lo <= found[key][0] and found[key][1] <= hi)
                   for (lo, hi), key in zip(self.bands_hz, ("f1_hz", "f2_hz"))]
        out["design_bands_cover_envelope"] = covered

        # Report
        s.paragraph(f"Grid: {len(self.lengths_m)} hoisting lengths × {len(self.offsets_m)} offsets"
                    + (" (quick)" if self.quick else "") + ". Linear: the double pendulum linearised "
                    "from the Lagrangian (paper Appendix A). Multibody: free decay of the nonlinear "
                    "model from a 2° perturbation, spectral peak with sub-bin interpolation.")
        rows = []
        for name, key in (("linear", "linear"), ("multibody", "multibody")):
            b = out[key].get("bands")
            if not b:
                continue
            rows.append([name] + [Num(b[m][j], ".5f", f"/steps/modes/{key}/bands/{m}/{j}")
                                  for m in ("f1_hz", "f2_hz") for j in (0, 1)])
        rows.append(["design (" + source + ")"]
                    + [Num(self.bands_hz[i][j], ".5f", f"/steps/modes/design_bands_hz/{i}/{j}")
                       if i < len(self.bands_hz) else "— (not targeted)" for i in (0, 1) for j in (0, 1)])
        s.table(["model", "f1 min (Hz)", "f1 max (Hz)", "f2 min (Hz)", "f2 max (Hz)"], rows,
                caption="Mode bands over the envelope", table_id="bands")
        if not cfg["shaper.bands_hz"]:
            s.paragraph("Design bands: the multibody bands found over this envelope, each widened by "
                        f"{margin:g} % on both sides ([shaper] band_margin_pct; the default, 2 %, is this "
                        "model's largest disagreement with the paper's Simscape bands): " + "; ".join(f"f{i + 1} {lo:.5f}–{hi:.5f} Hz"
                                            for i, (lo, hi) in enumerate(self.bands_hz))
                        + ". shapegen's command is designed for them; the paper's command keeps the "
                        "paper's design frequencies and is evaluated on the same bands.")
        for i, ok in enumerate(covered):
            if not ok:
                s.note(f"The design band of mode {i + 1} does not cover the frequencies found over the "
                       f"envelope: the guarantee of step 2 does not hold everywhere.")
        fig = self._plot_modes(lin_rows, mb_rows)
        s.figure(fig, "f1 and f2 over the envelope (lines: linear, markers: multibody); shaded: design bands")
        try:
            plot_frequency_maps = _need("shapegen.report.dynamics_plots", "plot_frequency_maps")
            p7 = self.path("fig_frequency_maps.png")
            plot_frequency_maps(mb.lengths_m, mb.offsets_m, mb.f1_hz, mb.f2_hz, p7, "hoisting length ℓ [m]",
                                "R [m]", f1_ref_hz=lin.f1_hz, f2_ref_hz=lin.f2_hz,
                                title="multibody frequencies and the linear model's relative error")
            self.results["files"].append(self.rel(p7))
            s.figure(p7, "Like the paper's Figure 7: multibody f1, f2 over (ℓ, R) and the linear model's "
                         "relative error against them")
        except StepUnavailable as exc:
            s.unavailable("The frequency maps", str(exc))
        try:
            small_angle_validity = _need("shapegen.dynamics.linear", "small_angle_validity")
            plot_validity_map = _need("shapegen.report.dynamics_plots", "plot_validity_map")
            n = 40 if self.quick else 120
            vmap = small_angle_validity(np.linspace(2.0, 100.0, n), np.linspace(0.1, 0.6, n // 3),
                                        cfg["payload.container_height_m"], cfg["payload.container_width_m"])
            p4 = self.path("fig_validity_map.png")
            plot_validity_map(vmap, p4)
            self.results["files"].append(self.rel(p4))
            rho = [cfg["envelope.hoisting_length_m"][0] / cfg["envelope.offset_m"][1],
                   cfg["envelope.hoisting_length_m"][1] / cfg["envelope.offset_m"][0]]
            out["envelope_rho"] = rho
            out["envelope_mu"] = base.mu
            s.figure(p4, f"Like the paper's Figure 4: where the small-angle model stays within "
                         f"{vmap.limit_deg:g}° under the unit trolley impulse; this envelope spans "
                         f"ρ = {rho[0]:.3g}…{rho[1]:.3g} at μ = {base.mu:.3g}")
        except StepUnavailable as exc:
            s.unavailable("The small-angle validity map", str(exc))
        self.results["files"] += ["modes_linear.csv"] + (["modes_multibody.csv"] if mb_rows else [])
        return out

    def _plot_modes(self, lin_rows, mb_rows) -> Path:
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
        offsets = sorted({r["offset_m"] for r in lin_rows})
        colors = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
        for i, (ax, key) in enumerate(zip(axes, ("f1_hz", "f2_hz"))):
            if i < len(self.bands_hz):
                ax.axhspan(*self.bands_hz[i], color="tab:orange", alpha=0.15, label="design band")
            for c, r in zip(colors, offsets):
                pts = sorted((x["length_m"], x[key]) for x in lin_rows if x["offset_m"] == r)
                ax.plot(*zip(*pts), color=c, label=f"R = {r:.3g} m")
                if mb_rows:
                    pts = sorted((x["length_m"], x[key]) for x in mb_rows if x["offset_m"] == r)
                    ax.plot(*zip(*pts), "o", mfc="none", color=c, ms=6)
            ax.set_xlabel("hoisting length ℓ (m)")
            ax.set_ylabel(f"{key[:2]} (Hz)")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        axes[0].set_title("global pendular mode f1")
        axes[1].set_title("spreader–container ringing f2")
        p = self.path("fig_modes.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        self.results["files"].append(self.rel(p))
        return p

    # ------------------------------------------------------------------------------------
    # Step 2
    # ------------------------------------------------------------------------------------
    def step_shapers(self, s: Section) -> dict:
        cfg = self.cfg
        if not self.bands_hz:     # step 1 failed: the configured bands, or the linear envelope's
            from shapegen.settings.config import design_bands_hz
            self.bands_hz = design_bands_hz(cfg)
        worst_in_band = _need("shapegen.shaping.sensitivity", "worst_in_band")
        shaper_document, save_shaper, is_um = _need("shapegen.shaping.document", "shaper_document", "save_shaper",
                                                    "is_unity_magnitude")
        quantize_to_ticks, min_safe_hold, hold_is_safe = _need("shapegen.shaping.grid", "quantize_to_ticks", "min_safe_hold",
                                                               "hold_is_safe")
        freqs = cfg["shaper.design_frequencies_hz"]
        vtol, zeta = cfg["shaper.vtol"], cfg["shaper.damping"]

        # The paper's method: one UM-EI per design frequency, convolved (§3, Table 4).
        um_ei = _need("shapegen.shaping.shapers", "um_ei")
        convolve = _need("shapegen.shaping.convolution", "convolve")
        factors = [um_ei(f, zeta, vtol) for f in freqs]
        paper = _as_pair(convolve(*factors))
        self.commands["paper"] = (*paper, f"convolved UM-EI at {', '.join(f'{f:g}' for f in freqs)} Hz")

        # shapegen's configured command (band-guaranteed by default).
        missing = None
        try:
            t0 = time.perf_counter()
            t, a, label, design_report = self._configured_command(paper, convolve)
            design_s = time.perf_counter() - t0
            self.commands["shapegen"] = (np.asarray(t, float), np.asarray(a, float), label)
        except StepUnavailable as exc:
            missing = str(exc)
            s.unavailable("shapegen's configured command", missing)

        out: dict = {"bands_hz": self.bands_hz, "vtol": vtol, "damping": zeta,
                     "tick_s": self.tick_s, "commands": {}}
        for name, (t, a, label) in self.commands.items():
            tq = quantize_to_ticks(t, self.tick_s, option="[controller] tick_us") * self.tick_s
            worst = [worst_in_band(t, a, b, zeta, V_GRID_POINTS) for b in self.bands_hz]
            worst_q = [worst_in_band(tq, a, b, zeta, V_GRID_POINTS) for b in self.bands_hz]
            gaps = np.diff(t)
            doc = shaper_document(t, a, label=label, bands_hz=self.bands_hz,
                                  worst_v_per_band=worst, worst_v_per_band_quantized=worst_q)
            p = self.path("shapers", f"{name}.json")
            save_shaper(p, doc)
            _write_csv(self.path("shapers", f"{name}.csv"),
                       [{"amplitude": int(round(x)), "time_s": f"{y:.6f}"} for x, y in zip(a, t)])
            self.results["files"] += [self.rel(p), f"shapers/{name}.csv"]
            out["commands"][name] = {
                "label": label, "toggles": int(t.size), "duration_s": float(t[-1] - t[0]),
                "min_interval_s": float(gaps.min()) if gaps.size else None,
                "unity_magnitude": bool(is_um(a)),
                "worst_v_per_band": worst, "worst_v_per_band_quantized": worst_q,
                "meets_vtol": bool(max(worst_q) <= vtol + 1e-9),
                "min_safe_hold_s": float(min_safe_hold(t)),
                "test_hold_is_safe": bool(hold_is_safe(t, cfg.press_hold_s)),
                "file": self.rel(p),
                "times_s": t.tolist(), "amplitudes": a.tolist(),
            }
        if missing:
            out["commands"]["shapegen"] = {"status": "unavailable", "reason": missing}
        else:
            self.results["timing_s"]["shapegen_design"] = round(design_s, 3)
        if not missing and design_report:
            # Wall-clock figures go to timing_s: results.json must not change from run to run.
            out["commands"]["shapegen"]["design_report"] = _jsonable(
                {k: v for k, v in design_report.items() if not k.endswith("time_s")
                 and (not isinstance(v, (list, np.ndarray)) or len(v) < 200)})

        # Report
        s.paragraph(f"Both commands are unity magnitude (the drive is only switched on or off). "
                    f"Design bands: " + "; ".join(f"{lo:.4f}–{hi:.4f} Hz" for lo, hi in self.bands_hz)
                    + f"; tolerance V ≤ {vtol:g}; minimum interval {cfg['shaper.min_interval_s']:g} s "
                    f"for shapegen's design. V is evaluated on a {V_GRID_POINTS}-point grid per band, "
                    f"before and after rounding the toggles to the {self.tick_s * 1e3:g} ms tick.")
        rows = []
        for name in self.commands:
            c, p = out["commands"][name], f"/steps/shapers/commands/{name}"
            rows.append([c["label"], Num(c["toggles"], "d", f"{p}/toggles"),
                         Num(c["duration_s"], ".3f", f"{p}/duration_s"),
                         Num(c["min_interval_s"], ".3f", f"{p}/min_interval_s")]
                        + [Num(v, ".4f", f"{p}/worst_v_per_band/{i}") for i, v in enumerate(c["worst_v_per_band"])]
                        + [Num(v, ".4f", f"{p}/worst_v_per_band_quantized/{i}")
                           for i, v in enumerate(c["worst_v_per_band_quantized"])]
                        + [c["meets_vtol"], Num(c["min_safe_hold_s"], ".3f", f"{p}/min_safe_hold_s")])
        cols = (["command", "toggles", "duration (s)", "min interval (s)"]
                + [f"worst V band {i + 1}" for i in range(len(self.bands_hz))]
                + [f"worst V band {i + 1} @tick" for i in range(len(self.bands_hz))]
                + ["meets Vtol", "min safe hold (s)"])
        s.table(cols, rows, caption="The two commands side by side", table_id="commands")
        for name in self.commands:
            c = out["commands"][name]
            hold = cfg.press_hold_s
            if hold >= c["min_safe_hold_s"]:
                continue
            what = (f"{c['label']}: the test maneuver's joystick hold ({hold:g} s = "
                    f"{cfg['maneuver.distance_m']:g} m at {cfg['maneuver.trolley_speed_m_s']:g} m/s) is "
                    f"shorter than this command's minimum safe hold ({c['min_safe_hold_s']:.3f} s). ")
            if c["test_hold_is_safe"]:
                what += ("This particular hold happens to keep the superposed command 0/1, so the ideal "
                         "maneuvers of step 3 are exact; the generated firmware, which defers every "
                         "release earlier than the minimum safe hold, runs the press transition to its "
                         "end first (step 5), so the trolley travels further than the configured distance.")
            else:
                what += ("At this hold the release transition would overlap the press transition's OFF "
                         "intervals (reverse motion): step 3 simulates the superposition as commanded, "
                         "the firmware (step 5) defers the release instead.")
            s.note(what)
        from shapegen.settings.config import PAPER_DESIGN_FREQUENCIES_HZ
        if list(freqs) == PAPER_DESIGN_FREQUENCIES_HZ and vtol == 0.05 and zeta == 0.0:
            s.note("The paper's command is recomputed here with its method — exact UM-EI designs at the "
                   "design frequencies, convolved — rather than copied from its Table 4, whose instants "
                   "come from the tabulated Pao–Singhose fits: the two agree within a few milliseconds "
                   "(0.002 periods), but Table 4's closest toggles are 70 ms apart where the exact "
                   f"designs give {1e3 * out['commands']['paper']['min_interval_s']:.0f} ms.")
        s.figure(self._plot_commands(), "Residual vibration V(f) of both commands, design bands shaded, "
                 "tolerance dashed; below: the bang–off–bang velocity commands")
        return out

    def _configured_command(self, paper, convolve):
        """The command ``[shaper] kind`` asks for: (times, amps, label, design report)."""
        cfg = self.cfg
        kind, freqs = cfg["shaper.kind"], cfg["shaper.design_frequencies_hz"]
        vtol, zeta = cfg["shaper.vtol"], cfg["shaper.damping"]
        if kind == "band":
            design_band_command = _need("shapegen.shaping.banddesign", "design_band_command")
            t, a, rep = design_band_command(
                self.bands_hz, vtol, cfg["shaper.min_interval_s"],
                max_impulses=cfg["shaper.max_impulses"] or None, damping=zeta, tick_s=self.tick_s)
            return t, a, "band-guaranteed (shapegen)", rep
        if kind == "convolved":
            return paper[0], paper[1], "convolved UM-EI (as configured)", {}
        design_shaper = _need("shapegen.shaping.shapers", "design_shaper")
        parts = [design_shaper(kind, f, zeta, vtol) for f in freqs]
        t, a = _as_pair(convolve(*parts))
        return t, a, f"{kind} at {', '.join(f'{f:g}' for f in freqs)} Hz", {}

    def _plot_commands(self) -> Path:
        plt = _plt()
        from shapegen.shaping.sensitivity import residual_vibration
        hi = max(b[1] for b in self.bands_hz)
        f = np.linspace(0.2 * min(b[0] for b in self.bands_hz), 1.5 * hi, 3000)
        fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 6.2), constrained_layout=True,
                                      gridspec_kw={"height_ratios": [2, 1.2]})
        for lo, up in self.bands_hz:
            ax.axvspan(lo, up, color="tab:orange", alpha=0.15)
        ax.axhline(100 * self.cfg["shaper.vtol"], color="k", ls="--", lw=1, label="tolerance")
        for i, (name, (t, a, label)) in enumerate(self.commands.items()):
            ax.plot(f, 100 * residual_vibration(t, a, f, self.cfg["shaper.damping"]), label=label)
            tt = np.concatenate([[-0.5], t, [t[-1] + 1.0]])
            lvl = np.concatenate([[0.0], np.cumsum(a), [np.sum(a)]])
            ax2.step(tt, lvl * 0.9 + 1.1 * i, where="post", label=label)
        ax.set_ylim(0, 40)
        ax.set_xlabel("frequency (Hz)")
        ax.set_ylabel("residual vibration V (%)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax2.set_xlabel("time from the joystick press (s)")
        ax2.set_yticks([])
        ax2.set_ylabel("drive ON/OFF")
        ax2.legend(fontsize=8, loc="lower right")
        p = self.path("fig_commands.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        self.results["files"].append(self.rel(p))
        return p

    # ------------------------------------------------------------------------------------
    # Step 3
    # ------------------------------------------------------------------------------------
    def step_maneuvers(self, s: Section) -> dict:
        cfg = self.cfg
        if not self.commands:
            raise StepUnavailable("no commands (step 2 did not run)")
        batch, configurations = _need("shapegen.dynamics.envelope", "maneuver_residuals_batch", "configurations")
        configs = configurations(cfg.crane(), self.lengths_m, self.offsets_m)
        dist, speed, settle = (cfg["maneuver.distance_m"], cfg["maneuver.trolley_speed_m_s"],
                               cfg["maneuver.settle_s"])
        # One batched integration per command over every configuration (fixedstep.py).
        shapes = [("unshaped", None, None)] + [(n, t.tolist(), a.tolist()) for n, (t, a, _) in self.commands.items()]
        res = [pp for _, t, a in shapes for pp in batch(configs, t, a, dist, speed, settle)]
        n = len(configs)
        rows = []
        for k, c in enumerate(configs):
            row = {"length_m": c.hoisting_length_m, "offset_m": c.offset_m, "unshaped_pp_m": res[k]}
            for j, (name, _, _) in enumerate(shapes[1:], start=1):
                pp = res[j * n + k]
                row[f"{name}_pp_m"] = pp
                row[f"{name}_reduction_pct"] = 100.0 * (1.0 - pp / res[k]) if res[k] > 0 else None
            rows.append(row)
        _write_csv(self.path("maneuvers.csv"), rows)
        self.results["files"].append("maneuvers.csv")
        summary = {"unshaped": {"min_pp_m": min(r["unshaped_pp_m"] for r in rows),
                                "max_pp_m": max(r["unshaped_pp_m"] for r in rows)}}
        for name in self.commands:
            red = [r[f"{name}_reduction_pct"] for r in rows if r[f"{name}_reduction_pct"] is not None]
            summary[name] = {"min_pp_m": min(r[f"{name}_pp_m"] for r in rows),
                             "max_pp_m": max(r[f"{name}_pp_m"] for r in rows),
                             "min_reduction_pct": min(red) if red else None,
                             "median_reduction_pct": float(np.median(red)) if red else None}
        out = {"distance_m": dist, "speed_m_s": speed, "settle_s": settle, "rows": rows, "summary": summary}

        s.paragraph(f"Nonlinear multibody model, {dist:g} m at {speed:g} m/s (the joystick held "
                    f"{dist / speed:g} s), both the press and the release shaped; the figure is the "
                    f"peak-to-peak horizontal sway of the container's centre of mass relative to the "
                    f"trolley over the {settle:g} s after the trolley stops.")
        names = list(self.commands)
        table = []
        for i, r in enumerate(rows):
            p = f"/steps/maneuvers/rows/{i}"
            table.append([Num(r["length_m"], "g", f"{p}/length_m"), Num(r["offset_m"], "g", f"{p}/offset_m"),
                          Num(r["unshaped_pp_m"], ".4g", f"{p}/unshaped_pp_m")]
                         + [x for nm in names for x in (Num(r[f"{nm}_pp_m"], ".4g", f"{p}/{nm}_pp_m"),
                                                        Num(r[f"{nm}_reduction_pct"], ".1f", f"{p}/{nm}_reduction_pct"))])
        cols = ["ℓ (m)", "R (m)", "unshaped p-p (m)"] + [x for nm in names for x in
                                                          (f"{nm} p-p (m)", f"{nm} reduction (%)")]
        s.table(cols, table, caption="Residual sway per configuration", table_id="maneuvers")
        srows = [[nm] + [Num(summary[nm][k], f, f"/steps/maneuvers/summary/{nm}/{k}") if k in summary[nm] else "—"
                         for k, f in (("min_pp_m", ".4g"), ("max_pp_m", ".4g"), ("min_reduction_pct", ".1f"),
                                      ("median_reduction_pct", ".1f"))]
                 for nm in ["unshaped"] + names]
        s.table(["command", "min p-p (m)", "max p-p (m)", "worst reduction (%)", "median reduction (%)"],
                srows, caption="Summary over the envelope", table_id="maneuver-summary")
        s.figure(self._plot_maneuvers(rows), "Residual peak-to-peak sway vs hoisting length, one colour per R: "
                 "unshaped (solid), " + ", ".join(f"{nm} ({word})" for nm, (_, word) in zip(names, MANEUVER_STYLES[1:])))
        try:
            plot_residual_maps = _need("shapegen.report.dynamics_plots", "plot_residual_maps")
            for nm in names:
                p11 = self.path(f"fig_residual_map_{nm}.png")
                plot_residual_maps([{"length_m": r["length_m"], "offset_m": r["offset_m"],
                                     "unshaped_pp_m": r["unshaped_pp_m"], "shaped_pp_m": r[f"{nm}_pp_m"],
                                     "reduction_pct": r[f"{nm}_reduction_pct"]} for r in rows], p11)
                self.results["files"].append(self.rel(p11))
                s.figure(p11, f"Like the paper's Figure 11, {self.commands[nm][2]}: (a) reduction over (ℓ, R), "
                              f"(b) unshaped vs shaped residual")
        except StepUnavailable as exc:
            s.unavailable("The residual maps", str(exc))
        try:
            out["hoisting"] = self._hoisting_study(shapes, dist, speed, settle)
        except StepUnavailable as exc:
            self.report.section("3b. Hoisting during travel").unavailable("The hoisting study", str(exc))
        try:
            out["schedule"] = self._schedule_study(configs, dist, speed, settle)
        except StepUnavailable as exc:
            self.report.section("3c. Scheduled vs fixed").unavailable("The hoist schedule", str(exc))
        return out

    def _schedule_study(self, configs, dist, speed, settle) -> dict:
        """Step 3c: one command per hoisting-length segment against the one fixed command."""
        cfg = self.cfg
        design_schedule = _need("shapegen.shaping.schedule", "design_schedule")
        batch = _need("shapegen.dynamics.envelope", "maneuver_residuals_batch")
        s = self.report.section("3c. Scheduled vs fixed (hoist-length schedule)")
        vtol, min_iv = cfg["shaper.vtol"], cfg["shaper.min_interval_s"]
        # --quick: two segments; the full demo lets auto choose up to SCHEDULE_MAX_SEGMENTS.
        segments, max_seg = (2, 2) if self.quick else ("auto", SCHEDULE_MAX_SEGMENTS)
        sched = design_schedule(cfg.crane(), cfg["envelope.hoisting_length_m"], cfg["envelope.offset_m"],
                                vtol, min_iv, segments=segments, max_segments=max_seg,
                                max_hoist_speed_m_s=cfg["maneuver.max_hoist_speed_m_s"],
                                maneuver_time_s=dist / speed, band_margin_pct=cfg["shaper.band_margin_pct"],
                                tick_s=self.tick_s)   # on the controller's grid, as it will run
        save = self.path("schedule.json")
        write_json_atomic(save, _jsonable(sched))
        self.results["files"].append(self.rel(save))
        segs, fb = sched["segments"], sched["fallback"]

        def cmd(e):
            return ([i["time_s"] for i in e["impulses"]], [i["amplitude"] for i in e["impulses"]])

        def segment_of(length_m):
            return next(k for k, g in enumerate(segs)
                        if g["hoisting_length_m"][0] - 1e-9 <= length_m <= g["hoisting_length_m"][1] + 1e-9)
        fixed = batch(configs, *cmd(fb), dist, speed, settle)
        sched_pp = [0.0] * len(configs)
        for k in range(len(segs)):
            idx = [i for i, c in enumerate(configs) if segment_of(c.hoisting_length_m) == k]
            if idx:
                for i, pp in zip(idx, batch([configs[i] for i in idx], *cmd(segs[k]), dist, speed, settle)):
                    sched_pp[i] = pp
        rows = [{"length_m": c.hoisting_length_m, "offset_m": c.offset_m,
                 "segment": segment_of(c.hoisting_length_m) + 1, "fixed_pp_m": f, "scheduled_pp_m": p,
                 "fixed_duration_s": fb["duration_s"], "scheduled_duration_s": segs[segment_of(c.hoisting_length_m)]["duration_s"]}
                for c, f, p in zip(configs, fixed, sched_pp)]
        worse = [r for r in rows if r["scheduled_pp_m"] > r["fixed_pp_m"] + 0.1 * r["fixed_pp_m"]]
        mean_fixed = float(np.mean(fixed))
        mean_sched = float(np.mean(sched_pp))
        out = {"segments": [{"hoisting_length_m": g["hoisting_length_m"], "duration_s": g["duration_s"],
                             "toggles": g["toggles"], "worst_v_per_band": g["worst_v_per_band"]} for g in segs],
               "fallback_duration_s": fb["duration_s"], "worst_duration_s": sched["worst_duration_s"],
               "mean_duration_s": sched["mean_duration_s"], "saving_pct": sched["saving_vs_fallback_pct"],
               "pareto": sched["pareto"], "rows": rows, "mean_fixed_pp_m": mean_fixed,
               "mean_scheduled_pp_m": mean_sched,
               "no_worse_than_fixed_by_10pct": not worse, "better_on_average": mean_sched < mean_fixed}
        s.paragraph(f"The crane knows its hoisting length (the hoist drive's absolute encoder), and f₁ depends "
                    f"mostly on it: one band-guaranteed command per ℓ segment only has to cover that segment's "
                    f"bands, at the same V ≤ {100 * vtol:g} % and ≥ {min_iv:g} s between toggles. The "
                    f"full-envelope command stays as the fallback for an invalid or stale hoist reading. "
                    f"Hoisting while travelling: {cfg['maneuver.max_hoist_speed_m_s']:g} m/s "
                    f"(widens each segment by {sched['design']['hoist_widening_m']:.2f} m).")
        s.table(["segment", "ℓ (m)", "toggles", "duration (s)", "worst V low / high band (%)"],
                [[str(i), f"{g['hoisting_length_m'][0]:.2f} – {g['hoisting_length_m'][1]:.2f}",
                  Num(g["toggles"], "d", f"/steps/maneuvers/schedule/segments/{i - 1}/toggles"),
                  Num(g["duration_s"], ".3f", f"/steps/maneuvers/schedule/segments/{i - 1}/duration_s"),
                  " / ".join(f"{100 * w['worst_v']:.2f}" for w in g["worst_v_per_band"])]
                 for i, g in enumerate(segs, 1)]
                + [["fixed", "whole envelope", str(fb["toggles"]),
                    Num(fb["duration_s"], ".3f", "/steps/maneuvers/schedule/fallback_duration_s"),
                    " / ".join(f"{100 * w['worst_v']:.2f}" for w in fb["worst_v_per_band"])]],
                caption="Commands of the schedule", table_id="schedule")
        s.paragraph(f"Move-time saving over the envelope: worst case {sched['saving_vs_fallback_pct']['worst']:.1f} %, "
                    f"mean over ℓ {sched['saving_vs_fallback_pct']['mean']:.1f} %. Residual sway on the nonlinear "
                    f"model (ideal actuator) over the {len(rows)} configurations: mean {mean_sched:.4f} m scheduled "
                    f"vs {mean_fixed:.4f} m fixed; "
                    + ("no configuration is worse than the fixed command by more than 10 % of its residual."
                       if not worse else f"{len(worse)} configuration(s) worse than fixed by more than 10 %."))
        plt = _plt()
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
        for g in segs:
            ax1.plot(g["hoisting_length_m"], [g["duration_s"]] * 2, "-", lw=3, color="tab:blue")
        ax1.axhline(fb["duration_s"], color="tab:red", ls="--", label="fixed (full envelope)")
        ax1.set_xlabel("hoisting length ℓ (m)")
        ax1.set_ylabel("command duration (s)")
        ax1.set_title("(a) duration per segment")
        ax1.legend(loc="lower right", fontsize=8)
        L = [r["length_m"] for r in rows]
        ax2.plot(L, [r["fixed_pp_m"] for r in rows], "o", mfc="none", color="tab:red", label="fixed")
        ax2.plot(L, [r["scheduled_pp_m"] for r in rows], "x", color="tab:blue", label="scheduled")
        ax2.set_xlabel("hoisting length ℓ (m)")
        ax2.set_ylabel("residual sway p-p (m)")
        ax2.set_title("(b) residual, every (ℓ, R)")
        ax2.legend(fontsize=8)
        fig.tight_layout()
        png = self.path("fig_schedule.png")
        fig.savefig(png, dpi=110)
        plt.close(fig)
        self.results["files"].append(self.rel(png))
        s.figure(png, "Hoist-length schedule: (a) each segment's command duration against the fixed command; "
                      "(b) residual sway of the scheduled and the fixed command at every configuration")
        return out

    def _hoisting_study(self, shapes, dist, speed, settle) -> dict:
        """Step 3b: the same commands while the hoist moves (rope model of §2.4, eq. 14)."""
        cfg = self.cfg
        study, rope_length, load = _need("shapegen.dynamics.masoud", "hoisting_study", "RopeLength", "load_hoist_profile")
        s = self.report.section("3b. Hoisting during travel")
        if cfg["maneuver.hoist_profile"]:
            hoist = load(cfg.resolve_path(cfg["maneuver.hoist_profile"]), "[maneuver] hoist_profile")
            source = f"the configured profile {cfg['maneuver.hoist_profile']}"
        else:   # the example: ℓ from the envelope's top to half of it during the press
            top = cfg["envelope.hoisting_length_m"][1]
            end = max(cfg["envelope.hoisting_length_m"][0], 0.5 * top)
            hoist = rope_length([0.0, dist / speed], [top, end])
            source = f"ℓ from {top:g} m to {end:g} m at constant speed while the joystick is held"
        offsets = self.offsets_m[[0, -1]] if self.quick else self.offsets_m
        cranes = [cfg.crane(float(hoist.length_m[0]), float(r)) for r in offsets]
        model = "masoud-articulated"
        res = study(model, cranes, {n: (t, a) for n, t, a in shapes}, hoist, dist, speed, settle)
        rows = res["rows"]
        _write_csv(self.path("hoisting.csv"), rows)
        self.results["files"].append("hoisting.csv")
        s.paragraph(f"The {model} model (two rope pairs, container hinged below the spreader; rope "
                    f"spacings w = {cfg['payload.spreader_rope_spacing_m']:g} m, d = "
                    f"{cfg['payload.trolley_rope_spacing_m']:g} m) with {source}. Each command's residual "
                    f"sway with the hoist moving, against the rope held at the profile's first and last length.")
        table = []
        for i, r in enumerate(rows):
            p = f"/steps/maneuvers/hoisting/rows/{i}"
            table.append([r["command"], Num(r["offset_m"], "g", f"{p}/offset_m"),
                          Num(r["constant_start_pp_m"], ".4g", f"{p}/constant_start_pp_m"),
                          Num(r["constant_end_pp_m"], ".4g", f"{p}/constant_end_pp_m"),
                          Num(r["hoisting_pp_m"], ".4g", f"{p}/hoisting_pp_m")])
        l0, l1 = float(hoist.length_m[0]), float(hoist.length_m[-1])
        s.table(["command", "R (m)", f"ℓ = {l0:g} m p-p (m)", f"ℓ = {l1:g} m p-p (m)", "hoisting p-p (m)"],
                table, caption="Residual sway with and without hoisting during travel", table_id="hoisting")
        tr = res["frequency_trace"]
        inside = [all(any(lo <= f <= hi for lo, hi in self.bands_hz) for f in tr[k])
                  for k in ("f1_hz", "f2_hz") if tr[k] is not None]
        worst = {n: (max(r["hoisting_pp_m"] for r in rows if r["command"] == n),
                     max(r["constant_end_pp_m"] for r in rows if r["command"] == n))
                 for n in dict.fromkeys(r["command"] for r in rows)}
        res["cost"] = {n: {"hoisting_pp_m": h, "constant_end_pp_m": c, "ratio": h / c if c > 0 else None}
                       for n, (h, c) in worst.items()}
        f2 = tr["f2_hz"] or [float("nan")]
        s.paragraph(f"While the hoist moves, f₁ runs from {min(tr['f1_hz']):.4f} to {max(tr['f1_hz']):.4f} Hz "
                    f"and f₂ from {min(f2):.4f} to {max(f2):.4f} Hz; "
                    + ("the design bands contain every one of these frozen-length frequencies. "
                       if inside and all(inside) else "the design bands do NOT contain all of them. ")
                    + "Worst residual, hoisting vs the rope held at the end length: "
                    + "; ".join(f"{n} {h:.3g} m vs {c:.3g} m" for n, (h, c) in worst.items()) + ". "
                    "What it means for the bands: a band bounds the residual of a time-invariant payload. "
                    "Hoisting during a transition makes the payload time-varying, so the impulses no longer "
                    "cancel as designed even with every instantaneous frequency inside the band; the bands "
                    "must span the lengths passed through while hoisting, and the guarantee holds only for "
                    "transitions made at (nearly) constant length — hoist between the transitions, or "
                    "schedule the command over ℓ.")
        s.figure(self._plot_hoisting(res, hoist), "Left: residual sway per command, hoisting during the "
                 "move (bars) against the rope held at the first and last length (markers). Right: the "
                 "frozen-length f₁, f₂ along the hoist profile, with the design bands shaded.")
        return res

    def _plot_hoisting(self, res, hoist) -> Path:
        plt = _plt()
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
        rows = res["rows"]
        names = list(dict.fromkeys(r["command"] for r in rows))
        offsets = sorted({r["offset_m"] for r in rows})
        width = 0.8 / len(offsets)
        colors = plt.cm.viridis(np.linspace(0, 0.9, len(offsets)))
        for j, (R, c) in enumerate(zip(offsets, colors)):
            sel = [next(r for r in rows if r["command"] == n and r["offset_m"] == R) for n in names]
            x = np.arange(len(names)) + (j - (len(offsets) - 1) / 2) * width
            ax.bar(x, [r["hoisting_pp_m"] for r in sel], width, color=c, label=f"R = {R:.3g} m")
            ax.plot(x, [r["constant_start_pp_m"] for r in sel], "k^", ms=4)
            ax.plot(x, [r["constant_end_pp_m"] for r in sel], "kv", ms=4)
        ax.plot([], [], "k^", label=f"ℓ held at {hoist.length_m[0]:g} m")
        ax.plot([], [], "kv", label=f"ℓ held at {hoist.length_m[-1]:g} m")
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_yscale("log")
        ax.set_ylabel("residual sway p-p (m)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, which="both", axis="y")
        tr = res["frequency_trace"]
        for lo, hi in self.bands_hz:
            ax2.axhspan(lo, hi, color="0.85")
        ax2.plot(tr["t_s"], tr["f1_hz"], label="f₁")
        if tr["f2_hz"] is not None:
            ax2.plot(tr["t_s"], tr["f2_hz"], label="f₂")
        ax2.set_xlabel("time from the press (s)")
        ax2.set_ylabel("frozen-length frequency (Hz)")
        ax2.legend(fontsize=7)
        ax2.grid(alpha=0.3)
        p = self.path("fig_hoisting.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        self.results["files"].append(self.rel(p))
        return p

    def _plot_maneuvers(self, rows) -> Path:
        plt = _plt()
        fig = maneuvers_figure(plt, rows, list(self.commands))
        p = self.path("fig_maneuvers.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        self.results["files"].append(self.rel(p))
        return p

    # ------------------------------------------------------------------------------------
    # Step 4
    # ------------------------------------------------------------------------------------
    def step_firmware(self, s: Section) -> dict:
        cfg = self.cfg
        if not self.commands:
            raise StepUnavailable("no commands (step 2 did not run)")
        render_tree = _need("shapegen.firmware.render", "render_tree")
        tick_us = cfg["controller.tick_us"]
        from shapegen.firmware.psoc5lp import options_from_config
        opts = options_from_config(cfg)
        opts.validate()
        out: dict = {"tick_us": tick_us, "trees": {}, "builds": {}}
        rows = []
        ignored: set[str] = set()
        from shapegen.shaping.document import is_unity_magnitude
        for name, (t, a, label) in list(self.commands.items()):
            if not is_unity_magnitude(a):
                # A positive shaper's command has intermediate levels: a relay cannot switch it.
                s.unavailable(f"Firmware for {label}", "it is not a unity-magnitude (0/1) command; "
                              "the generated controllers switch the drive on and off only")
                del self.commands[name]
                continue
            for target in ("psoc5lp", "s7-200"):
                rel = f"firmware/{name}/{target}"
                meta = {"kind": label, "source": f"shapers/{name}.json", "bands_hz": self.bands_hz,
                        "damping": cfg["shaper.damping"], "io_map": cfg.s7_io_map()}
                dest = self.path(*rel.split("/"))
                manifest = render_tree(t, a, meta, target, tick_us, dest, opts)  # opts: dead time for both
                files = sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file())
                q = _read_json(dest / "quantization_report.json")
                out["trees"][f"{name}/{target}"] = {
                    "dir": rel, "files": files, "count": manifest.get("count"),
                    "crc": manifest.get("crc"), "toggle_ticks": manifest.get("toggle_ticks"),
                    "min_safe_hold_ticks": manifest.get("min_safe_hold_ticks"),
                    "v_max_quantised": q.get("v_max_quantised") if q else None}
                self.results["files"].append(rel + "/")
                rows.append((name, target, rel, manifest))
                if target == "s7-200":
                    used = (_read_json(dest / "shapegen_project.json") or {}).get("io_map")
                    out["trees"][f"{name}/{target}"]["io_map"] = used
                    if used != cfg.s7_io_map():
                        ignored.add(f"the S7-200 listing uses the I/O map {used}, not the configured "
                                    f"{cfg.s7_io_map()} ([io_s7200]): the renderer does not take an I/O "
                                    f"map yet")
        table = []
        for name, target, rel, m in rows:
            p = f"/steps/firmware/trees/{name}~1{target}"
            tr = out["trees"][f"{name}/{target}"]
            table.append([name, target, rel + "/", Num(tr["count"], "d", f"{p}/count"),
                          f"0x{tr['crc']:04X}" if isinstance(tr["crc"], int) else "—",
                          Num(tr["min_safe_hold_ticks"], "d", f"{p}/min_safe_hold_ticks"),
                          Num(tr["v_max_quantised"], ".4f", f"{p}/v_max_quantised"),
                          ", ".join(tr["files"][:6]) + (" …" if len(tr["files"]) > 6 else "")])
        s.paragraph(f"Both commands rendered for both targets at a {tick_us} µs tick. The toggle "
                    "instants appear in the sources as decimal tick counts; the table carries a "
                    "CRC-16/CCITT-FALSE.")
        s.table(["command", "target", "directory", "toggles", "CRC", "min safe hold (ticks)",
                 "V max after quantisation", "files"], table, caption="Rendered firmware trees",
                table_id="firmware-trees")
        for msg in sorted(ignored):
            s.unavailable("Part of the configuration", msg)
        out["configuration_not_applied"] = sorted(ignored)

        # Build the PSoC trees (host + Cortex-M3) and measure the tick ISR against an FIR.
        try:
            build = _need("shapegen.firmware.build", "build")
        except StepUnavailable as exc:
            s.unavailable("Building the PSoC project", str(exc))
            out["builds"] = {"status": "unavailable", "reason": str(exc)}
            out["summary_lines"] = [f"rendered {len(rows)} trees; build unavailable: {exc}"]
            return out
        brow = []
        # --quick builds shapegen's command only (each build compiles two images and executes them).
        to_build = ["shapegen"] if self.quick and "shapegen" in self.commands else list(self.commands)
        for name in to_build:
            rel = f"firmware/{name}/psoc5lp"
            result, details = build(self.out / rel)
            m = details.get("measurement") or {}
            b = _jsonable({**result, **{k: m.get(k) for k in ("handler_mean", "fir_handler_mean",
                                                                  "isr_worst", "fir_isr_worst")}})
            out["builds"][name] = b
            for key in ("host_log", "cortex_m3_log"):
                if details.get(key) and not result.get(key.replace("_log", "_ok")):
                    write_text_atomic(self.path("logs", f"build_{name}_{key}.txt"), details[key])
            p = f"/steps/firmware/builds/{name}"
            brow.append([name, b.get("host_ok"), b.get("cortex_m3_ok"),
                         Num(b.get("text_bytes"), "d", f"{p}/text_bytes"),
                         Num(b.get("data_bytes"), "d", f"{p}/data_bytes"),
                         Num(b.get("bss_bytes"), "d", f"{p}/bss_bytes"),
                         Num(b.get("tick_isr_worst_instructions"), "d", f"{p}/tick_isr_worst_instructions"),
                         Num(b.get("fir_isr_worst_instructions"), "d", f"{p}/fir_isr_worst_instructions"),
                         Num(b.get("isr_worst"), "d", f"{p}/isr_worst"),
                         Num(b.get("fir_isr_worst"), "d", f"{p}/fir_isr_worst")])
        s.paragraph("The paper's claim, measured: the toggle handler does O(1) work per tick whatever "
                    "the table length, while an FIR shaper evaluated online at the same tick works "
                    "through its whole delay line. Counts are Thumb-2 instructions executed per tick "
                    "(worst over a full press, hold and release), handler alone and whole ISR.")
        s.table(["command", "host build", "Cortex-M3 build", ".text (B)", ".data (B)", ".bss (B)",
                 "toggle handler worst (instr.)", "FIR handler worst (instr.)", "toggle ISR worst",
                 "FIR ISR worst"], brow,
                caption="PSoC 5LP build: sizes and tick-handler cost measured by executing the Cortex-M3 code",
                table_id="firmware-builds")
        out["summary_lines"] = [
            f"{name:9s} psoc5lp .text {b.get('text_bytes')} B, toggle ISR ≤ {b.get('tick_isr_worst_instructions')} "
            f"instr. vs FIR {b.get('fir_isr_worst_instructions')}" for name, b in out["builds"].items()]
        return out

    # ------------------------------------------------------------------------------------
    # Step 5
    # ------------------------------------------------------------------------------------
    def emulation_setup(self, strategy: str | None = None):
        """The emulator's :class:`~emulator.run.Setup` for this machine and its disturbances."""
        return _need("emulator.setup", "setup_from_config")(self.cfg, self.tick_s, strategy)

    def step_emulation(self, s: Section) -> dict:
        cfg = self.cfg
        fw = self.results["steps"].get("firmware", {})
        if fw.get("status") != "ok":
            raise StepUnavailable("no rendered firmware (step 4 did not run)")
        emulate = _need("emulator.run", "emulate")
        ControllerSpec, run_monte_carlo = _need("emulator.montecarlo", "ControllerSpec", "run_monte_carlo")
        write_vcd, plot_png = _need("emulator.trace", "write_vcd", "plot_png")
        from emulator.targets.psoc5lp import PsocTarget
        from emulator.targets.s7200 import S7Target
        # --quick: the configured S7-200 strategy only, and a Monte Carlo of QUICK_RUNS for
        # shapegen's command only; the full demo adds the other strategy and both commands.
        runs = QUICK_RUNS if self.quick else cfg["disturbances.monte_carlo_runs"]
        seed = cfg["disturbances.seed"]
        s7_main = cfg["controller.s7_timing"]
        s7_other = "scan" if s7_main == "interrupt" else "interrupt"
        cases = [("psoc5lp", None), ("s7-200", s7_main)] + ([] if self.quick else [("s7-200", s7_other)])
        mc_commands = ["shapegen"] if self.quick and "shapegen" in self.commands else list(self.commands)
        out: dict = {"seed": seed, "runs": runs, "single": {}, "monte_carlo": {},
                     "disturbances": {"jitter_us": cfg["disturbances.jitter_us"],
                                      "scan_ms": cfg["disturbances.scan_ms"],
                                      "relay_operate_ms": cfg["drive.relay_operate_ms"],
                                      "relay_release_ms": cfg["drive.relay_release_ms"],
                                      "relay_operate_spread_ms": cfg["drive.relay_operate_spread_ms"],
                                      "relay_release_spread_ms": cfg["drive.relay_release_spread_ms"],
                                      "min_switching_interval_ms": cfg["drive.min_switching_interval_ms"],
                                      "plant": cfg["rig.kind"]}}
        single_rows, mc_rows, figs = [], [], []
        for name in self.commands:
            for target, strategy in cases:
                d = self.out / "firmware" / name / target
                controller = PsocTarget(d) if target == "psoc5lp" else S7Target(d)
                setup = self.emulation_setup(strategy)
                em = emulate(controller, setup, seed=seed)
                summ = em.summary()
                case = f"{name}/{target}" + (f"/{strategy}" if strategy else "")
                stem = case.replace("/", "_")
                vcd = self.path("emulation", f"{stem}.vcd")
                write_vcd(vcd, em)
                png = self.path("emulation", f"{stem}.png")
                plot_png(png, em, title=f"{name} command on {target}" + (f" ({strategy})" if strategy else ""))
                self.results["files"] += [self.rel(vcd), self.rel(png)]
                if target == "psoc5lp" or (name == "shapegen" and strategy == s7_main):
                    figs.append((png, case))  # the others are written next to the report
                rec = {"timing_error_s": summ["timing_error_s"],
                       "interval_violations": len(summ["interval_violations"]),
                       "relay_operations": summ["relay_operations"],
                       "residual_pp_m": summ["residual_pp_m"], "ideal_residual_pp_m": summ["ideal_residual_pp_m"],
                       "edges": len(summ["edges"]), "lost_ticks": summ.get("lost_ticks"),
                       "vcd": self.rel(vcd), "plot": self.rel(png)}
                out["single"][case] = rec
                p = f"/steps/emulation/single/{case.replace('/', '~1')}"
                single_rows.append([name, target, strategy or "tick ISR", Num(rec["edges"], "d", f"{p}/edges"),
                                    Num(1e3 * rec["timing_error_s"]["max"], ".3f", None),
                                    Num(rec["interval_violations"], "d", f"{p}/interval_violations"),
                                    Num(rec["relay_operations"], "d", f"{p}/relay_operations"),
                                    Num(rec["residual_pp_m"], ".4g", f"{p}/residual_pp_m"),
                                    Num(rec["ideal_residual_pp_m"], ".4g", f"{p}/ideal_residual_pp_m")])
                if (target == "s7-200" and strategy != s7_main) or name not in mc_commands:
                    continue  # the Monte Carlo runs the configured S7-200 strategy
                mc = run_monte_carlo(ControllerSpec(target, str(d)), setup, runs, seed=seed).summary()
                out["monte_carlo"][case] = mc
                p = f"/steps/emulation/monte_carlo/{case.replace('/', '~1')}"
                res = mc.get("residual_pp_m") or {}
                te = mc.get("timing_error_max_s") or {}
                mc_rows.append([name, target, strategy or "tick ISR", Num(mc["runs"], "d", f"{p}/runs"),
                                Num(1e3 * te["p50"], ".3f", None) if te else "—",
                                Num(1e3 * te["p95"], ".3f", None) if te else "—",
                                Num(res.get("p5"), ".4g", f"{p}/residual_pp_m/p5" if res else None),
                                Num(res.get("p50"), ".4g", f"{p}/residual_pp_m/p50" if res else None),
                                Num(res.get("p95"), ".4g", f"{p}/residual_pp_m/p95" if res else None),
                                Num(mc.get("ideal_residual_pp_m"), ".4g", f"{p}/ideal_residual_pp_m")])
        # The same firmware with the mode input off (unshaped, direct command): the reference
        # the shaped residuals are judged against, under the same disturbances.
        from dataclasses import replace
        name0 = "shapegen" if "shapegen" in self.commands else next(iter(self.commands))
        controller = PsocTarget(self.out / "firmware" / name0 / "psoc5lp")
        em = emulate(controller, replace(self.emulation_setup(), shaped=False), seed=seed)
        summ = em.summary()
        out["unshaped"] = {"target": "psoc5lp", "residual_pp_m": summ["residual_pp_m"],
                           "ideal_residual_pp_m": summ["ideal_residual_pp_m"],
                           "relay_operations": summ["relay_operations"], "edges": len(summ["edges"])}
        p = "/steps/emulation/unshaped"
        single_rows.append(["unshaped (mode input off)", "psoc5lp", "tick ISR", Num(len(summ["edges"]), "d", f"{p}/edges"),
                            "—", "—", Num(summ["relay_operations"], "d", f"{p}/relay_operations"),
                            Num(summ["residual_pp_m"], ".4g", f"{p}/residual_pp_m"),
                            Num(summ["ideal_residual_pp_m"], ".4g", f"{p}/ideal_residual_pp_m")])
        if summ["residual_pp_m"]:
            for case, rec in out["single"].items():
                if rec["residual_pp_m"] is not None:
                    rec["residual_ratio_to_unshaped"] = rec["residual_pp_m"] / summ["residual_pp_m"]
        dist = out["disturbances"]
        s.paragraph(
            f"The generated artifacts run as they are: the PSoC core compiled for the host under a "
            f"timer-interrupt model (jitter {dist['jitter_us']:g} µs), the S7-200 listing on the "
            f"project's S7-200 interpreter (scan {dist['scan_ms'][0]:g}–{dist['scan_ms'][1]:g} ms; "
            f"{s7_main} strategy configured, {s7_other} shown for contrast), relays "
            f"{dist['relay_operate_ms']:g} ± {dist['relay_operate_spread_ms']:g} ms operate / "
            f"{dist['relay_release_ms']:g} ± {dist['relay_release_spread_ms']:g} ms release, "
            f"intervals below {dist['min_switching_interval_ms']:g} ms flagged, plant: {dist['plant']} "
            f"(ℓ = {cfg['envelope.nominal_hoisting_length_m']:g} m, R = {cfg['envelope.nominal_offset_m']:g} m "
            f"on the crane). One press held {cfg.press_hold_s:g} s, then the release; seed {seed}.")
        s.table(["command", "target", "timing", "edges", "max timing error (ms)", "interval violations",
                 "relay operations", "residual p-p (m)", "ideal-actuator residual (m)"], single_rows,
                caption="One emulated maneuver per target", table_id="emulation-single")
        s.table(["command", "target", "timing", "runs", "timing error p50 (ms)", "timing error p95 (ms)",
                 "residual p5 (m)", "residual p50 (m)", "residual p95 (m)", "ideal residual (m)"], mc_rows,
                caption=f"Monte Carlo over the disturbance distributions ({runs} runs each, seed {seed}"
                        + (", quick: shapegen's command only)" if self.quick else ")"),
                table_id="emulation-mc")
        for png, case in figs:
            s.figure(png, f"Emulated maneuver, {case}: controller output, relay contacts, trolley and payload")
        out["summary_lines"] = [
            f"{case:32s} residual p50 {mc['residual_pp_m']['p50']:.3g} m (ideal {mc['ideal_residual_pp_m']:.3g} m), "
            f"timing error p95 {1e3 * mc['timing_error_max_s']['p95']:.2f} ms"
            for case, mc in out["monte_carlo"].items() if mc.get("residual_pp_m") and mc.get("ideal_residual_pp_m")]
        return out

    # ------------------------------------------------------------------------------------
    def _files_section(self) -> None:
        s = self.report.section("Files written")
        files = sorted(set(self.results["files"]) | {"results.json", "report.html"})
        self.results["files"] = files
        s.paragraph("Next to this report in " + str(self.out.name) + "/: " + ", ".join(files) + ".")


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _as_pair(shaper) -> tuple[np.ndarray, np.ndarray]:
    """A shaper ``(times_s, amplitudes)`` as float arrays."""
    t, a = shaper[0], shaper[1]
    return np.asarray(t, float), np.asarray(a, float)


def _normal_permissions(root: Path) -> None:
    """Temporary files and directories are private (0600/0700); the demo's output is not."""
    mask = os.umask(0)
    os.umask(mask)
    for p in [root, *root.rglob("*")]:
        if p.is_symlink():
            continue
        executable = p.is_dir() or bool(p.stat().st_mode & 0o100)
        os.chmod(p, (0o777 if executable else 0o666) & ~mask)


def prepare_out_dir(out: Path) -> None:
    """Refuse, before any work, a directory that is not a previous demo output or that holds a
    file the previous demo did not write (it is replaced as a whole; see shapegen.fileio)."""
    check_output_dir(out, "--out", marker="results.json", listing_key="output_files")


def run_demo(cfg: Config, out: str | os.PathLike, quick: bool = False,
             progress: Callable[[str], None] | None = None) -> dict:
    """Run the pipeline into ``out`` atomically (a failed run leaves no half-written directory)."""
    out = Path(out)
    prepare_out_dir(out)
    if progress is None:
        from shapegen.progress import note as progress
    t0 = time.perf_counter()
    with atomic_directory(out, option="--out", marker="results.json", listing_key="output_files") as tmp:
        demo = Demo(cfg, Path(tmp), quick, progress)
        results = demo.run()
        # The complete list of what this run wrote: the next run replaces only these.
        results["output_files"] = sorted(set(output_files(Path(tmp))) | {"results.json"})
        write_json_atomic(Path(tmp) / "results.json", _jsonable(results))
        _normal_permissions(Path(tmp))
    results["timing_s"]["total"] = round(time.perf_counter() - t0, 3)
    # Final timing is known only now; rewrite results.json in place (the directory is complete).
    write_json_atomic(out / "results.json", _jsonable(results))
    return results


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
