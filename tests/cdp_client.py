"""A small Chrome DevTools Protocol client: headless Chromium driven over its debugging
WebSocket (``--remote-debugging-port``), for tests and benchmarks that open a page in a real
browser (playwright is not available offline; this is the few calls they need)."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request

from proc_support import stop_process

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-extensions", "--disable-background-timer-throttling",
         "--disable-renderer-backgrounding"]


class Browser:
    def __init__(self, width: int = 800, height: int = 480, timeout_s: float = 60.0):
        from websockets.sync.client import connect
        if CHROMIUM is None:
            raise RuntimeError("chromium not installed")
        self.profile = tempfile.mkdtemp(prefix="sg-chromium-")
        self.proc = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={self.profile}",
                                      "--remote-debugging-port=0", f"--window-size={width},{height}",
                                      "about:blank"], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout_s
        port = None
        while port is None:
            line = self.proc.stderr.readline()
            if not line:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("chromium did not start its DevTools endpoint")
                continue
            m = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
            if m:
                port = int(m.group(1))
        self._drain = subprocess.Popen(["cat"], stdin=self.proc.stderr, stdout=subprocess.DEVNULL)
        pages = []
        while not pages:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                pages = [p for p in json.load(r) if p.get("type") == "page"]
            if not pages:
                time.sleep(0.1)
        self._ws_cm = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=timeout_s)
        self.ws = self._ws_cm.__enter__()
        self._id = 0
        # the page's viewport is the panel's screen, whatever the headless window's frame
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=1, mobile=False)

    def call(self, method: str, timeout_s: float = 30.0, **params):
        self._id += 1
        my = self._id
        self.ws.send(json.dumps({"id": my, "method": method, "params": params}))
        deadline = time.monotonic() + timeout_s
        while True:
            msg = json.loads(self.ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if msg.get("id") == my:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def goto(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def eval(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expression}: {r['exceptionDetails'].get('text')}")
        return r.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout_s: float = 10.0, poll_s: float = 0.01):
        """Poll ``expression`` until truthy; returns (value, time.monotonic() when seen)."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                v = self.eval(expression)
            except RuntimeError:
                v = None
            now = time.monotonic()
            if v:
                return v, now
            if now > deadline:
                raise TimeoutError(f"timed out waiting for {expression}")
            time.sleep(poll_s)

    def screenshot(self, path) -> None:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        with open(path, "wb") as f:
            f.write(base64.b64decode(data))

    def close(self) -> None:
        try:
            self._ws_cm.__exit__(None, None, None)
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        stop_process(self.proc)
        self._drain.wait(5)
        shutil.rmtree(self.profile, ignore_errors=True)
