"""`shapegen demo --quick`: the report agrees with results.json, renders in Chromium, is reproducible.

One quick demo runs per session (module fixture); the install test (test_demo_install.py) runs a
second one from a fresh venv with the `init` template and compares it with this one.
"""

from __future__ import annotations

import base64
import csv
import json
import shutil
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from _demo_shared import quick_demo  # noqa: F401  (the shared session fixture)

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def shared_reference() -> Path | None:
    from conftest import REFERENCE  # the paper's tables, vendored (tests/data/reference)
    return REFERENCE


class _Cells(HTMLParser):
    """Collect <td data-json=...> cells (pointer, fmt, value, text) and every <img>."""

    def __init__(self):
        super().__init__()
        self.cells, self.imgs, self.links = [], [], []
        self._cur = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "td" and "data-json" in a:
            self._cur = [a["data-json"], a.get("data-fmt", ".4g"), a.get("data-value"), ""]
        if tag == "img":
            self.imgs.append(a)
        for k in ("src", "href"):
            if k in a and tag != "img":
                self.links.append(a[k])

    def handle_data(self, data):
        if self._cur is not None:
            self._cur[3] += data

    def handle_endtag(self, tag):
        if tag == "td" and self._cur is not None:
            self.cells.append(tuple(self._cur))
            self._cur = None


def _pointer(doc, pointer: str):
    for part in pointer.lstrip("/").split("/"):
        part = part.replace("~1", "/").replace("~0", "~")
        doc = doc[int(part)] if isinstance(doc, list) else doc[part]
    return doc


def _results(out: Path) -> dict:
    return json.loads((out / "results.json").read_text())


def test_every_number_in_the_report_is_the_json_value(quick_demo):
    out, _, _ = quick_demo
    results = _results(out)
    p = _Cells()
    p.feed((out / "report.html").read_text(encoding="utf-8"))
    assert len(p.cells) >= 40, "the report should carry its numbers as JSON-pointer cells"
    from shapegen.report.html import format_number
    for pointer, fmt, _value, text in p.cells:
        value = _pointer(results, pointer)          # KeyError = a number not in results.json
        assert text.strip() == format_number(value, fmt), pointer
    pointers = {c[0] for c in p.cells}
    # the headline figures of every step are in the report
    for must in ("/steps/modes/linear/bands/f1_hz/0", "/steps/modes/multibody/bands/f2_hz/1",
                 "/steps/shapers/commands/paper/toggles", "/steps/shapers/commands/paper/worst_v_per_band/0",
                 "/steps/maneuvers/rows/0/unshaped_pp_m"):
        assert must in pointers, must


def test_stdout_json_is_results_json_and_steps_ran(quick_demo):
    out, stdout_json, stderr = quick_demo
    assert stdout_json == _results(out)
    assert "[1/6]" in stderr and "[6/6]" in stderr            # progress went to stderr
    steps = stdout_json["steps"]
    assert steps["modes"]["status"] == "ok" and steps["shapers"]["status"] == "ok"
    assert steps["maneuvers"]["status"] == "ok"
    for key, step in steps.items():
        assert step["status"] in ("ok", "unavailable"), (key, step.get("reason"))
    for f in stdout_json["files"]:
        assert (out / f).exists(), f


def test_demo_physics_against_the_paper(quick_demo):
    """Independent references: Table 4 (the paper's convolved command) and linear ≈ multibody."""
    out, _, _ = quick_demo
    st = _results(out)["steps"]
    ref = shared_reference()
    if ref is not None:
        with open(ref / "table_4_convolved_command.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        t4 = np.array([float(r["time_s"]) for r in rows])
        paper = st["shapers"]["commands"]["paper"]
        assert paper["toggles"] == len(t4)
        # exact UM-EI designs vs the paper's table-based ones: within 0.002 low-mode periods
        assert np.max(np.abs(np.array(paper["times_s"]) - t4)) < 0.002 / 0.116
        assert paper["unity_magnitude"] is True
    lin = {(r["length_m"], r["offset_m"]): r for r in st["modes"]["linear"]["rows"]}
    for r in st["modes"]["multibody"]["rows"]:
        l = lin[(r["length_m"], r["offset_m"])]
        assert r["f1_hz"] == pytest.approx(l["f1_hz"], rel=0.01)
        assert r["f2_hz"] == pytest.approx(l["f2_hz"], rel=0.01)
    # shaped maneuvers leave less sway than unshaped ones everywhere on the grid
    for row in st["maneuvers"]["rows"]:
        assert row["paper_pp_m"] < row["unshaped_pp_m"]


def test_report_is_self_contained(quick_demo):
    out, _, _ = quick_demo
    text = (out / "report.html").read_text(encoding="utf-8")
    p = _Cells()
    p.feed(text)
    assert p.imgs, "no figures"
    embedded = set()
    for img in p.imgs:
        assert img["src"].startswith("data:image/png;base64,")
        data = base64.b64decode(img["src"].split(",", 1)[1])
        assert data.startswith(b"\x89PNG\r\n\x1a\n")
        embedded.add(img.get("data-file"))
    assert all(not l.startswith(("http:", "https:", "file:")) for l in p.links)
    for png in out.glob("*.png"):                  # every figure written is in the report
        assert png.name in embedded, png.name


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
def test_report_renders_in_headless_chromium(quick_demo, tmp_path):
    out, _, _ = quick_demo
    url = (out / "report.html").as_uri()
    profile = tempfile.mkdtemp(prefix="chromium-profile-", dir=tmp_path)
    dom = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--dump-dom", url],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    p = _Cells()
    p.feed(dom.stdout)
    n = len(p.imgs)
    assert n >= 3
    assert f'data-figures-decoded="{n}/{n}"' in dom.stdout, "a figure did not decode in the browser"
    assert all(img.get("data-decoded") == "yes" for img in p.imgs)
    # and it paints: the screenshot is not blank
    shot = tmp_path / "shot.png"
    profile2 = tempfile.mkdtemp(prefix="chromium-profile-", dir=tmp_path)
    proc = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--user-data-dir={profile2}", f"--screenshot={shot}",
                           "--window-size=1200,2400", url], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and shot.exists(), proc.stderr[-2000:]
    import matplotlib.image as mpimg
    px = mpimg.imread(shot)[..., :3]
    assert (px.mean(axis=2) < 0.9).mean() > 0.05      # text, tables and figures, not a white page


