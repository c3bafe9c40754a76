"""COBS, CRC and the streaming decoder: properties and fuzzing."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hw_bridge.framing import (
    MAX_ENCODED,
    MAX_PAYLOAD,
    CobsError,
    FrameDecoder,
    cobs_decode,
    cobs_encode,
    crc16,
    encode_frame,
)

payloads = st.binary(max_size=MAX_PAYLOAD)


@given(st.binary(max_size=2000))
def test_cobs_round_trip_and_no_zero(data: bytes) -> None:
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(encoded) == data


def test_cobs_rejects_impossible_input() -> None:
    with pytest.raises(CobsError):
        cobs_decode(b"\x05\x01\x02")  # block runs past the end
    with pytest.raises(CobsError):
        cobs_decode(b"\x00\x01")


def test_crc_check_value_and_worked_example() -> None:
    assert crc16(b"123456789") == 0x29B1  # CRC-16/CCITT-FALSE check value
    wire = encode_frame(0x02, 0x2A, 0, 0)
    assert wire == bytes.fromhex("00 04 01 02 2A 01 01 03 50 D6 00")  # docs/protocol.md §11


@settings(max_examples=300)
@given(payloads, st.data())
def test_crc_detects_one_to_three_bit_flips(payload: bytes, data: st.DataObject) -> None:
    body = bytes(6) + payload
    crc = crc16(body)
    n_bits = len(body) * 8
    flips = data.draw(st.sets(st.integers(0, n_bits - 1), min_size=1, max_size=3))
    corrupt = bytearray(body)
    for bit in flips:
        corrupt[bit // 8] ^= 1 << (bit % 8)
    assert crc16(bytes(corrupt)) != crc


@given(
    st.lists(st.tuples(st.integers(0, 255), st.integers(0, 255), payloads), max_size=8),
    st.lists(st.integers(1, 50), min_size=1, max_size=20),
)
def test_decoder_queues_every_frame_of_any_chunking(
    frames: list[tuple[int, int, bytes]], cuts: list[int]
) -> None:
    stream = b"".join(encode_frame(t, s, 0, 0, p) for t, s, p in frames)
    decoder = FrameDecoder()
    got = []
    i = 0
    for k in range(len(stream)):  # chunk sizes cycle through `cuts`
        step = cuts[k % len(cuts)]
        got += decoder.feed(stream[i : i + step])
        i += step
        if i >= len(stream):
            break
    assert [(f.type, f.seq, f.payload) for f in got] == frames
    assert decoder.counters.crc_errors == decoder.counters.cobs_errors == 0


@given(st.binary(max_size=3000), payloads)
def test_noise_between_frames_is_isolated(noise: bytes, payload: bytes) -> None:
    """The leading delimiter: junk before a frame never destroys it."""
    decoder = FrameDecoder()
    got = decoder.feed(noise + encode_frame(0x81, 5, 9, 0, payload))
    assert got and got[-1].payload == payload and got[-1].ack == 9


def test_random_bytes_give_no_false_frames_and_bounded_memory() -> None:
    rng = random.Random(1)
    decoder = FrameDecoder()
    for _ in range(16):
        assert decoder.feed(rng.randbytes(65536)) == []
        assert len(decoder._buf) <= MAX_ENCODED
    c = decoder.counters
    assert c.frames == 0 and c.bytes == 16 * 65536
    assert c.crc_errors + c.cobs_errors + c.short + c.bad_length > 1000


def test_overlong_run_is_dropped_then_decoder_resyncs() -> None:
    decoder = FrameDecoder()
    assert decoder.feed(b"\x01" * (10 * MAX_ENCODED)) == []
    assert len(decoder._buf) == 0 and decoder.counters.overlong == 1
    got = decoder.feed(b"\x01" * 100 + encode_frame(0x82, 1, 2, 0, b"x"))
    assert [f.payload for f in got] == [b"x"]


def test_lying_length_field_is_rejected() -> None:
    from hw_bridge.emulator.board import _bogus_length

    decoder = FrameDecoder()
    assert decoder.feed(_bogus_length(encode_frame(0x82, 1, 2, 0, b"abc"))) == []
    assert decoder.counters.bad_length == 1
