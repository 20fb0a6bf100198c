"""Protocol v1: framing, CRC, the documented byte examples, and a property test of the stream
decoder over valid frames mixed with garbage."""

from __future__ import annotations

import dataclasses
import struct

import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.params import Params
from hardware import protocol as P
from hardware.protocol import Frame, MsgType, ProtocolError, StreamDecoder
from tests.common import crc16_bitwise


def test_crc_is_ccitt_false():
    assert P.crc16(b"123456789") == 0x29B1 == crc16_bitwise(b"123456789")


#: The byte-level examples of hardware/PROTOCOL.md.
EXAMPLES = {
    "06 01 01 07 7a b8 00": P.state_request(7),
    "06 01 81 07 d2 04 01 07 f8 f8 ff ff 20 4e 01 02 01 03 3a e3 00": P.state_reply(
        7, 1234, -1800, 20000, 0x01, 0x00
    ),
    "08 01 02 08 9c ff e2 bc 00": P.motor_command(8, -100),
    "05 01 82 08 03 05 9c ff 48 cc 00": P.ack(8, 0x03, 0x00, -100),
    "06 01 03 01 de be 00": P.arm(1),
    "06 01 04 02 2a 17 00": P.disarm(2),
    "06 01 82 09 04 01 01 03 72 43 00": P.ack(9, 0x04, 0x01, 0),
    "09 01 06 0a 01 85 b7 ff ea 00": P.loop_select(10, 1, 0xB785),
    "05 01 82 0a 13 01 01 03 1a d0 00": P.ack(10, 0x13, 0x00, 0),
}


def test_the_documented_law_identity_is_the_crc_of_the_documented_image():
    """PROTOCOL.md, "The MCU's loop": the identity is CRC-16/CCITT-FALSE of the flat tables as
    little-endian int32, the dither bytes, then hold and rest as little-endian uint16; the
    default parameters' is 0xb785. Built here from the law's fields, with the test's own CRC."""
    from controller.mcu_law import deployment
    from controller.params import Params

    dep = deployment(Params())
    law = dep.law
    flat = [law.window, law.turn, law.kx, law.kv, law.kt, law.kw, law.shift, law.switch]
    flat += [int(law.feedforward), law.cap, law.x_limit, law.brake_zone, law.stop_a]
    flat += [law.stop_b, law.stop_shift, law.kb, law.brake_shift, len(law.dither)]
    image = b"".join(v.to_bytes(4, "little", signed=True) for v in flat) + bytes(law.dither)
    image += dep.hold.to_bytes(2, "little") + dep.rest.to_bytes(2, "little")
    assert crc16_bitwise(image) == dep.ident() == 0xB785
    assert (dep.hold, dep.rest) == (4800, 3200)


def cobs_encode_reference(data: bytes) -> bytes:
    """COBS written out from its definition (frames here are < 254 bytes)."""
    out, block = bytearray(), bytearray()
    for byte in data:
        if byte == 0:
            out += bytes((len(block) + 1,)) + block
            block.clear()
        else:
            block.append(byte)
    return bytes(out + bytes((len(block) + 1,)) + block)


@pytest.mark.parametrize("text", list(EXAMPLES))
def test_documented_examples(text):
    assert EXAMPLES[text].hex(" ") == text
    frame = P.decode_frame(bytes.fromhex(text)[:-1])
    body = bytes((1, frame.type, frame.seq)) + frame.payload
    reference = cobs_encode_reference(body + crc16_bitwise(body).to_bytes(2, "little")) + b"\0"
    assert reference.hex(" ") == text


def test_round_trip_of_every_message():
    d = StreamDecoder()
    frames = d.feed(P.state_reply(200, -5, 2**31 - 1, 2**32 + 5, 3, 4) + P.motor_command(1, 255))
    assert frames[0].fields() == (-5, 2**31 - 1, 5, 3, 4)  # MCU time wraps at 2^32
    assert frames[1] == Frame(MsgType.MOTOR_COMMAND, 1, (255).to_bytes(2, "little"))


@pytest.mark.parametrize(
    "raw, words",
    [
        (b"\x01", "shorter"),
        (bytes(40), "exceeds"),
        (b"\x03\x01\x00", "COBS"),
    ],
)
def test_bad_frames_raise_protocol_error(raw, words):
    with pytest.raises(ProtocolError, match=words):
        P.decode_frame(raw)