def test_human_summary_quotes_the_results(quick_demo):
    from shapegen.pipeline.demo import summary_lines
    out, results, _ = quick_demo
    lines = summary_lines(results, out)
    assert lines[0].endswith("report.html")
    assert [ln.split()[0] for ln in lines[1:]] == sorted(ln.split()[0] for ln in lines[1:])  # steps 1..6 in order
    text = "\n".join(lines)
    paper = results["steps"]["shapers"]["commands"]["paper"]
    assert f"{paper['toggles']:3d} toggles, {paper['duration_s']:.3f} s" in text
    b = results["steps"]["modes"]["multibody"]["bands"]
    assert f"f1 {b['f1_hz'][0]:.4f}-{b['f1_hz'][1]:.4f} Hz" in text
    sc = results["steps"]["maneuvers"]["schedule"]         # the saving of step 3c, quoted
    passing = sum(r["pass"] for r in sc["rows"])
    assert (f"{len(sc['segments'])} ℓ segments, worst {sc['worst_duration_s']:.3f} s, mean "
            f"{sc['mean_duration_s']:.3f} s vs fixed {sc['fallback_duration_s']:.3f} s") in text
    assert f"at {passing}/{len(sc['rows'])} configurations" in text


def test_shapegens_command_is_designed_for_the_envelope_it_found(quick_demo):
    """Default crane: bands_hz = [] → the multibody bands ± band_margin_pct (2 %); the report
    states them, shows no 'guarantee does not hold' note, and the command meets Vtol on the tick."""
    out, results, _ = quick_demo
    m = results["steps"]["modes"]
    b = m["multibody"]["bands"]
    assert m["design_bands_source"] == "envelope ± 2 %" and m["design_band_margin_pct"] == 2.0
    expect = [[b["f1_hz"][0] * 0.98, b["f1_hz"][1] * 1.02], [b["f2_hz"][0] * 0.98, b["f2_hz"][1] * 1.02]]
    assert np.allclose(m["design_bands_hz"], expect, rtol=1e-12)
    assert m["design_bands_cover_envelope"] == [True, True]
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "does not hold everywhere" not in html
    assert "widened by 2 % on both sides" in html
    assert results["steps"]["shapers"]["commands"]["shapegen"]["meets_vtol"] is True


def test_the_schedule_section_checks_every_table_through_the_configured_machine(quick_demo):
    """Step 3c's last column is the schedule document's machine check (design --schedule hoist):
    every table of the demo's schedule through the relays' mean delays and the emulated speed
    drive, recomputed here from schedule.json and the configured machine; the velocity-step V
    of each table is its design's own worst V."""
    from emulator.params import default_params, speed_drive
    from emulator.schedule_study import machine_check
    from shapegen.settings.config import default_config
    out, results, _ = quick_demo
    cfg = default_config()
    sched = json.loads((out / "schedule.json").read_text())
    got = results["steps"]["maneuvers"]["schedule"]["machine_check"]
    want = machine_check(sched, speed_drive(default_params(), cfg["maneuver.trolley_speed_m_s"]), cfg["shaper.vtol"],
                         cfg["drive.relay_operate_ms"] * 1e-3, cfg["drive.relay_release_ms"] * 1e-3)
    assert (got["relay_operate_ms"], got["relay_release_ms"]) == (cfg["drive.relay_operate_ms"],
                                                                  cfg["drive.relay_release_ms"]) != (0, 0)
    assert [t["table"] for t in got["tables"]] == ["fallback"] + [f"segment {i}" for i in
                                                                   range(1, len(sched["segments"]) + 1)]
    for g, w in zip(got["tables"], want["tables"]):
        np.testing.assert_allclose(g["worst_v_per_band"], w["worst_v_per_band"], rtol=1e-12)
        assert g["pass"] == w["pass"]
    for t, entry in zip(got["tables"], [sched["fallback"]] + sched["segments"]):
        np.testing.assert_allclose(t["velocity_step_v_per_band"], [b["worst_v"] for b in entry["worst_v_per_band"]],
                                   rtol=0.05)
    assert got["failures"] == sum(not t["pass"] for t in got["tables"])
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "through relays + drive (%)" in html and f"{got['failures']} of {len(got['tables'])} tables" in html
