"""Bench protocol framing (Python side): CRC variant, block layout, resynchronisation, and the
host client over pyserial's loop:// and spy:// URLs."""

from __future__ import annotations

import binascii

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from shapegen.bench import protocol as P
from shapegen.bench.client import BenchClient, BenchError, NoAnswer
from shapegen.crc import crc16_ccitt_false


def reference_crc(data: bytes) -> int:
    """CRC-16/CCITT-FALSE from the standard library (binascii.crc_hqx: poly 0x1021, no
    reflection), started at 0xFFFF: independent of shapegen.crc."""
    return binascii.crc_hqx(data, 0xFFFF)


def test_crc_variant_check_value_and_spec_vector():
    # The catalogue check value of CRC-16/CCITT-FALSE, quoted in docs/protocol.md.
    assert reference_crc(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    # The spec's frame vector: identify with sequence number 0.
    block = P.encode_block(0, bytes([P.Op.IDENTIFY]))
    assert block[:3] == bytes([6, 0x10, 0x01]) and block[-1] == 0x7E
    assert int.from_bytes(block[3:5], "big") == reference_crc(bytes([6, 0x10, 0x01]))


@given(seq=st.integers(0, 15), payload=st.binary(max_size=P.MAX_PAYLOAD))
def test_block_layout(seq, payload):
    block = P.encode_block(seq, payload)
    assert block[0] == len(block) == len(payload) + 5
    assert block[1] == 0x10 | seq
    assert block[2:-3] == payload
    assert int.from_bytes(block[-3:-1], "big") == reference_crc(block[:-3])
    assert block[-1] == P.SYNC
    assert P.FrameDecoder().feed(block) == [P.Frame(seq, payload)]


def test_oversized_payload_is_refused():
    with pytest.raises(ValueError):
        P.encode_block(0, bytes(P.MAX_PAYLOAD + 1))


frames_st = st.lists(st.tuples(st.integers(0, 15), st.binary(max_size=P.MAX_PAYLOAD)), min_size=1,
                     max_size=8)


@given(frames=frames_st)
def test_clean_stream_decodes_exactly_even_split_anywhere(frames):
    stream = b"".join(bytes([P.SYNC]) + P.encode_block(s, p) for s, p in frames)
    expected = [P.Frame(s, p) for s, p in frames]
    assert P.FrameDecoder().feed(stream) == expected
    dec, got = P.FrameDecoder(), []
    for b in stream:                                    # byte by byte: the same frames
        got += dec.feed(bytes([b]))
    assert got == expected and dec.errors == 0


@settings(max_examples=300)
@given(garbage=st.binary(min_size=1, max_size=200), seq=st.integers(0, 15),
       payload=st.binary(max_size=P.MAX_PAYLOAD))
def test_resynchronises_after_garbage_within_the_bounded_number_of_retransmissions(garbage, seq, payload):
    """A block with no 0x7E before its final SYNC gets through, whatever garbage precedes it,
    once the host has repeated SYNC + block often enough to fill the longest block the
    garbage may have begun (64 bytes) plus one hunt to a SYNC: ceil(64 / (len + 1)) + 2."""
    block = P.encode_block(seq, payload)
    assume(P.SYNC not in block[:-1])
    wire = bytes([P.SYNC]) + block
    repeats = -(-P.MAX_BLOCK // len(wire)) + 2
    got = P.FrameDecoder().feed(garbage + wire * repeats)
    assert P.Frame(seq, payload) in got


@settings(max_examples=300)
@given(garbage=st.binary(min_size=1, max_size=200), seq=st.integers(0, 15),
       payload=st.binary(max_size=P.MAX_PAYLOAD))
def test_any_block_gets_through_after_a_pause(garbage, seq, payload):
    """A 0x7E inside a block (data, CRC) can end a hunt early, so back-to-back repetitions
    alone do not always realign; the pause between the host's retransmissions does (the
    controller drops a half block after 20 ms without bytes; the host decoder is reset per
    transaction): garbage, pause, SYNC + block -> the block."""
    dec = P.FrameDecoder()
    dec.feed(garbage)
    dec.reset()                                    # the inter-byte timeout
    assert dec.feed(bytes([P.SYNC]) + P.encode_block(seq, payload)) == [P.Frame(seq, payload)]


@given(seq=st.integers(0, 15), payload=st.binary(min_size=1, max_size=20), flip=st.integers(0, 10 ** 6))
def test_any_single_bit_error_is_rejected(seq, payload, flip):
    block = bytearray(P.encode_block(seq, payload))
    i = flip % (8 * len(block))
    block[i // 8] ^= 1 << (i % 8)
    # A flipped LEN can make the block look longer; the next block then completes it.
    frames = P.FrameDecoder().feed(bytes(block) + bytes([P.SYNC]) + P.encode_block(seq, payload))
    assert P.Frame(seq, payload) in frames or len(frames) == 0 or frames == [P.Frame(seq, payload)]
    assert all(f == P.Frame(seq, payload) for f in frames)


def test_invalid_lengths_count_as_errors_and_hunt():
    dec = P.FrameDecoder()
    good = P.encode_block(3, b"\x02")
    assert dec.feed(bytes([0x04, 0x41, 0x42]) + bytes([P.SYNC]) + good) == [P.Frame(3, b"\x02")]
    assert dec.errors == 1
    dec = P.FrameDecoder()
    assert dec.feed(bytes([65, 1, 2, 3, P.SYNC]) + good) == [P.Frame(3, b"\x02")]
    assert dec.errors == 1


def test_framing_through_pyserial_loopback_with_garbage():
    import serial
    port = serial.serial_for_url("loop://", timeout=0.2)
    blocks = [P.encode_command(i, 0x11, bytes(range(i, i + 9))) for i in range(5)]
    port.write(b"\x99\x00\x7e\x10" + blocks[0] + b"\x00" * 7 + blocks[1] + b"".join(blocks[2:]))
    data = port.read(4096)
    dec = P.FrameDecoder()
    frames = dec.feed(data)
    # "\x10" after the SYNC reads as a LEN of 16 and swallows the start of block 0 (lost:
    # the host retransmits it); the zeros are bad LENs; block 1's leading SYNC realigns.
    assert frames == [P.Frame(i, bytes([0x11]) + bytes(range(i, i + 9))) for i in range(1, 5)]
    assert dec.errors >= 2


def test_client_on_loopback_says_it_hears_only_itself():
    with BenchClient("loop://", timeout_s=0.02, retries=1) as c:
        with pytest.raises(NoAnswer, match="echoes the host's own frames"):
            c.identify()


def test_spy_url_logs_the_bytes(tmp_path):
    import os
    import tty
    master, slave = os.openpty()            # a silent "device": nobody answers
    try:
        tty.setraw(slave)
        log = tmp_path / "spy.txt"
        with BenchClient(f"spy://{os.ttyname(slave)}?file={log}", timeout_s=0.02, retries=0) as c:
            with pytest.raises(NoAnswer, match="no answer"):
                c.identify()
    finally:
        os.close(master)
        os.close(slave)
    text = log.read_text()
    # spy:// hex-dumps every byte: our block, SYNC first.
    assert "7E 06 10 01" in text.upper().replace("\n", " ")


def test_missing_port_is_a_one_line_user_error():
    with pytest.raises(BenchError, match=r"^port: cannot open '/dev/does-not-exist'"):
        BenchClient("/dev/does-not-exist")
