"""A small Chrome DevTools Protocol client: headless Chromium driven over its debugging
WebSocket (``--remote-debugging-port``), for tests and benchmarks that open a page in a real
browser (playwright is not available offline; this is the few calls they need)."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
import urllib.request

from proc_support import spawn, stop_process

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# Chromium starts two chrome_crashpad_handler processes that daemonise into sessions of their
# own, outside the browser's process group (a killpg misses them), and inherit its stderr (what
# kept the old stderr drain, a `cat`, running for minutes after a failed test). There is no flag
# to leave them out: --disable-breakpad does not stop crashpad and Chromium 156 has no
# --disable-crash-reporter; its --disable-crashpad-for-testing leaves the handler out but then
# no page ever loads. So the handlers keep their database in the profile (XDG_CONFIG_HOME), and
# the profile's path in every command line of the tree is how Browser.close finds them all.
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-extensions", "--disable-background-timer-throttling",
         "--disable-renderer-backgrounding"]


class Browser:
    """Headless Chromium on a fresh profile; a context manager (or call :meth:`close`). A failure
    while starting stops whatever had started."""

    def __init__(self, width: int = 800, height: int = 480, timeout_s: float = 60.0):
        from websockets.sync.client import connect
        if CHROMIUM is None:
            raise RuntimeError("chromium not installed")
        self.profile = tempfile.mkdtemp(prefix="sg-chromium-")
        self.proc = self._ws_cm = None
        try:
            # stderr to a file, not a pipe: nothing has to drain it, and it is there to read
            # when the browser does not come up
            self.log_path = os.path.join(self.profile, "chromium.log")
            with open(self.log_path, "wb") as log:
                self.proc = spawn([CHROMIUM, *FLAGS, f"--user-data-dir={self.profile}",
                                   "--remote-debugging-port=0", f"--window-size={width},{height}",
                                   "about:blank"], marker=self.profile, stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=log,
                                  env={**os.environ, "XDG_CONFIG_HOME": os.path.join(self.profile, "config")})
            port = self._devtools_port(timeout_s)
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
        except BaseException:
            self.close()
            raise

    def _devtools_port(self, timeout_s: float) -> int:
        """The port Chromium chose, from the DevToolsActivePort file it writes into the profile."""
        active = os.path.join(self.profile, "DevToolsActivePort")
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                with open(active) as f:
                    first = f.readline().strip()
                if first.isdigit():
                    return int(first)
            except FileNotFoundError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                with open(self.log_path, errors="replace") as f:
                    tail = f.read()[-2000:]
                raise RuntimeError(f"chromium did not start its DevTools endpoint:\n{tail}")
            time.sleep(0.05)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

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
        """Stop the browser's whole tree (its group and anything carrying its profile's path)."""
        if self._ws_cm is not None:
            try:
                self._ws_cm.__exit__(None, None, None)
            except Exception:  # noqa: BLE001 - closing anyway
                pass
            self._ws_cm = None
        if self.proc is not None:
            stop_process(self.proc)
        shutil.rmtree(self.profile, ignore_errors=True)
