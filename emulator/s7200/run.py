"""Run a generated STL listing against operator input events: the API of the emulator.

``run_listing(listing_text, input_events, t_end_s, scan_ms=(min, max), seed=0, io_map=None)``
returns the physical output edges ``[(time_s, output_name, level)]``.
"""

from __future__ import annotations

import math
import os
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
    engine: str = "compiled"           # what ran the listing: native, compiled or reference
    engine_note: str = ""              # why the native engine did not, when it was asked for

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


def _analog_word(word: str):
    """("AI" | "V", byte offset) of an analog input word AIWn or a V word VWn."""
    from emulator.s7200.memory import AI_BYTES, AREA_SIZES
    w = str(word).strip().upper()
    for prefix, area, size in (("AIW", "AI", AI_BYTES), ("VW", "V", AREA_SIZES["V"])):
        if w.startswith(prefix) and w[len(prefix):].isdigit():
            off = int(w[len(prefix):])
            if off + 2 <= size and (area == "V" or off % 2 == 0):
                return area, off
    raise UserError(f"analog_events: {word!r} is not an analog input word (AIW0..AIW62) or a V word")


def _canon(name: str) -> str:
    n = str(name).strip().lower()
    return ALIASES.get(n, n)


def run_listing(listing_text: str, input_events, t_end_s: float, scan_ms=(1.0, 1.0), seed: int = 0,
                io_map: dict | None = None, instruction_us: float = 0.0,
                initial_inputs: dict | None = None, engine: str = "compiled",
                analog_events=()) -> RunResult:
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
    analog_events : iterable of (time_s, word, value)
        Values of analog input words (``AIW0`` .. ``AIW62``, what the module converts) or of V
        words written from outside the program (``VW2600``: a drive link), INT -32768..32767,
        from ``time_s`` on. Events at the same time apply in the given order.
    engine : "compiled", "reference", "native" or "auto"
        ``compiled`` runs each block as one generated function with the hot instructions
        inlined; ``reference`` calls the instruction callables one by one (slower; the two
        are tested to agree). ``native`` translates the listing to C and runs it compiled
        (:mod:`.native`, tested to agree scan by scan); ``auto`` is ``native`` where the
        translator and a host compiler can, else ``compiled``, saying why once per listing
        on the progress channel. ``$SHAPEGEN_S7_ENGINE`` overrides ``auto``.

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
    engine = resolve_engine(engine)
    if not math.isfinite(float(t_end_s)) or t_end_s <= 0:
        raise UserError(f"t_end_s: must be positive, got {t_end_s}")
    native_prog, note = None, ""
    analog_events = list(analog_events)
    if engine in ("native", "auto"):
        from emulator.s7200 import native
        native_prog, note, listing = native.program(listing_text)
        if native_prog is None:
            if engine == "native":
                raise UserError(f"engine native: {note}")
            _state_fallback(listing_text, note)
            engine = "compiled"
        else:
            engine = "native"
    else:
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
    n_digital = len(events)
    for seq, ev in enumerate(analog_events):
        try:
            t_s, word, value = ev
            t_s, value = float(t_s), int(value)
        except (TypeError, ValueError):
            raise UserError(f"analog_events: expected (time_s, word, value), got {ev!r}") from None
        if not math.isfinite(t_s) or t_s < 0:
            raise UserError(f"analog_events: time {t_s} must be >= 0")
        if not -32768 <= value <= 32767:
            raise UserError(f"analog_events: {word} = {value} is not an INT (-32768..32767)")
        events.append((int(round(t_s * 1e9)), n_digital + seq, _analog_word(word), value))
    events.sort(key=lambda e: (e[0], e[1]))
    cpu_events = [(t, loc, 0, v) if isinstance(loc[0], str) else (t, loc[0], loc[1], v)
                  for t, _, loc, v in events]

    instruction_ns = int(round(instruction_us * 1000))
    t_end_ns = int(round(t_end_s * 1e9))
    names = {bm: n for n, bm in out_bits.items()}
    if native_prog is not None:
        from emulator.s7200.native import NativeRuntimeError
        ncpu = native_prog.start(instruction_ns, cpu_events, out_bits.values())
        try:
            for draws in scan_draws(seed, smin, smax):
                ncpu.run(draws, t_end_ns)
                if ncpu.t >= t_end_ns:
                    break
        except NativeRuntimeError:
            # the interpreter reports the error (a pointer outside memory, CALL nesting) itself
            return run_listing(listing_text, input_events, t_end_s, scan_ms, seed, io_map,
                               instruction_us, initial_inputs, engine="compiled",
                               analog_events=analog_events)
        scans, ints, lost = ncpu.counts()
        mem = ncpu.memory()
        edges = [(t / 1e9, names[(b, m)], lvl) for t, b, m, lvl in ncpu.edges() if t <= t_end_ns]
        return RunResult(edges=edges, scans=scans, interrupts=ints, interrupts_lost=lost,
                         t_end_s=float(t_end_s), io_map=io,
                         memory={"V": mem["V"], "M": mem["M"], "AC": ncpu.ac}, engine="native")
    cpu = CPU(listing, instruction_ns=instruction_ns, input_events=cpu_events,
              watch_outputs=out_bits.values(), engine=engine)
    for draws in scan_draws(seed, smin, smax):
        for d in draws.tolist():
            cpu.scan(d)
            if cpu.t >= t_end_ns:
                break
        if cpu.t >= t_end_ns:
            break
    edges = [(t / 1e9, names[(b, m)], lvl) for t, b, m, lvl in cpu.edges if t <= t_end_ns]
    return RunResult(edges=edges, scans=cpu.scans, interrupts=cpu.interrupts_run,
                     interrupts_lost=cpu.interrupts_lost, t_end_s=float(t_end_s), io_map=io,
                     memory={"V": bytes(cpu.mem["V"]), "M": bytes(cpu.mem["M"]),
                             "AC": list(cpu.ac)}, engine=engine, engine_note=note)