def test_bad_crc_version_type_and_length():
    good = P.state_request(3)[:-1]
    raw = bytearray(cobs.decode(good))
    for i, expect in [(0, "CRC"), (1, "CRC")]:
        bad = bytearray(raw)
        bad[i] ^= 0x10
        with pytest.raises(ProtocolError, match=expect):
            P.decode_frame(cobs.encode(bytes(bad)))

    def framed(body: bytes) -> bytes:
        return cobs.encode(body + P.crc16(body).to_bytes(2, "little"))

    with pytest.raises(ProtocolError, match="version 2"):
        P.decode_frame(framed(b"\x02\x01\x00"))
    with pytest.raises(ProtocolError, match="unknown message type"):
        P.decode_frame(framed(b"\x01\x55\x00"))
    with pytest.raises(ProtocolError, match="payload of 1 bytes"):
        P.decode_frame(framed(b"\x01\x02\x00\x05"))


def test_the_longest_frame_is_the_longest_payload_framed():
    """MAX_FRAME follows PAYLOAD: the longest message fills it exactly (COBS adds its one byte),
    and a payload one byte longer than the longest is refused."""
    longest = max(P.PAYLOAD, key=lambda t: P.PAYLOAD[t].size)
    payload = bytes(range(1, P.PAYLOAD[longest].size + 1))
    encoded = P.encode_frame(longest, 7, payload)[:-1]
    assert len(encoded) == P.MAX_ENCODED
    assert len(cobs.decode(encoded)) == P.MAX_FRAME
    assert P.decode_frame(encoded).payload == payload
    with pytest.raises(ProtocolError, match="exceeds"):
        P.encode_frame(longest, 7, payload + b"\x01")


def test_every_pwm_levels_the_parameters_allow_travels_as_a_duty():
    """Params' largest pwm_levels is the int16 a MOTOR_COMMAND and an ACK carry: +/- it
    encodes and decodes, one more does not encode."""
    (hi,) = [f.metadata["hi"] for f in dataclasses.fields(Params) if f.name == "pwm_levels"]
    for duty in (hi, -hi):
        assert P.decode_frame(P.motor_command(1, duty)[:-1]).fields() == (duty,)
        assert P.decode_frame(P.ack(1, 0, 0, duty)[:-1]).fields()[2] == duty
    with pytest.raises(struct.error):
        P.motor_command(1, hi + 1)


def test_encode_rejects_bad_sequence_numbers():
    with pytest.raises(ProtocolError):
        P.encode_frame(MsgType.ARM, 256)


MESSAGES = st.one_of(
    st.builds(P.state_request, st.integers(0, 255)),
    st.builds(P.motor_command, st.integers(0, 255), st.integers(-32768, 32767)),
    st.builds(P.arm, st.integers(0, 255)),
    st.builds(P.disarm, st.integers(0, 255)),
    st.builds(
        P.state_reply,
        st.integers(0, 255),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(-(2**31), 2**31 - 1),
        st.integers(0, 2**32 - 1),
        st.integers(0, 255),
        st.integers(0, 255),
    ),
    st.builds(
        P.ack,
        st.integers(0, 255),
        st.integers(0, 255),
        st.integers(0, 255),
        st.integers(-32768, 32767),
    ),
)


@settings(
    max_examples=800, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    items=st.lists(st.tuples(MESSAGES, st.binary(max_size=60), st.booleans()), max_size=8),
    cuts=st.lists(st.integers(0, 10_000), max_size=12),
)
def test_stream_decoder_over_frames_and_garbage(items, cuts):
    """Valid frames mixed with garbage, split at arbitrary points: nothing raises, nothing
    that was not sent is decoded, the buffer stays bounded, and every frame that garbage did
    not touch (garbage closed by a delimiter) comes out."""
    stream = b""
    sent, intact = [], []
    for frame_bytes, garbage, close_garbage in items:
        stream += garbage + (P.DELIMITER if close_garbage else b"")
        stream += frame_bytes
        frame = P.decode_frame(frame_bytes[:-1])
        sent.append(frame)
        if close_garbage or not garbage:
            intact.append(frame)
    decoder = StreamDecoder()
    out = []
    points = sorted({c % (len(stream) + 1) for c in cuts})
    start = 0
    for end in [*points, len(stream)]:
        out += decoder.feed(stream[start:end])
        assert decoder.buffered <= P.MAX_ENCODED
        start = end
    remaining = list(sent)
    for frame in out:
        assert frame in remaining, f"decoded a frame that was not sent: {frame}"
        remaining.remove(frame)
    for frame in intact:
        assert frame in out
