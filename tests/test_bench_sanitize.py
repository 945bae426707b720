"""The generated firmware (main.c's start-up and tick ISR, core, bench link, host stubs) built
as an executable with AddressSanitizer and UndefinedBehaviorSanitizer, fed hypothesis byte
streams: any out-of-bounds access, overflow of a signed value or misaligned load aborts the
process, so "never crashes" here means "never touches memory it does not own"."""

from __future__ import annotations

import shutil
import struct
import subprocess

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench_support import build_uart_controller, reference_ticks, render, uart_records
from shapegen.bench import protocol as P
from shapegen.crc import table_crc

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def fuzz_exe(tmp_path_factory, reference_dir):
    if shutil.which("gcc") is None:
        pytest.skip("gcc not installed")
    d = tmp_path_factory.mktemp("asan")
    fw = render(reference_dir / "table_4_convolved_command.csv", d / "fw")
    exe = build_uart_controller(fw, d, sanitize=True)
    if exe is None:
        pytest.skip("sanitizer runtime not available")
    return exe, reference_ticks(reference_dir / "table_4_convolved_command.csv")


chunk = st.one_of(
    st.binary(min_size=1, max_size=300),                                      # garbage
    st.builds(lambda s, op, a: P.encode_command(s, op, a), st.integers(0, 15),
              st.sampled_from([op for op in P.Op if op != P.Op.COMMIT] + [0, 0x7E, 0xFF]),
              st.binary(max_size=P.MAX_PAYLOAD - 1)),                         # valid, any args
    st.builds(lambda s, i, n: P.encode_command(s, P.Op.TRACE_READ, struct.pack("<H", i)) +
              P.encode_command(s, P.Op.TABLE_READ, struct.pack("<H", n)),
              st.integers(0, 15), st.integers(0, 65535), st.integers(0, 65535)),  # reads anywhere
    st.builds(lambda s, i, k: P.encode_command(s, P.Op.UPLOAD_CHUNK, struct.pack("<H", i) + bytes(4 * k)),
              st.integers(0, 15), st.integers(0, 65535), st.integers(0, 14)),   # chunks anywhere
    st.builds(lambda n: bytes([P.SYNC, n]) + bytes(n), st.integers(0, 255)),  # any LEN
)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(items=st.lists(st.tuples(chunk, st.integers(0, 30)), min_size=1, max_size=40))
def test_sanitized_parser_survives_hostile_streams_and_keeps_the_table(fuzz_exe, items):
    exe, ticks = fuzz_exe
    # start a session and arm, so that presses and trace reads do real work too
    prologue = [(P.encode_command(0, P.Op.IDENTIFY), 2), (P.encode_command(1, P.Op.ARM, b"\x01"), 2),
                (P.encode_command(2, P.Op.PRESS, b"\x00"), 200)]
    proc = subprocess.run([str(exe)], input=uart_records(prologue + items), capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")[-2000:]
    count, crc, computed, _, _ = map(int, proc.stdout.split())
    assert (count, crc, computed) == (len(ticks), table_crc(ticks), table_crc(ticks))
