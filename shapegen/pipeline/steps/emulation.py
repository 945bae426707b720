"""Step 5: the generated firmware of both targets emulated with realistic disturbances (timer
jitter, PLC scan, relays), one maneuver each, a small Monte Carlo, and the unshaped reference."""

from __future__ import annotations

from dataclasses import replace

from shapegen.pipeline.context import Run, StepUnavailable, need
from shapegen.pipeline.results import View
from shapegen.report.html import Num, Section

QUICK_RUNS = 4                # Monte Carlo runs of the --quick demo (per target)


def emulation_setup(run: Run, strategy: str | None = None):
    """The emulator's :class:`~emulator.run.Setup` for this machine and its disturbances (the one
    builder :mod:`emulator.setup` that ``shapegen emulate`` uses too)."""
    return need("emulator.setup", "setup_from_config")(run.cfg, run.tick_s, strategy)


def _cases(run: Run) -> list[tuple[str, str | None]]:
    """(target, S7-200 strategy) of each emulated maneuver: --quick the configured S7-200
    strategy only, the full demo the other one too."""
    s7_main, s7_other = _strategies(run.cfg)
    return [("psoc5lp", None), ("s7-200", s7_main)] + ([] if run.quick else [("s7-200", s7_other)])


def _strategies(cfg) -> tuple[str, str]:
    """(the configured S7-200 strategy, the other one)."""
    s7_main = cfg["controller.s7_timing"]
    return s7_main, "scan" if s7_main == "interrupt" else "interrupt"


def _compile_controllers(run: Run, names: list[str]) -> None:
    """Compile what this step's controllers load, into the build cache and this process: the
    PSoC core for the host and the S7-200 listings for the native engine. Runs on the
    background thread after step 4's renders; it decides nothing and reports nothing (a
    controller that does not build fails where the step loads it, as before)."""
    from emulator.s7200 import native
    from emulator.s7200.run import resolve_engine
    from emulator.targets.psoc5lp import PsocTarget
    from emulator.targets.s7200 import S7Target
    for name in names:
        for target, strategy in _cases(run):
            d = run.out / "firmware" / name / target
            try:
                if target == "psoc5lp":
                    PsocTarget(d)
                elif resolve_engine("auto") in ("native", "auto"):
                    native.program(S7Target(d).listing(strategy))
            except Exception:  # noqa: BLE001 - met again, and reported, by the step
                pass


def start(run: Run) -> None:
    """After step 2 (queued behind step 4's builds): the controllers compiled early."""
    if run.commands:
        run.ahead("emulation", _compile_controllers, run, list(run.commands))


