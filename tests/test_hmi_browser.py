"""`shapegen hmi` in headless Chromium against `shapegen emulate --serve`.

The machine's joystick and safety input are driven through the serve process's stdin; the
page is read through the DevTools protocol. The countdown must reach zero (the RELEASE NOW
cue) within 0.2 s of the learned release instant, and the E-stop banner must appear within
0.2 s of opening the safety input.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from shapegen.firmware.render import render_tree

sys.path.insert(0, str(Path(__file__).parent))
from cdp_client import CHROMIUM, Browser  # noqa: E402
from proc_support import spawn, stop_process  # noqa: E402

pytest.importorskip("websockets")
pytest.importorskip("pymodbus")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (.ci/install)")

ROOT = Path(__file__).resolve().parents[1]
HOLD_S = 0.8       # the countdown's subject, not the hold's length: above the 0.5 s command
CUE = "document.getElementById('cue-label').textContent"
BANNER = ("document.getElementById('banner').className.includes('on') && "
          "document.getElementById('banner').textContent")


class Rig:
    """serve + hmi + browser; ``set(name, level)`` moves the emulated machine's inputs. A context
    manager; a failure while it starts (a browser that never shows the page) stops what had
    started, each process with its own process group."""

    def __init__(self, fw: Path, target: str, extra=(), browser: Browser | None = None):
        self.procs = []
        self.browser = None
        self._own_browser = browser is None       # a module's browser is the module's to close
        try:
            self.serve = self._start([sys.executable, "-m", "shapegen", "emulate", "--firmware", str(fw),
                                      "--target", target, "--serve", "--plant", "none", *extra], stdin=True)
            lines = [self.serve.stdout.readline().split() for _ in range(2 if target == "psoc5lp" else 1)]
            self.ports = {k: v for k, v in lines}
            assert "MODBUS" in self.ports, lines
            self.hmi = self._start([sys.executable, "-m", "shapegen", "hmi", "--port", self.ports["MODBUS"],
                                    "--listen", "127.0.0.1:0"])
            head = self.hmi.stdout.readline().split()
            assert head[0] == "HMI", head
            self.url = head[1]
            self.browser = Browser() if browser is None else browser
            self.browser.goto(self.url)
            self.browser.wait_for("window.__hmi && window.__hmi.updates > 2 && window.__hmi.last.connected",
                                  timeout_s=30)
        except BaseException:
            self.close()
            raise

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _start(self, cmd, stdin=False):
        p = spawn(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True,
                  stdin=subprocess.PIPE if stdin else subprocess.DEVNULL)
        self.procs.append(p)
        return p

    def set(self, name: str, level: int) -> float:
        self.serve.stdin.write(f"{name} {level}\n")
        self.serve.stdin.flush()
        return time.monotonic()

    def view(self):
        return self.browser.eval("window.__hmi.last")

    def close(self):
        if self.browser is not None:
            if self._own_browser:
                self.browser.close()
            else:                                   # off this rig's page before its HMI stops
                try:
                    self.browser.goto("about:blank")
                except Exception:  # noqa: BLE001 - a broken browser: the module's finaliser stops it
                    pass
        for p in reversed(self.procs):
            stop_process(p)


@pytest.fixture(scope="module")
def browser():
    """One Chromium for the module's rigs (each navigates it to its own HMI page)."""
    with Browser() as b:
        yield b


