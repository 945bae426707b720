"""``shapegen hmi --port PORT [--protocol modbus|bench] [--listen 127.0.0.1:8080]``: the operator page."""

from __future__ import annotations

import asyncio
import signal
import sys

from shapegen.cli.commands._common import add_standard_options
from shapegen.errors import UserError
from shapegen.cli.parameters import keyed_option
from shapegen.firmware import modbus_map


def register(subparsers) -> None:
    p = subparsers.add_parser("hmi", help="serve the operator's web page for a controller",
                              description=__doc__.splitlines()[0])
    p.add_argument("--port", required=True, metavar="PORT",
                   help="the controller's serial port (Modbus: the MODBUS line of emulate --serve)")
    p.add_argument("--protocol", default="modbus", metavar="modbus|bench",
                   help="Modbus RTU register map (default) or the bench link")
    p.add_argument("--listen", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where the page is served (default 127.0.0.1:8080; port 0 = any free port)")
    keyed_option(p, "--address", "controller.modbus_slave_address", "Modbus slave address", metavar="N")
    keyed_option(p, "--baud", "controller.modbus_baud", "serial baud", metavar="BAUD")
    p.add_argument("--rate-hz", default="20", metavar="HZ", help="controller reads per second (default 20)")
    add_standard_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from shapegen.errors import as_number
    from shapegen.hmi.server import parse_listen, serve_page
    from shapegen.hmi.sources import open_source

    if args.protocol not in ("modbus", "bench"):
        raise UserError(f"--protocol: {args.protocol!r} is not modbus or bench")
    host, port = parse_listen(args.listen)
    address, baud = modbus_map.check_options(args.address, args.baud)
    rate = as_number("--rate-hz", args.rate_hz)
    if not 1 <= rate <= 100:
        raise UserError(f"--rate-hz: must be 1..100 reads per second, got {args.rate_hz}")
    try:
        import websockets  # noqa: F401
    except ImportError:
        raise UserError("hmi: needs the websockets package (pip install 'shapegen[hmi]')") from None
    source = open_source(args.protocol, args.port, address, baud)

    def ready(url: str) -> None:
        if args.json:
            import json
            sys.stdout.write(json.dumps({"url": url, "port": args.port, "protocol": args.protocol}) + "\n")
        else:
            sys.stdout.write(f"HMI {url}\n")
        sys.stdout.flush()
        sys.stderr.write(f"shapegen hmi: {args.protocol} on {args.port}, page at {url} (Ctrl-C stops)\n")

    async def main() -> None:
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)
        await serve_page(source, host, port, rate, ready)

    try:
        asyncio.run(main())
    except (KeyboardInterrupt, asyncio.CancelledError):
        pass
    finally:
        source.close()
    return 0
