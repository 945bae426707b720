"""The operator page's server: one page, one WebSocket feed, one poller thread.

The poller reads the controller (:mod:`shapegen.hmi.sources`) at ``rate_hz`` (default 20 Hz,
twice the 10 Hz the page needs, so that an update is at most one period plus one round
trip old) and pushes every view to every connected page over a WebSocket (``/ws``); a page
that connects gets the latest view at once. ``/state.json`` is the latest view for scripts.

Why ``websockets``: one small, pure-Python, asyncio-native library that serves both the
WebSocket and the few plain HTTP responses a single page needs (``process_request``); it is
maintained, typed, has no further dependencies, and a WebSocket push has no polling delay of
its own, unlike a page that polls a JSON endpoint.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from importlib import resources

from shapegen.errors import UserError


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise UserError(f"listen: expected HOST:PORT such as 127.0.0.1:8080, got {text!r}", param="listen")
    try:
        p = int(port)
    except ValueError:
        raise UserError(f"listen: port {port!r} is not a whole number", param="listen") from None
    if not 0 <= p <= 65535:
        raise UserError(f"listen: port {p} is outside 0..65535", param="listen")
    return host.strip("[]"), p


def page_html() -> bytes:
    return resources.files(__package__).joinpath("page.html").read_bytes()


class Poller(threading.Thread):
    """Reads the source at ``rate_hz`` and hands each view (JSON text) to ``publish``."""

    def __init__(self, source, rate_hz: float, publish):
        super().__init__(daemon=True)
        self.source, self.period, self.publish = source, 1.0 / rate_hz, publish
        self.stop = threading.Event()
        self.seq = 0

    #: consecutive failed reads before the page says "not answering" (one lost reply on a
    #: busy line must not flash the panel)
    MISSES = 3

    def run(self) -> None:
        next_t = time.monotonic()
        good, misses = None, 0
        while not self.stop.is_set():
            try:
                view = self.source.read()
                good, misses = view, 0
            except Exception as exc:  # noqa: BLE001 - shown on the page, the poller carries on
                misses += 1
                if good is not None and misses < self.MISSES:
                    view = dict(good, missed_reads=misses)
                else:
                    view = {"connected": False, "protocol": self.source.protocol, "t": time.time(),
                            "error": f"{exc.__class__.__name__}: {exc}"}
            self.seq += 1
            view["seq"] = self.seq
            self.publish(json.dumps(view, allow_nan=False))
            next_t += self.period
            delay = next_t - time.monotonic()
            if delay < 0:
                next_t = time.monotonic()       # a slow read: no burst of catch-up reads
            self.stop.wait(max(0.0, delay))


async def serve_page(source, host: str, port: int, rate_hz: float = 20.0, ready=None) -> None:
    """Serve until cancelled; ``ready(url)`` is called once the socket listens."""
    from websockets.asyncio.server import broadcast, serve
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    page = page_html()
    clients: set = set()
    latest = {"text": json.dumps({"connected": False, "protocol": source.protocol, "seq": 0})}
    loop = asyncio.get_running_loop()

    def publish_in_loop(text: str) -> None:
        latest["text"] = text
        broadcast(clients, text)

    def publish(text: str) -> None:          # from the poller thread
        loop.call_soon_threadsafe(publish_in_loop, text)

    def respond(status: int, body: bytes, ctype: str) -> Response:
        return Response(status, "OK" if status == 200 else "Not Found",
                        Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                                 ("Cache-Control", "no-store")]), body)

    def process_request(connection, request):
        path = request.path.split("?", 1)[0]
        if path == "/ws":
            return None
        if path in ("/", "/index.html"):
            return respond(200, page, "text/html; charset=utf-8")
        if path == "/state.json":
            return respond(200, latest["text"].encode(), "application/json")
        return respond(404, b"not found\n", "text/plain")

    async def handler(ws):
        clients.add(ws)
        try:
            await ws.send(latest["text"])
            await ws.wait_closed()
        finally:
            clients.discard(ws)

    poller = Poller(source, rate_hz, publish)
    try:
        server_cm = serve(handler, host, port, process_request=process_request)
        server = await server_cm.__aenter__()
    except OSError as exc:
        raise UserError(f"listen: cannot listen on {host}:{port} ({exc.strerror or exc})", param="listen") from None
    try:
        bound = server.sockets[0].getsockname()
        url = f"http://{host if ':' not in host else '[' + host + ']'}:{bound[1]}/"
        poller.start()
        if ready is not None:
            ready(url)
        await asyncio.Future()               # until cancelled
    finally:
        poller.stop.set()
        # Tell the open pages "going away", then stop without waiting for the rest: a browser's
        # idle pre-connection (a TCP socket that has sent no request yet) would otherwise hold
        # the server's close for the library's 10 s open_timeout after Ctrl-C.
        server.close()
        pages = [asyncio.ensure_future(ws.wait_closed()) for ws in list(clients)]
        if pages:
            await asyncio.wait(pages, timeout=2.0)
