"""Run a generated STL listing against operator input events: the API of the emulator.

``run_listing(listing_text, input_events, t_end_s, scan_ms=(min, max), seed=0, io_map=None)``
returns the physical output edges ``[(time_s, output_name, level)]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from shapegen.errors import UserError

from emulator.s7200.cpu import CPU
from emulator.s7200.parser import parse

#: Signal names of the I/O map (those of sg_inputs_t / sg_outputs_t) and their aliases.
INPUT_NAMES = ("joy_fwd", "joy_rev", "shaped", "safety_ok")
OUTPUT_NAMES = ("run", "dir_fwd", "dir_rev")
ALIASES = {"fwd": "joy_fwd", "rev": "joy_rev", "mode": "shaped", "safety": "safety_ok",
           "forward": "joy_fwd", "reverse": "joy_rev"}
DEFAULT_IO = {"joy_fwd": "I0.0", "joy_rev": "I0.1", "shaped": "I0.2", "safety_ok": "I0.3",
              "run": "Q0.0", "dir_fwd": "Q0.1", "dir_rev": "Q0.2"}
#: Input levels at power-up unless an event at t = 0 says otherwise: safety relay closed,
#: shaped mode, joystick neutral.
DEFAULT_INITIAL = {"joy_fwd": 0, "joy_rev": 0, "shaped": 1, "safety_ok": 1}


@dataclass
class RunResult:
    edges: list                        # [(time_s, output_name, level)] physical outputs
    scans: int
    interrupts: int
    interrupts_lost: int
    t_end_s: float
    io_map: dict
    memory: dict = field(default_factory=dict, repr=False)   # final V memory etc.

    def output_edges(self, name: str) -> list:
        return [(t, lvl) for t, n, lvl in self.edges if n == name]


def _bit(addr: str, want: str, param: str):
    a = addr.strip().upper()
    if len(a) < 4 or a[0] != want or "." not in a:
        raise UserError(f"{param}: {addr!r} must be a {want} bit such as {want}0.0", param=param)
    byte, bit = a[1:].split(".")
    if not (byte.isdigit() and bit.isdigit() and int(byte) < 16 and int(bit) < 8):
        raise UserError(f"{param}: {addr!r} is not a valid {want} bit", param=param)
    return int(byte), 1 << int(bit)


def _canon(name: str) -> str:
    n = str(name).strip().lower()
    return ALIASES.get(n, n)


def run_listing(listing_text: str, input_events, t_end_s: float, scan_ms=(1.0, 1.0), seed: int = 0,
                io_map: dict | None = None, instruction_us: float = 0.0,
                initial_inputs: dict | None = None, engine: str = "compiled") -> RunResult:
    """Execute ``listing_text`` on the S7-200 model from power-up until ``t_end_s``.

    Parameters
    ----------
    listing_text : str
        A Micro/WIN STL listing (e.g. ``shaper_interrupt.awl``).
    input_events : iterable of (time_s, input_name, level)
        Changes of the physical inputs: ``joy_fwd``, ``joy_rev``, ``shaped`` (alias ``mode``),
        ``safety_ok`` (alias ``safety``). Events at the same time apply in the given order.
    t_end_s : float
        End of the emulation.
    scan_ms : (min, max)
        Scan time distribution: each scan draws uniformly from [min, max] ms (seeded); the
        scan lasts at least its program execution time.
    seed : int
        Seed of the scan-time draws.
    io_map : dict, optional
        Signal name → address; default: the listing's symbol table comment block, else
        I0.0–I0.3 / Q0.0–Q0.2.
    instruction_us : float
        Execution time per instruction (0 = ideal CPU). With a nonzero cost interrupts
        preempt OB1 at instruction boundaries and outputs move by the code's run time.
    initial_inputs : dict, optional
        Input levels at power-up (default: safety closed, shaped mode, joystick neutral).
    engine : "compiled" or "reference"
        ``compiled`` runs each block as one generated function with the hot instructions
        inlined; ``reference`` calls the instruction callables one by one (slower; the two
        are tested to agree).

    Returns
    -------
    RunResult
        ``edges`` — [(time_s, output_name, level)] of the physical outputs, in time order.
    """
    try:
        smin, smax = (float(scan_ms[0]), float(scan_ms[1]))
    except (TypeError, ValueError, IndexError):
        raise UserError(f"scan_ms: expected MIN:MAX in ms, got {scan_ms!r}", param="scan_ms") from None
    if not (math.isfinite(smin) and math.isfinite(smax)) or smin <= 0:
        raise UserError(f"scan_ms: MIN must be a positive number of ms, got {smin:g}", param="scan_ms")
    if smin > smax:
        raise UserError(f"scan_ms: MIN {smin:g} > MAX {smax:g}", param="scan_ms")
    if not math.isfinite(float(instruction_us)) or instruction_us < 0:
        raise UserError(f"instruction_us: must be >= 0, got {instruction_us}")
    if engine not in ("compiled", "reference"):
        raise UserError(f"engine: {engine!r} is not 'compiled' or 'reference'")
    if not math.isfinite(float(t_end_s)) or t_end_s <= 0:
        raise UserError(f"t_end_s: must be positive, got {t_end_s}")
    listing = parse(listing_text)
    io = dict(DEFAULT_IO)
    io.update({_canon(k): v for k, v in listing.symbols.items() if _canon(k) in DEFAULT_IO})
    io.update({_canon(k): v for k, v in (io_map or {}).items()})
    unknown = set(io) - set(DEFAULT_IO)
    if unknown:
        raise UserError(f"io_map: unknown signal(s) {sorted(unknown)}")
    in_bits = {n: _bit(io[n], "I", f"io_map[{n}]") for n in INPUT_NAMES}
    out_bits = {n: _bit(io[n], "Q", f"io_map[{n}]") for n in OUTPUT_NAMES}

    levels = dict(DEFAULT_INITIAL)
    levels.update({_canon(k): int(bool(v)) for k, v in (initial_inputs or {}).items()})
    events = []
    for n, lvl in levels.items():
        if n not in in_bits:
            raise UserError(f"initial_inputs: unknown input {n!r}")
        events.append((0, -1, in_bits[n], lvl))
    for seq, ev in enumerate(input_events):
        try:
            t_s, name, level = ev
            t_s = float(t_s)
        except (TypeError, ValueError):
            raise UserError(f"input_events: expected (time_s, name, level), got {ev!r}") from None
        n = _canon(name)
        if n not in in_bits:
            raise UserError(f"input_events: unknown input {name!r} (known: {', '.join(INPUT_NAMES)})")
        if not math.isfinite(t_s) or t_s < 0:
            raise UserError(f"input_events: time {t_s} must be >= 0")
        events.append((int(round(t_s * 1e9)), seq, in_bits[n], int(bool(level))))
    events.sort(key=lambda e: (e[0], e[1]))
    cpu_events = [(t, b, m, lvl) for t, _, (b, m), lvl in events]

    cpu = CPU(listing, instruction_ns=int(round(instruction_us * 1000)), input_events=cpu_events,
              watch_outputs=out_bits.values(), engine=engine)
    t_end_ns = int(round(t_end_s * 1e9))
    rng = np.random.default_rng(seed)
    lo_ns, hi_ns = smin * 1e6, smax * 1e6
    while cpu.t < t_end_ns:
        draws = np.rint(rng.uniform(lo_ns, hi_ns, 4096) if hi_ns > lo_ns else
                        np.full(4096, lo_ns)).astype(np.int64).tolist()
        for d in draws:
            cpu.scan(d)
            if cpu.t >= t_end_ns:
                break
    names = {bm: n for n, bm in out_bits.items()}
    edges = [(t / 1e9, names[(b, m)], lvl) for t, b, m, lvl in cpu.edges if t <= t_end_ns]
    return RunResult(edges=edges, scans=cpu.scans, interrupts=cpu.interrupts_run,
                     interrupts_lost=cpu.interrupts_lost, t_end_s=float(t_end_s), io_map=io,
                     memory={"V": bytes(cpu.mem["V"]), "M": bytes(cpu.mem["M"]),
                             "AC": list(cpu.ac)})
