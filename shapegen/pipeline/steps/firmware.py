"""Step 4: both commands rendered for both targets, the PSoC trees built (host + Cortex-M3) and
the tick ISR measured against an FIR shaper at the same tick.

The rendering and the builds need only step 2's commands: :func:`start` runs them on the
demo's background thread while step 3 integrates (gcc, arm-none-eabi-gcc and unicorn leave
the interpreter free), and the step takes their outcomes in the order it would have computed
them, an exception raised where the call would have raised it.
"""

from __future__ import annotations

import json
from pathlib import Path

from shapegen.fileio import write_text_atomic
from shapegen.pipeline.context import Run, StepUnavailable, need
from shapegen.pipeline.results import View, jsonable
from shapegen.report.html import Section


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


TARGETS = ("psoc5lp", "s7-200")


class Early:
    """Outcomes of this step's calls made before the step ran, by call: each is the value, or
    the exception, that the step gets when it makes that call (once)."""

    def __init__(self, commands: dict):
        self.commands = commands
        self.done: dict = {}

    def compute(self, key, fn, *args) -> bool:
        try:
            self.done[key] = (True, fn(*args))
        except Exception as exc:  # the step raises it when it makes this call
            self.done[key] = (False, exc)
            return False
        return True

    def call(self, key, fn, *args):
        if key not in self.done:
            return fn(*args)
        ok, value = self.done.pop(key)
        if ok:
            return value
        raise value

    def matches(self, commands: dict) -> bool:
        """Computed from these very commands (step 3 leaves them as step 2 made them)."""
        return list(commands) == list(self.commands) and all(
            commands[k] is v for k, v in self.commands.items())


def _options(cfg):
    from shapegen.firmware.psoc5lp import options_from_config
    opts = options_from_config(cfg)
    opts.validate()
    return opts


def _render(run: Run, render_tree, opts, name: str, command, target: str) -> dict:
    t, a, label = command
    cfg = run.cfg
    meta = {"kind": label, "source": f"shapers/{name}.json", "bands_hz": run.bands_hz,
            "damping": cfg["shaper.damping"], "io_map": cfg.s7_io_map()}
    dest = run.path("firmware", name, target)
    return render_tree(t, a, meta, target, cfg["controller.tick_us"], dest, opts)  # opts: dead time for both


def to_build(run: Run, commands) -> list[str]:
    """The commands whose PSoC trees are built: --quick builds shapegen's only (each build
    compiles two images and executes them)."""
    return ["shapegen"] if run.quick and "shapegen" in commands else list(commands)


def _prepare(run: Run, commands: dict) -> Early:
    """This step's renders and builds, in its order, up to the first that raises."""
    from shapegen.shaping.document import is_unity_magnitude
    early = Early(commands)
    try:
        render_tree = need("shapegen.firmware.render", "render_tree")
        opts = _options(run.cfg)
    except Exception:   # noqa: BLE001 - the step meets it again, in line
        return early
    unity = [name for name, (_, a, _) in commands.items() if is_unity_magnitude(a)]
    for name in unity:
        for target in TARGETS:
            if not early.compute(("render", name, target), _render, run, render_tree, opts, name,
                                 commands[name], target):
                return early
    try:
        build = need("shapegen.firmware.build", "build")
    except StepUnavailable:
        return early
    for name in to_build(run, unity):
        if not early.compute(("build", name), build, run.out / "firmware" / name / "psoc5lp"):
            return early
    return early


def start(run: Run) -> None:
    """After step 2: this step's renders and builds on the background thread."""
    if run.commands:
        run.ahead("firmware", _prepare, run, dict(run.commands))


def _early(run: Run) -> Early:
    early = run.take("firmware")
    return early if early is not None and early.matches(run.commands) else Early({})


