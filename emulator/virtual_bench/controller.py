"""The virtual bench controller: the GENERATED firmware of a rendered psoc5lp tree (main.c's
start-up and tick ISR, the core, the bench link) compiled for the host and driven through
ctypes, with the UART and EEPROM host stubs as its "hardware".

Nothing of the controller is re-implemented here: :meth:`VirtualController.tick` sets the
input pins and calls the tick ISR main.c installed (``sg_host_tick_isr``); :meth:`poll` is
one pass of main.c's main loop (``sg_app_poll``: the bench link, the Modbus slave and, in a
scheduled tree, the hoist encoder and the schedule); :meth:`reset` re-runs main.c's
``sg_app_init()`` as a power-on would (the EEPROM file survives it). In a scheduled tree the
hoist encoder delivers a frame (:meth:`set_hoist`) before every main-loop pass.

Each instance loads its own copy of the library, so several controllers (or a controller
and its "reset" twin) never share static state.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import tempfile
from pathlib import Path

from shapegen.errors import UserError
from shapegen.fileio import read_user_json
from shapegen.firmware.build.host import build_host_library
from shapegen.firmware.schedule import HOIST_ERROR_BIT, HOIST_MM_MAX as HOIST_MM_MASK

MANIFEST = "shapegen_project.json"
INPUT_ROLES = ("joy_fwd", "joy_rev", "mode", "safety")
OUTPUT_ROLES = ("run", "dir_fwd", "dir_rev")


def check_controller_file(path, option: str, what: str) -> None:
    """A file the virtual controller writes (its EEPROM, a trace) must be a regular file or
    not exist yet: a symbolic link, FIFO, device or directory there is refused, never
    followed or replaced."""
    import stat
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise UserError(f"{option}: cannot use {path} as the {what} ({exc.strerror})", param=option) from None
    if stat.S_ISLNK(st.st_mode):
        raise UserError(f"{option}: {path} is a symbolic link; the {what} is never written "
                        f"through a link", param=option)
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"{option}: {path} is not a regular file; the {what} is written only "
                        f"to a regular file", param=option)


def check_tree(src_dir: Path, option: str = "firmware") -> dict:
    """The manifest of a rendered psoc5lp tree; anything else is a UserError."""
    src_dir = Path(src_dir)
    if not (src_dir / MANIFEST).exists():
        raise UserError(f"{option}: {src_dir} is not a rendered firmware directory "
                        f"(no {MANIFEST})", param=option)
    manifest = read_user_json(src_dir / MANIFEST, option, kind="manifest")
    if manifest.get("target") != "psoc5lp":
        raise UserError(f"{option}: {src_dir} is a {manifest.get('target')!r} tree; the virtual "
                        f"bench controller runs psoc5lp firmware", param=option)
    for name in ("main.c", "bench_link.c", "shaper_core.c"):
        if not (src_dir / name).is_file():
            raise UserError(f"{option}: {src_dir} has no {name}", param=option)
    return manifest


class VirtualController:
    """One host-built controller.

    Parameters
    ----------
    src_dir : path
        A rendered psoc5lp tree (``shapegen render --target psoc5lp``).
    eeprom_path : path or None
        File backing the EEPROM (created on the first write); None keeps it in RAM.
    """

    def __init__(self, src_dir, eeprom_path=None, eeprom_option: str = "eeprom"):
        self.src_dir = Path(src_dir)
        self.manifest = check_tree(self.src_dir)
        if eeprom_path is not None:
            check_controller_file(Path(eeprom_path), eeprom_option, "EEPROM file")
        lib_path = build_host_library(self.src_dir, extra_sources=[self.src_dir / "main.c"])
        # A private copy: dlopen() would hand every instance the same static state.
        self._tmpdir = tempfile.mkdtemp(prefix="sg-vbench-")
        private = Path(self._tmpdir) / lib_path.name
        shutil.copyfile(lib_path, private)
        self.lib = lib = ctypes.CDLL(str(private))
        self.tick_us = int(self.manifest["tick_us"])
        pins = list(self.manifest.get("psoc5lp", {}).get("pins", {}).keys()) or \
            [*INPUT_ROLES, *OUTPUT_ROLES]
        self._pin_index = {role: i for i, role in enumerate(pins)}
        self._pins = (ctypes.c_uint8 * len(pins)).in_dll(lib, "sg_host_pins")
        self._isr_slot = ctypes.c_void_p.in_dll(lib, "sg_host_tick_isr")
        self._core = ctypes.byref(ctypes.c_uint8.in_dll(lib, "g_core"))
        lib.bench_link_poll.argtypes = [ctypes.c_void_p]
        lib.bench_link_poll.restype = None
        lib.host_uart_rx_push.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
        lib.host_uart_rx_push.restype = ctypes.c_size_t
        lib.host_uart_tx_pop.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        lib.host_uart_tx_pop.restype = ctypes.c_size_t
        lib.host_uart_rx_pending.restype = ctypes.c_size_t
        lib.host_uart_tx_pending.restype = ctypes.c_size_t
        lib.host_eeprom_set_path.argtypes = [ctypes.c_char_p]
        lib.host_eeprom_set_path.restype = ctypes.c_int
        lib.host_eeprom_fail_after.argtypes = [ctypes.c_int32]
        lib.host_uart_rx_drop.argtypes = [ctypes.c_size_t]
        lib.host_uart_rx_dropped.restype = ctypes.c_uint32
        lib.host_eeprom_poke.argtypes = [ctypes.c_uint16, ctypes.c_uint8]
        lib.bench_link_frame_errors.restype = ctypes.c_uint16
        lib.bench_link_flags.restype = ctypes.c_uint8
        self._txbuf = ctypes.create_string_buffer(4096)
        self._modbus_poll = getattr(lib, "modbus_slave_poll", None)   # trees rendered before it: none
        if self._modbus_poll is not None:
            self._modbus_poll.argtypes = [ctypes.c_void_p]
            self._modbus_poll.restype = None
        self._app_poll = getattr(lib, "sg_app_poll", None)      # main.c's main-loop pass (1.2 trees)
        if self._app_poll is not None:
            self._app_poll.argtypes = []
            self._app_poll.restype = None
        self.scheduled = "schedule" in self.manifest and hasattr(lib, "sg_host_hoist_frame")
        self.hoist = None            # (mm, valid): the encoder's frame, or None: no frames
        self.eeprom_path = None if eeprom_path is None else Path(eeprom_path)
        if self.eeprom_path is not None:
            # The C stub opens it with O_NOFOLLOW and checks it is a regular file at every
            # write as well: this check gives the clear message, that one closes the race.
            if lib.host_eeprom_set_path(os.fsencode(self.eeprom_path)) != 0:
                self.close()
                raise UserError(f"{eeprom_option}: {self.eeprom_path} is not a regular file "
                                f"(or its path is too long); the virtual EEPROM is written only "
                                f"to a regular file")
        self.inputs = {"joy_fwd": 0, "joy_rev": 0, "mode": 1, "safety": 1}
        self.ticks = 0
        self.reset()

    # -- life cycle ---------------------------------------------------------------------

    def reset(self) -> None:
        """Power-on: clear the UART, run main.c's sg_app_init() (core + bench link start-up,
        the stored table loaded from the EEPROM file)."""
        self.lib.host_uart_reset()
        self.lib.sg_app_init()
        isr = self._isr_slot.value
        if not isr:
            raise UserError(f"firmware: {self.src_dir}: main.c did not start the tick interrupt "
                            f"(the compiled-in table fails its shape or CRC check)", param="firmware")
        self._isr = ctypes.CFUNCTYPE(None)(isr)
        self.ticks = 0
        for role, value in self.inputs.items():
            self._pins[self._pin_index[role]] = value

    def close(self) -> None:
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    # -- what the hardware does -----------------------------------------------------------

    def set_inputs(self, **levels: int) -> None:
        """Physical inputs: joy_fwd, joy_rev, mode (1 = shaped), safety (1 = relay closed)."""
        for role, value in levels.items():
            if role not in INPUT_ROLES:
                raise ValueError(f"unknown input {role!r}")
            self.inputs[role] = 1 if value else 0
            self._pins[self._pin_index[role]] = self.inputs[role]

    def tick(self, n: int = 1, poll: bool = True) -> None:
        """``n`` timer interrupts, each followed by one main-loop pass (``poll``)."""
        for _ in range(n):
            self._isr()
            self.ticks += 1
            if poll:
                self.poll()

    def poll(self) -> None:
        """One pass of main.c's main loop (preceded by the hoist encoder's frame)."""
        if self.hoist is not None:
            mm, valid = self.hoist
            ctypes.c_uint32.in_dll(self.lib, "sg_host_hoist_frame").value = \
                (mm & HOIST_MM_MASK) | (0 if valid else HOIST_ERROR_BIT)
            ctypes.c_uint8.in_dll(self.lib, "sg_host_hoist_pending").value = 1
        if self._app_poll is not None:
            self._app_poll()
            return
        self.lib.bench_link_poll(self._core)
        if self._modbus_poll is not None:
            self._modbus_poll(self._core)

    def set_hoist(self, mm: int | None, valid: bool = True) -> None:
        """The hoist encoder of a scheduled tree: from now on a frame of ``mm`` millimetres
        (with the error flag unless ``valid``) before every main-loop pass, i.e. a fresh
        reading every tick; None: the encoder stops delivering (the reading goes stale)."""
        if not self.scheduled:
            raise UserError(f"hoisting_length_m: {self.src_dir} has no hoist-length schedule (no hoist encoder)", param="hoisting_length_m")
        if mm is not None and not 0 <= int(mm) <= HOIST_MM_MASK:
            raise UserError(f"hoisting_length_m: {mm} mm is beyond the hoist encoder's 24-bit range", param="hoisting_length_m")
        self.hoist = None if mm is None else (int(mm), bool(valid))

    def outputs(self) -> dict:
        return {role: int(self._pins[self._pin_index[role]]) for role in OUTPUT_ROLES}

    def output_bits(self) -> int:
        o = self.outputs()
        return o["run"] | (o["dir_fwd"] << 1) | (o["dir_rev"] << 2)

    # -- the wire -----------------------------------------------------------------------

    def receive(self, data: bytes) -> int:
        """Bytes arriving on the controller's RX line (into the UART's RX buffer)."""
        return int(self.lib.host_uart_rx_push(bytes(data), len(data))) if data else 0

    def drop_rx(self, n: int) -> None:
        """``n`` bytes lost before they reached the UART (the wire's FIFO overflowed): the
        UART reports an overrun, which the firmware counts (status ``rx_overflows``)."""
        if n > 0:
            self.lib.host_uart_rx_drop(int(n))

    def rx_dropped(self) -> int:
        """Bytes lost so far: to a full UART ring and before it (:meth:`drop_rx`)."""
        return int(self.lib.host_uart_rx_dropped())

    def rx_room(self) -> int:
        return 127 - int(self.lib.host_uart_rx_pending())

    def transmit(self, max_bytes: int = 4096) -> bytes:
        """Bytes the controller has put on its TX line since the last call."""
        n = self.lib.host_uart_tx_pop(self._txbuf, min(max_bytes, len(self._txbuf)))
        return self._txbuf.raw[:n]

    # -- the Modbus slave's wire (its own UART; docs/modbus.md) ---------------------------

    @property
    def has_modbus(self) -> bool:
        return hasattr(self.lib, "modbus_slave_poll")

    def modbus_receive(self, data: bytes) -> int:
        lib = self.lib
        lib.host_mb_uart_rx_push.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
        lib.host_mb_uart_rx_push.restype = ctypes.c_size_t
        return int(lib.host_mb_uart_rx_push(bytes(data), len(data))) if data else 0

    def modbus_rx_room(self) -> int:
        self.lib.host_mb_uart_rx_pending.restype = ctypes.c_size_t
        return 127 - int(self.lib.host_mb_uart_rx_pending())

    def modbus_transmit(self, max_bytes: int = 4096) -> bytes:
        self.lib.host_mb_uart_tx_pop.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        self.lib.host_mb_uart_tx_pop.restype = ctypes.c_size_t
        n = self.lib.host_mb_uart_tx_pop(self._txbuf, min(max_bytes, len(self._txbuf)))
        return self._txbuf.raw[:n]

    def modbus_add_lost_ticks(self, n: int) -> None:
        self.lib.modbus_slave_add_lost_ticks.argtypes = [ctypes.c_uint16]
        self.lib.modbus_slave_add_lost_ticks(min(int(n), 0xFFFF))

    def core(self):
        """The core's state as the ctypes mirror (read-only use: ground truth for tests)."""
        from shapegen.firmware.build.host import SgCore
        return SgCore.from_address(ctypes.addressof(ctypes.c_uint8.in_dll(self.lib, "g_core")))

    def frame_errors(self) -> int:
        return int(self.lib.bench_link_frame_errors())

    def flags(self) -> int:
        return int(self.lib.bench_link_flags())

    # -- EEPROM fault injection (tests) ---------------------------------------------------

    def eeprom_fail_after(self, rows: int) -> None:
        self.lib.host_eeprom_fail_after(int(rows))

    def eeprom_poke(self, address: int, value: int) -> None:
        self.lib.host_eeprom_poke(address, value)

    def eeprom_kill_after(self, rows: int, torn_bytes: int = 0) -> None:
        """At the row write after ``rows`` more rows the process ends (exit status 75)
        after ``torn_bytes`` of that row landed: a power cut. For a child process only."""
        self.lib.host_eeprom_kill_after(int(rows), int(torn_bytes))