def run(run: Run, s: Section, out: View) -> None:
    cfg = run.cfg
    run.take("emulation")
    if run.results.status("firmware") != "ok":
        raise StepUnavailable("no rendered firmware (step 4 did not run)")
    emulate = need("emulator.run", "emulate")
    ControllerSpec, run_monte_carlo = need("emulator.montecarlo", "ControllerSpec", "run_monte_carlo")
    write_vcd, plot_png = need("emulator.trace", "write_vcd", "plot_png")
    from emulator.targets.psoc5lp import PsocTarget
    from emulator.targets.s7200 import S7Target
    # --quick: the configured S7-200 strategy only, and a Monte Carlo of QUICK_RUNS for
    # shapegen's command only; the full demo adds the other strategy and both commands.
    runs = QUICK_RUNS if run.quick else cfg["disturbances.monte_carlo_runs"]
    seed = cfg["disturbances.seed"]
    s7_main, s7_other = _strategies(cfg)
    cases = _cases(run)
    mc_commands = ["shapegen"] if run.quick and "shapegen" in run.commands else list(run.commands)
    out.data.update({"seed": seed, "runs": runs, "single": {}, "monte_carlo": {},
                     "disturbances": {"jitter_us": cfg["disturbances.jitter_us"],
                                      "scan_ms": cfg["disturbances.scan_ms"],
                                      "relay_operate_ms": cfg["drive.relay_operate_ms"],
                                      "relay_release_ms": cfg["drive.relay_release_ms"],
                                      "relay_operate_spread_ms": cfg["drive.relay_operate_spread_ms"],
                                      "relay_release_spread_ms": cfg["drive.relay_release_spread_ms"],
                                      "min_switching_interval_ms": cfg["drive.min_switching_interval_ms"],
                                      "plant": cfg["rig.kind"]}})
    single_rows, mc_rows, figs = [], [], []
    for name in run.commands:
        for target, strategy in cases:
            d = run.out / "firmware" / name / target
            controller = PsocTarget(d) if target == "psoc5lp" else S7Target(d)
            setup = emulation_setup(run, strategy)
            em = emulate(controller, setup, seed=seed)
            summ = em.summary()
            case = f"{name}/{target}" + (f"/{strategy}" if strategy else "")
            stem = case.replace("/", "_")
            vcd = run.path("emulation", f"{stem}.vcd")
            write_vcd(vcd, em)
            png = run.path("emulation", f"{stem}.png")
            plot_png(png, em, title=f"{name} command on {target}" + (f" ({strategy})" if strategy else ""))
            run.wrote(vcd, png)
            if target == "psoc5lp" or (name == "shapegen" and strategy == s7_main):
                figs.append((png, case))  # the others are written next to the report
            out["single"][case] = {
                "timing_error_s": summ["timing_error_s"],
                "interval_violations": len(summ["interval_violations"]),
                "relay_operations": summ["relay_operations"],
                "residual_pp_m": summ["residual_pp_m"], "ideal_residual_pp_m": summ["ideal_residual_pp_m"],
                "edges": len(summ["edges"]), "lost_ticks": summ.get("lost_ticks"),
                "vcd": run.rel(vcd), "plot": run.rel(png)}
            rec = out.at("single", case)
            single_rows.append([name, target, strategy or "tick ISR", rec.num("edges", fmt="d"),
                                Num(1e3 * rec["timing_error_s"]["max"], ".3f"),
                                rec.num("interval_violations", fmt="d"), rec.num("relay_operations", fmt="d"),
                                rec.num("residual_pp_m", fmt=".4g"), rec.num("ideal_residual_pp_m", fmt=".4g")])
            if (target == "s7-200" and strategy != s7_main) or name not in mc_commands:
                continue  # the Monte Carlo runs the configured S7-200 strategy
            out["monte_carlo"][case] = run_monte_carlo(ControllerSpec(target, str(d)), setup, runs,
                                                       seed=seed).summary()
            mc = out.at("monte_carlo", case)
            res = mc.get("residual_pp_m") or {}
            te = mc.get("timing_error_max_s") or {}
            mc_rows.append([name, target, strategy or "tick ISR", mc.num("runs", fmt="d"),
                            Num(1e3 * te["p50"], ".3f") if te else "—",
                            Num(1e3 * te["p95"], ".3f") if te else "—"]
                           + [mc.num("residual_pp_m", q, fmt=".4g") if res else Num(None, ".4g")
                              for q in ("p5", "p50", "p95")]
                           + [mc.num("ideal_residual_pp_m", fmt=".4g")])
    _unshaped(run, out, single_rows, emulate, PsocTarget, seed)
    _report(run, s, out, single_rows, mc_rows, figs, s7_main, s7_other, runs, seed)


def _unshaped(run: Run, out: View, single_rows, emulate, PsocTarget, seed) -> None:
    """The same firmware with the mode input off (unshaped, direct command): the reference the
    shaped residuals are judged against, under the same disturbances."""
    name0 = "shapegen" if "shapegen" in run.commands else next(iter(run.commands))
    controller = PsocTarget(run.out / "firmware" / name0 / "psoc5lp")
    em = emulate(controller, replace(emulation_setup(run), shaped=False), seed=seed)
    summ = em.summary()
    u = out.put("unshaped", {"target": "psoc5lp", "residual_pp_m": summ["residual_pp_m"],
                             "ideal_residual_pp_m": summ["ideal_residual_pp_m"],
                             "relay_operations": summ["relay_operations"], "edges": len(summ["edges"])})
    single_rows.append(["unshaped (mode input off)", "psoc5lp", "tick ISR", u.num("edges", fmt="d"),
                        "—", "—", u.num("relay_operations", fmt="d"), u.num("residual_pp_m", fmt=".4g"),
                        u.num("ideal_residual_pp_m", fmt=".4g")])
    if summ["residual_pp_m"]:
        for rec in out["single"].values():
            if rec["residual_pp_m"] is not None:
                rec["residual_ratio_to_unshaped"] = rec["residual_pp_m"] / summ["residual_pp_m"]


def _report(run: Run, s: Section, out: View, single_rows, mc_rows, figs, s7_main, s7_other, runs,
            seed) -> None:
    cfg = run.cfg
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
                    + (", quick: shapegen's command only)" if run.quick else ")"),
            table_id="emulation-mc")
    for png, case in figs:
        s.figure(png, f"Emulated maneuver, {case}: controller output, relay contacts, trolley and payload")
    out["summary_lines"] = [
        f"{case:32s} residual p50 {mc['residual_pp_m']['p50']:.3g} m (ideal {mc['ideal_residual_pp_m']:.3g} m), "
        f"timing error p95 {1e3 * mc['timing_error_max_s']['p95']:.2f} ms"
        for case, mc in out["monte_carlo"].items() if mc.get("residual_pp_m") and mc.get("ideal_residual_pp_m")]