ENGINES = ("compiled", "reference", "native", "auto")
ENV_ENGINE = "SHAPEGEN_S7_ENGINE"


def resolve_engine(engine: str) -> str:
    """``engine`` checked; ``auto`` becomes ``$SHAPEGEN_S7_ENGINE`` when that is set."""
    if engine not in ENGINES:
        raise UserError(f"engine: {engine!r} is not one of {', '.join(ENGINES)}")
    if engine == "auto":
        env = os.environ.get(ENV_ENGINE, "").strip()
        if env:
            if env not in ENGINES:
                raise UserError(f"{ENV_ENGINE}: {env!r} is not one of {', '.join(ENGINES)}")
            return env
    return engine


def scan_draws(seed: int, smin_ms: float, smax_ms: float):
    """The scan-time draws (int64 ns) in batches of 4096: one seeded sequence for every engine."""
    rng = np.random.default_rng(seed)
    lo_ns, hi_ns = smin_ms * 1e6, smax_ms * 1e6
    while True:
        yield np.rint(rng.uniform(lo_ns, hi_ns, 4096) if hi_ns > lo_ns else
                      np.full(4096, lo_ns)).astype(np.int64)


def prepare(listing_text: str, engine: str = "auto") -> str:
    """Translate and build the native engine for ``listing_text`` now (in this process: pool
    workers then load it from the build cache); returns the engine runs will use. A fallback
    to the interpreter is stated here, where the progress channel reaches the user."""
    engine = resolve_engine(engine)
    if engine not in ("native", "auto"):
        return engine
    from emulator.s7200 import native
    prog, note, _ = native.program(listing_text)
    if prog is not None:
        return "native"
    if engine == "native":
        raise UserError(f"engine native: {note}")
    _state_fallback(listing_text, note)
    return "compiled"


_STATED: set = set()


def _state_fallback(listing_text: str, note: str) -> None:
    """Say once per listing and process that the interpreter runs it, and why."""
    key = hash(listing_text)
    if key in _STATED:
        return
    _STATED.add(key)
    from shapegen.progress import note as progress_note
    progress_note(f"s7-200: the interpreter runs this listing ({note})")
