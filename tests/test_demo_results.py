"""The demo's results document: the pointers its views hand to the report resolve to the values
they quote, and the before/after comparison (tools/compare_results.py) sees a changed value but
not a changed wall-clock time."""

from __future__ import annotations

import copy
import importlib.util
import json
from pathlib import Path

import numpy as np

from shapegen.pipeline.results import Results, View, escape, jsonable

TOOL = Path(__file__).resolve().parents[1] / "tools" / "compare_results.py"


def _tool():
    spec = importlib.util.spec_from_file_location("compare_results", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def resolve(doc, pointer: str):
    """RFC 6901, written out independently of the module under test."""
    node = doc
    for token in pointer.split("/")[1:]:
        token = token.replace("~1", "/").replace("~0", "~")
        node = node[int(token)] if isinstance(node, list) else node[token]
    return node


def _document():
    return {"format": "shapegen.demo/1", "quick": True,
            "steps": {"maneuvers": {"status": "ok", "rows": [{"length_m": 10.0, "unshaped_pp_m": 3.25}],
                                    "summary": {"shapegen": {"median_reduction_pct": 97.5}}},
                      "firmware": {"status": "ok", "builds": {"shapegen": {"text_bytes": 10344}}}},
            "files": ["report.html", "results.json"],
            "timing_s": {"modes": 3.391, "total": 24.302}}


def test_a_changed_value_is_reported_with_its_pointer_and_timing_is_ignored():
    tool = _tool()
    a = _document()
    b = copy.deepcopy(a)
    b["timing_s"] = {"modes": 9.9, "total": 55.0, "shapegen_design": 1.3}   # another run's clock
    b["steps"]["firmware"]["builds"]["shapegen"]["wall_s"] = 0.7
    assert list(tool.differences(a, b)) == []
    b["steps"]["maneuvers"]["rows"][0]["unshaped_pp_m"] = 3.2500000000000004   # one ulp
    b["steps"]["firmware"]["builds"]["shapegen"]["text_bytes"] = 10348
    del b["steps"]["maneuvers"]["summary"]["shapegen"]["median_reduction_pct"]
    b["files"].append("extra.csv")
    diffs = list(tool.differences(a, b))
    assert [d.split(":")[0] for d in diffs] == [
        "/steps/maneuvers/rows/0/unshaped_pp_m",
        "/steps/maneuvers/summary/shapegen/median_reduction_pct",
        "/steps/firmware/builds/shapegen/text_bytes",
        "/files"], diffs
    # a duration of a command is physics, not timing: it is compared
    a["steps"]["maneuvers"]["duration_s"], b = 9.7, copy.deepcopy(a)
    b["steps"]["maneuvers"]["duration_s"] = 9.8
    assert [d.split(":")[0] for d in tool.differences(a, b)] == ["/steps/maneuvers/duration_s"]
    # an integer that became a float of the same value is a change of the JSON
    b = copy.deepcopy(a)
    b["steps"]["firmware"]["builds"]["shapegen"]["text_bytes"] = 10344.0
    assert len(list(tool.differences(a, b))) == 1


def test_the_command_line_exits_1_on_a_difference_and_0_when_equal(tmp_path, capsys):
    tool = _tool()
    a, b = _document(), _document()
    b["timing_s"]["total"] = 1.0
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert tool.main([str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    b["quick"] = False
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert tool.main([str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 1
    assert "/quick: true != false" in capsys.readouterr().out
    assert tool.main([str(tmp_path / "a.json"), str(tmp_path / "missing.json")]) == 2


def test_view_cells_point_at_the_values_they_show():
    results = Results({"format": "x", "config": {"controller": {"tick_us": 1000}}})
    out = results.step("emulation")
    out["single"] = {"shapegen/s7-200/scan": {"edges": np.int64(30), "residual_pp_m": np.float64(0.12)},
                     "odd~name": {"edges": 2}}
    cells = [out.at("single", "shapegen/s7-200/scan").num("edges", fmt="d"),
             out.at("single", "shapegen/s7-200/scan").num("residual_pp_m"),
             out.num("single", "odd~name", "edges"),
             results.root.at("config").num("controller", "tick_us", fmt="d")]
    results.record_step("emulation", "ok", out.data)
    doc = json.loads(json.dumps(results.to_json()))
    assert cells[0].pointer == "/steps/emulation/single/shapegen~1s7-200~1scan/edges"
    assert cells[2].pointer == "/steps/emulation/single/odd~0name/edges"
    for c in cells:
        assert resolve(doc, c.pointer) == jsonable(c.value), c.pointer
    assert doc["steps"]["emulation"]["status"] == "ok" and list(doc["steps"]["emulation"])[0] == "status"
    # a value that was never recorded is shown as missing, with no pointer that would dangle
    missing = out.num("single", "nope", "edges")
    assert missing.value is None and missing.pointer is None
    assert escape("a/b~c") == "a~1b~0c"
    sub = View({"rows": [{"x": 1}]}, "/steps/maneuvers/hoisting")
    assert sub.at("rows", 0).num("x").pointer == "/steps/maneuvers/hoisting/rows/0/x"


def test_a_failing_step_is_kept_to_itself_and_the_next_steps_see_it(tmp_path, monkeypatch):
    """The sequencer: a step that raises is "failed" with its traceback in logs/, a step that
    cannot run is "unavailable" with its reason, the others run and keep their numbers."""
    from shapegen.pipeline import demo
    from shapegen.pipeline.context import StepUnavailable
    from shapegen.settings.config import default_config

    def first(run, section, out):
        out["value"] = np.float64(1.5)
        section.table(["v"], [[out.num("value")]])

    def broken(run, section, out):
        out["partial"] = 1.0
        raise RuntimeError("a bug")

    def dependent(run, section, out):
        if run.results.status("broken") != "ok":
            raise StepUnavailable("no input (step 2 did not run)")

    monkeypatch.setattr(demo, "STEPS", (("first", "First", first), ("broken", "Broken", broken),
                                        ("dependent", "Dependent", dependent)))
    messages = []
    doc = demo.run_steps(default_config(), tmp_path, progress=messages.append)
    steps = json.loads((tmp_path / "results.json").read_text())["steps"]
    assert steps["first"] == {"status": "ok", "value": 1.5}
    assert steps["broken"]["status"] == "failed" and "partial" not in steps["broken"]
    assert "RuntimeError: a bug" in steps["broken"]["reason"]
    assert "a bug" in (tmp_path / "logs" / "step2_broken.txt").read_text()
    assert steps["dependent"] == {"status": "unavailable", "reason": "no input (step 2 did not run)"}
    assert set(doc["timing_s"]) == {"first", "broken", "dependent"}
    html = (tmp_path / "report.html").read_text()
    assert 'data-json="/steps/first/value"' in html and "it failed — RuntimeError: a bug" in html
    assert any("Broken: failed" in m for m in messages)


def test_work_started_ahead_is_joined_by_its_step_and_fails_there(tmp_path, monkeypatch):
    """Work a step starts for a later one (demo.AHEAD) runs on another thread; the later step
    gets its result, or its exception as its own failure (traceback of the work in logs/); work
    no step took is still waited for before run_steps returns (nothing writes into the output
    directory afterwards)."""
    import threading
    import time

    from shapegen.pipeline import demo
    from shapegen.settings.config import default_config

    threads = {}

    def produce(tag):
        threads[tag] = threading.current_thread().name
        if tag == "bad":
            raise ValueError("early work broke")
        if tag == "late":
            time.sleep(0.3)
            (tmp_path / "late.txt").write_text("written by the background")
        return tag * 2

    def first(run, section, out):
        out["main"] = threading.current_thread().name

    def start(run):
        for tag in ("good", "bad", "late"):
            run.ahead(tag, produce, tag)

    def uses_good(run, section, out):
        out["got"] = run.take("good")

    def uses_bad(run, section, out):
        out["got"] = run.take("bad")

    def never_takes_late(run, section, out):
        raise RuntimeError("a bug before the take")

    monkeypatch.setattr(demo, "STEPS", (("first", "First", first), ("good", "Good", uses_good),
                                        ("bad", "Bad", uses_bad), ("late", "Late", never_takes_late)))
    monkeypatch.setattr(demo, "AHEAD", {"first": (start,)})
    demo.run_steps(default_config(), tmp_path)
    steps = json.loads((tmp_path / "results.json").read_text())["steps"]
    assert steps["good"] == {"status": "ok", "got": "goodgood"}
    assert threads["good"] != steps["first"]["main"]          # it did run elsewhere
    assert steps["bad"]["status"] == "failed" and "ValueError: early work broke" in steps["bad"]["reason"]
    log = (tmp_path / "logs" / "step3_bad.txt").read_text()
    assert "in produce" in log and "early work broke" in log   # the work's own frames
    assert steps["late"]["status"] == "failed"
    assert (tmp_path / "late.txt").read_text() == "written by the background"


def test_firmware_outcomes_computed_early_are_met_in_the_steps_order():
    """The firmware step's early calls: each value or exception once, at the step's call;
    a call not made early is made in line; other commands than the early ones are not used."""
    import pytest

    from shapegen.pipeline.steps.firmware import Early

    cmd = (np.zeros(1), np.ones(1), "x")
    early = Early({"a": cmd})
    assert early.compute("one", lambda v: v + 1, 1)
    assert not early.compute("two", lambda: 1 / 0)
    assert early.call("one", lambda v: -1, 0) == 2
    with pytest.raises(ZeroDivisionError):
        early.call("two", lambda: 0)
    assert early.call("one", lambda v: v * 10, 3) == 30         # taken once; again in line
    assert early.matches({"a": cmd})
    assert not early.matches({"a": (np.zeros(1), np.ones(1), "x")})   # a new command object
    assert not early.matches({"a": cmd, "b": cmd})


def test_work_started_in_a_process_is_taken_by_its_step(tmp_path, monkeypatch):
    """run.ahead_in_process: the work runs in another process; the step taking it gets its
    result, and a process no step took does not keep run_steps from returning."""
    import os

    from shapegen.pipeline import demo
    from shapegen.settings.config import default_config

    def first(run, section, out):
        run.ahead_in_process("pid", os.getpid)
        run.ahead_in_process("untaken", os.getpid)

    def second(run, section, out):
        out["pid"] = run.take("pid")

    monkeypatch.setattr(demo, "STEPS", (("first", "First", first), ("second", "Second", second)))
    demo.run_steps(default_config(), tmp_path)
    steps = json.loads((tmp_path / "results.json").read_text())["steps"]
    assert steps["second"]["status"] == "ok" and steps["second"]["pid"] != os.getpid()


def test_the_demo_tells_a_stored_schedule_by_its_fallback_design(monkeypatch):
    """A warm demo forks no schedule design: it asks the store for the schedule's fallback, so
    the question must be the design design_schedule asks first (same bands, same arguments)."""
    import types

    import pytest

    from shapegen.pipeline.steps import schedule as step
    from shapegen.settings.config import default_config
    from shapegen.shaping import banddesign
    from shapegen.shaping.schedule import design_schedule

    class Stop(Exception):
        pass

    calls = []

    def first_design(bands, vtol, min_interval_s, **kw):
        calls.append((bands, vtol, min_interval_s, kw))
        raise Stop

    cfg = default_config()
    run = types.SimpleNamespace(cfg=cfg, quick=False, tick_s=cfg["controller.tick_us"] * 1e-6)
    args, kw = step._design_inputs(run, cfg["maneuver.distance_m"], cfg["maneuver.trolley_speed_m_s"])
    with pytest.raises(Stop):
        design_schedule(*args, **{k: v for k, v in kw.items() if k != "cache"}, design_fn=first_design)
    asked = []
    monkeypatch.setattr(banddesign, "band_command_stored", lambda *a, **k: asked.append((a, k)) or True)
    assert step._stored(args, kw)
    (a, k), = asked
    bands, vtol, min_iv, design_kw = calls[0]
    assert [list(map(float, b)) for b in a[0]] == [list(map(float, b)) for b in bands]
    assert (a[1], a[2]) == (vtol, min_iv)
    assert k == {"damping": design_kw.get("damping", 0.0), "tick_s": design_kw["tick_s"]}