def run(run: Run, s: Section, out: View) -> None:
    cfg = run.cfg
    early = _early(run)
    if not run.commands:
        raise StepUnavailable("no commands (step 2 did not run)")
    render_tree = need("shapegen.firmware.render", "render_tree")
    tick_us = cfg["controller.tick_us"]
    opts = _options(cfg)
    out.data.update({"tick_us": tick_us, "trees": {}, "builds": {}})
    rows = []
    ignored: set[str] = set()
    from shapegen.shaping.document import is_unity_magnitude
    for name, (t, a, label) in list(run.commands.items()):
        if not is_unity_magnitude(a):
            # A positive shaper's command has intermediate levels: a relay cannot switch it.
            s.unavailable(f"Firmware for {label}", "it is not a unity-magnitude (0/1) command; "
                          "the generated controllers switch the drive on and off only")
            del run.commands[name]
            continue
        for target in TARGETS:
            rel = f"firmware/{name}/{target}"
            dest = run.path(*rel.split("/"))
            manifest = early.call(("render", name, target), _render, run, render_tree, opts, name,
                                  (t, a, label), target)
            files = sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file())
            q = read_json(dest / "quantization_report.json")
            tree = out["trees"][f"{name}/{target}"] = {
                "dir": rel, "files": files, "count": manifest.get("count"),
                "crc": manifest.get("crc"), "toggle_ticks": manifest.get("toggle_ticks"),
                "min_safe_hold_ticks": manifest.get("min_safe_hold_ticks"),
                "v_max_quantised": q.get("v_max_quantised") if q else None}
            run.wrote(rel + "/")
            rows.append((name, target, rel))
            if target == "s7-200":
                used = (read_json(dest / "shapegen_project.json") or {}).get("io_map")
                tree["io_map"] = used
                if used != cfg.s7_io_map():
                    # The renderer applies meta["io_map"]; a difference here is a bug to show.
                    ignored.add(f"the S7-200 listing uses the I/O map {used}, not the configured "
                                f"{cfg.s7_io_map()} ([io_s7200])")
    table = []
    for name, target, rel in rows:
        tr = out.at("trees", f"{name}/{target}")
        table.append([name, target, rel + "/", tr.num("count", fmt="d"),
                      f"0x{tr['crc']:04X}" if isinstance(tr["crc"], int) else "—",
                      tr.num("min_safe_hold_ticks", fmt="d"), tr.num("v_max_quantised", fmt=".4f"),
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
    _build(run, s, out, len(rows), early)


def _build(run: Run, s: Section, out: View, rendered: int, early: Early) -> None:
    """Build the PSoC trees (host + Cortex-M3) and measure the tick ISR against an FIR."""
    try:
        build = need("shapegen.firmware.build", "build")
    except StepUnavailable as exc:
        s.unavailable("Building the PSoC project", str(exc))
        out["builds"] = {"status": "unavailable", "reason": str(exc)}
        out["summary_lines"] = [f"rendered {rendered} trees; build unavailable: {exc}"]
        return
    brow = []
    for name in to_build(run, run.commands):
        rel = f"firmware/{name}/psoc5lp"
        result, details = early.call(("build", name), build, run.out / rel)
        m = details.get("measurement") or {}
        b = out["builds"][name] = jsonable({**result, **{k: m.get(k) for k in (
            "handler_mean", "fir_handler_mean", "isr_worst", "fir_isr_worst")}})
        for key in ("host_log", "cortex_m3_log"):
            if details.get(key) and not result.get(key.replace("_log", "_ok")):
                write_text_atomic(run.path("logs", f"build_{name}_{key}.txt"), details[key])
        v = out.at("builds", name)
        brow.append([name, b.get("host_ok"), b.get("cortex_m3_ok")]
                    + [v.num(k, fmt="d") for k in ("text_bytes", "data_bytes", "bss_bytes",
                                                   "tick_isr_worst_instructions", "fir_isr_worst_instructions",
                                                   "isr_worst", "fir_isr_worst")])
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