@pytest.fixture(scope="module", params=["psoc5lp", "s7-200"])
def fw(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("hmi") / "fw"
    render_tree([0.0, 0.3, 0.5], [1.0, -1.0, 1.0], {}, request.param, 1000, out)
    return out, request.param


def test_countdown_reaches_zero_at_the_release_instant_and_the_estop_banner_follows(fw, browser, tmp_path):
    with Rig(*fw, browser=browser) as rig:
        b = rig.browser
        done = b.eval("window.__hmi.last.maneuvers")
        for _ in range(2):                    # teach the learned hold
            rig.set("joy_fwd", 1)
            time.sleep(HOLD_S)
            rig.set("joy_fwd", 0)
            done += 1                         # the release's shaped stop over, not a fixed wait
            b.wait_for(f"window.__hmi.last.maneuvers >= {done} && window.__hmi.last.state == 'idle'",
                       timeout_s=5)
        learned, _ = b.wait_for("window.__hmi.last.state == 'idle' && window.__hmi.last.learned_s")
        assert abs(learned - HOLD_S) < 0.3       # the emulated machine under load: input latency varies
        t_press = rig.set("joy_fwd", 1)
        # The release instant on the controller's clock: a view's read time plus the cue it read
        # (wall clock -> this process's monotonic clock), from the first views of the hold.
        v, _ = b.wait_for("window.__hmi.last.release_cue_s > 0.3 && window.__hmi.last")
        offset = time.time() - time.monotonic()
        release_at = v["t"] - offset + v["release_cue_s"]
        assert abs((release_at - t_press) - learned) < 0.5      # the press as the page saw it
        b.screenshot(tmp_path / "countdown.png")
        _, t_zero = b.wait_for(f"{CUE} == 'RELEASE NOW'", timeout_s=HOLD_S + 2)
        assert b.eval("document.getElementById('cue').textContent") == "0.0"
        # the cue a view carries was read up to one Modbus round trip before its time stamp
        assert -0.1 <= t_zero - release_at <= 0.2, (t_zero - release_at, learned)
        rig.set("joy_fwd", 0)
        b.wait_for("window.__hmi.last.state == 'idle'", timeout_s=3)
        t_open = rig.set("safety", 0)
        text, t_banner = b.wait_for(BANNER, timeout_s=2)
        assert "E-STOP" in text and t_banner - t_open <= 0.2, t_banner - t_open
        b.wait_for("window.__hmi.last.state == 'lockout'", timeout_s=1)
        b.screenshot(tmp_path / "estop.png")
        rig.set("safety", 1)
        b.wait_for(f"!({BANNER})", timeout_s=2)
        import matplotlib.image as mpimg
        for name in ("countdown.png", "estop.png"):
            px = mpimg.imread(tmp_path / name)
            assert px.shape[:2] == (480, 800)
        red = mpimg.imread(tmp_path / "estop.png")[:40, :, :3]
        assert (red[..., 0] > 0.6).mean() > 0.5 and (red[..., 1] < 0.2).mean() > 0.3   # the banner


def test_hmi_rejects_bad_options_in_one_line(cli):
    for args, option in ((["--port", "/dev/null", "--listen", "nonsense"], "--listen"),
                         (["--port", "/dev/null", "--protocol", "can"], "--protocol"),
                         (["--port", "/dev/null", "--address", "300"], "--address"),
                         (["--port", "/nonexistent/tty", "--listen", "127.0.0.1:0"], "--port")):
        r = cli("hmi", *args, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and option in lines[0] and "Traceback" not in r.stderr, r.stderr
        assert r.stdout == ""


def test_hmi_over_the_bench_link_follows_a_maneuver(tmp_path):
    import json
    import urllib.request
    out = tmp_path / "fw"
    render_tree([0.0, 0.3, 0.5], [1.0, -1.0, 1.0], {}, "psoc5lp", 1000, out)
    procs = []
    try:
        serve = spawn([sys.executable, "-m", "shapegen", "emulate", "--firmware", str(out),
                       "--target", "psoc5lp", "--serve", "--plant", "none"], cwd=ROOT,
                      stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
        procs.append(serve)
        ports = dict(serve.stdout.readline().split() for _ in range(2))
        hmi = spawn([sys.executable, "-m", "shapegen", "hmi", "--port", ports["PORT"],
                     "--protocol", "bench", "--listen", "127.0.0.1:0"], cwd=ROOT,
                    stdout=subprocess.PIPE, text=True)
        procs.append(hmi)
        url = hmi.stdout.readline().split()[1]

        def wait(pred, timeout_s=5.0):
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                v = json.load(urllib.request.urlopen(url + "state.json", timeout=5))
                if pred(v):
                    return v
                time.sleep(0.02)
            raise AssertionError(f"timed out, last view {v}")
        wait(lambda v: v.get("connected") and v["state"] == "idle")
        serve.stdin.write("joy_fwd 1\n")
        serve.stdin.flush()
        wait(lambda v: v.get("state") == "pressed")
        time.sleep(0.8)
        serve.stdin.write("joy_fwd 0\n")
        serve.stdin.flush()
        v = wait(lambda v: v.get("state") == "idle" and len(v["edges"]) >= 4, 3.0)
        assert v["protocol"] == "bench" and abs(v["last_hold_s"] - 0.8) < 0.1
        # the controller's own output trace: run on at 0, the toggles 0.3 / 0.5 s after each transition
        runs = [e for e in v["edges"] if e["event"].startswith("outputs")]
        assert runs[0]["time_s"] == 0.0 and abs(runs[1]["time_s"] - 0.3) < 1e-9
    finally:
        for p in reversed(procs):
            stop_process(p)


def test_the_page_shows_the_segment_and_hoist_length_read_over_modbus(tmp_path, hoist_schedule, browser):
    """A scheduled controller's segment, hoist reading and fallback reach the page through the
    Modbus registers: in ``/state.json`` and on the rendered page, for a length in a segment,
    then under an encoder fault (the fallback)."""
    import json
    import urllib.request

    from schedule_support import psoc_schedule_tree
    doc = hoist_schedule(3)
    fw = psoc_schedule_tree(doc, tmp_path / "fw")         # the tree (and host build) of test_bench_schedule.py
    lo, hi = doc["segments"][1]["hoisting_length_m"]
    mm = int(round((lo + hi) * 500))
    with Rig(fw, "psoc5lp", extra=("--length", f"{mm / 1000:.3f}"), browser=browser) as rig:
        b = rig.browser
        b.wait_for("window.__hmi.last.segment === 2", timeout_s=10)
        v = json.load(urllib.request.urlopen(rig.url + "state.json", timeout=5))
        assert (v["segment"], v["hoist_length_m"], v["fallback_in_use"]) == (2, mm / 1000, False), v
        b.wait_for("document.getElementById('segment').textContent === '2'", timeout_s=5)
        assert b.eval("document.getElementById('hoist').textContent") == f"{mm / 1000:.3f}"
        assert b.eval("document.getElementById('schedule-row').hidden") is False
        rig.serve.stdin.write("hoist_invalid\n")
        rig.serve.stdin.flush()
        b.wait_for("document.getElementById('segment').textContent === 'fallback'", timeout_s=5)
        v = json.load(urllib.request.urlopen(rig.url + "state.json", timeout=5))
        assert (v["segment"], v["hoist_length_m"], v["fallback_in_use"]) == (0, None, True), v
        assert b.eval("document.getElementById('hoist').textContent") == "--"
        # beyond the 16-bit register (65534 = 65.534 m or longer): "out of range", no length
        rig.serve.stdin.write("hoist_mm 70000\n")
        rig.serve.stdin.flush()
        b.wait_for("window.__hmi.last.hoist_out_of_range === true", timeout_s=5)
        v = json.load(urllib.request.urlopen(rig.url + "state.json", timeout=5))
        assert (v["segment"], v["hoist_length_m"], v["hoist_out_of_range"], v["fallback_in_use"]) == \
            (0, None, True, True), v
        b.wait_for("document.getElementById('hoist').textContent.startsWith('out of range')", timeout_s=5)
        assert b.eval("document.getElementById('hoist').textContent") == "out of range (\u2265 65.534 m)"
        assert b.eval("document.getElementById('hoist-unit').hidden") is True
        rig.serve.stdin.write(f"hoist_mm {mm}\n")                     # back in range: the figure again
        rig.serve.stdin.flush()
        b.wait_for("document.getElementById('segment').textContent === '2'", timeout_s=5)
        assert b.eval("document.getElementById('hoist').textContent") == f"{mm / 1000:.3f}"
        assert b.eval("document.getElementById('hoist-unit').hidden") is False


# ---- a failing HMI test leaves no process behind ---------------------------------------------

_FAILING_RIGS = '''
import signal, time
import pytest
from cdp_client import Browser
from shapegen.firmware.render import render_tree
from test_hmi_browser import Rig

@pytest.fixture
def fw(tmp_path):
    render_tree([0.0, 0.3, 0.5], [1.0, -1.0, 1.0], {}, "psoc5lp", 1000, tmp_path / "fw")
    return tmp_path / "fw"

def test_the_browser_never_shows_the_page(fw, monkeypatch):
    def never(self, expression, **kw):
        raise TimeoutError("the page never came up (on purpose)")
    monkeypatch.setattr(Browser, "wait_for", never)
    Rig(fw, "psoc5lp")

@pytest.mark.timeout(120)
def test_times_out_inside_the_rig(fw):
    with Rig(fw, "psoc5lp") as rig:
        assert rig.browser.eval("window.__hmi.last.connected")
        # pytest-timeout's own SIGALRM handler, fired now instead of after 120 s
        signal.setitimer(signal.ITIMER_REAL, 0.2)
        time.sleep(60)
'''


def test_a_failing_hmi_test_leaves_no_process_behind(tmp_path):
    """The serve process, the HMI and the browser with all its helpers are gone when a test
    fails while the rig starts (the page never comes up) or times out while it runs: a pytest
    run of two such tests, every process of it marked by an environment variable its
    descendants inherit, leaves no process with that mark."""
    import os
    import uuid

    from proc_support import wait_gone
    (tmp_path / "test_failing_rigs.py").write_text(_FAILING_RIGS)
    mark = f"SG_ORPHAN_PROBE={uuid.uuid4().hex}"
    env = {**os.environ, mark.split("=")[0]: mark.split("=")[1],
           "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)])}
    env.pop("PYTEST_ADDOPTS", None)
    run = subprocess.run([sys.executable, "-m", "pytest", "-p", "conftest", "-p", "no:cacheprovider",
                          "-o", "addopts=", "-q", "-n", "0", "--rootdir", str(tmp_path), str(tmp_path)],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 1 and "2 failed" in run.stdout, run.stdout[-3000:] + run.stderr[-2000:]
    assert "never came up (on purpose)" in run.stdout and "Failed: Timeout" in run.stdout, run.stdout[-3000:]
    left = wait_gone(mark, "environ", timeout_s=10, poll_s=0.1)
    names = []
    for pid in left:
        try:
            names.append(Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")[:120].decode())
        except OSError:
            pass
    assert not left, names
