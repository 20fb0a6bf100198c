"""Wire protocol v1.2 between the PC and the rig's microcontroller (see hardware/PROTOCOL.md).

Pure functions and a streaming decoder; no I/O. A frame on the wire is

    COBS( version | type | seq | payload ... | crc16_lo | crc16_hi ) 0x00

with CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over version..payload. Decoding arbitrary
bytes raises nothing but :class:`ProtocolError` (and the streaming decoder raises nothing at
all: it counts bad frames and drops them).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from cobs import cobs

#: The line rate, bit/s, 8N1 with no flow control (hardware/PROTOCOL.md): the firmware's UART
#: (fw_protocol.h's FW_BAUD) and the PC's default.
BAUD = 115200
VERSION = 1
#: The protocol's minor version (v1.2), reported by VERSION_REPLY; frames carry VERSION only.
MINOR = 2
#: The oldest minor version a PC works with: v1.1 firmware has every message but LOOP_SELECT,
#: so a PC runs its own loop against it, and refuses only the MCU's loop.
OLDEST_MINOR = 1
#: The first minor version with LOOP_SELECT (the MCU closing the loop).
LOOP_MINOR = 2
DELIMITER = b"\x00"


class ProtocolError(ValueError):
    """A frame that cannot be decoded: bad COBS, CRC, version, type, length or payload."""


class MsgType(IntEnum):
    """Message types; replies have the top bit set."""

    STATE_REQUEST = 0x01
    MOTOR_COMMAND = 0x02
    ARM = 0x03
    DISARM = 0x04
    VERSION_REQUEST = 0x05
    LOOP_SELECT = 0x06  # v1.2
    LOOP_REPORT_REQUEST = 0x07  # v1.2
    STATE_REPLY = 0x81
    ACK = 0x82
    VERSION_REPLY = 0x83
    LOOP_REPORT = 0x84  # v1.2


class Status(IntFlag):
    """Status flags in every reply."""

    ARMED = 0x01
    MOTOR_ON = 0x02
    FAULT = 0x04
    BOOTED = 0x08  # set at every reset, cleared by the first successful ARM
    MCU_LOOP = 0x10  # v1.2: the MCU's own law closes the loop (LOOP_SELECT)
    PC_LOST = 0x20  # v1.2: ... and the PC fell silent: the MCU holds the rod by itself
    RESTING = 0x40  # v1.2: ... and the hold is over: it brakes the cart to rest, then disarms


class Loop(IntEnum):
    """Who closes the loop (LOOP_SELECT's first byte)."""

    PC = 0
    MCU = 1


class Fault(IntFlag):
    """Latched faults; they stay set until an ARM clears them."""

    # armed, the watchdog's time (hardware.firmware.WATCHDOG_S) without a MOTOR_COMMAND (the
    # MCU's loop: without a frame)
    WATCHDOG = 0x01
    END_OF_TRAVEL = 0x02  # cart count beyond the rail
    FRAMING_STORM = 0x04  # more than STORM_FRAMES bad frames within STORM_WINDOW_S (firmware.py)
    DRIVER = 0x08  # the motor driver pulled a fault line (DIAGA/ENA or DIAGB/ENB) low


#: Payload layouts (little-endian) and their exact lengths.
PAYLOAD = {
    MsgType.STATE_REQUEST: struct.Struct("<"),
    MsgType.MOTOR_COMMAND: struct.Struct("<h"),  # signed duty
    MsgType.ARM: struct.Struct("<"),
    MsgType.DISARM: struct.Struct("<"),
    MsgType.VERSION_REQUEST: struct.Struct("<"),
    MsgType.LOOP_SELECT: struct.Struct("<BH"),  # Loop, the law's identity (CRC-16)
    MsgType.LOOP_REPORT_REQUEST: struct.Struct("<"),
    MsgType.STATE_REPLY: struct.Struct("<iiIBB"),  # x, theta, t_us, status, faults
    MsgType.ACK: struct.Struct("<BBh"),  # status, faults, applied duty
    MsgType.VERSION_REPLY: struct.Struct("<BBH"),  # major, minor, pwm_levels
    # the MCU's ticks since the last report: how many, the applied duty's min, max and sum,
    # and how many of them its own law drove
    MsgType.LOOP_REPORT: struct.Struct("<HhhiH"),
}
#: Bytes of a decoded frame before its payload (version, type, seq) and after it (the CRC).
HEAD_LEN = 3
CRC_LEN = 2
#: Longest decoded frame (version + type + seq + payload + CRC), bytes: the longest payload's
#: (a STATE_REPLY's), so a grown payload grows it, and fw_protocol.h's FW_MAX_DECODED.
MAX_FRAME = HEAD_LEN + max(layout.size for layout in PAYLOAD.values()) + CRC_LEN
#: Longest encoded frame without its 0x00 delimiter (COBS adds 1 byte, and 1 more per 254).
MAX_ENCODED = MAX_FRAME + 1 + MAX_FRAME // 254
#: Types only the MCU sends; an MCU that receives one ignores it (no reply).
REPLY_TYPES = (MsgType.STATE_REPLY, MsgType.ACK, MsgType.VERSION_REPLY, MsgType.LOOP_REPORT)


@dataclass(frozen=True)
class Frame:
    """A decoded message: its type, sequence number (0-255) and raw payload."""

    type: MsgType
    seq: int
    payload: bytes = b""

    def fields(self) -> tuple:
        """The payload unpacked by its type's layout."""
        return PAYLOAD[self.type].unpack(self.payload)


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data``."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_frame(msg_type: MsgType, seq: int, payload: bytes = b"") -> bytes:
    """The bytes to send for one message, COBS-encoded and 0x00-terminated."""
    if not 0 <= seq <= 255:
        raise ProtocolError(f"sequence number {seq} is outside 0..255")
    body = bytes((VERSION, int(msg_type), seq)) + payload
    if len(body) + CRC_LEN > MAX_FRAME:
        raise ProtocolError(f"frame of {len(body) + CRC_LEN} bytes exceeds {MAX_FRAME}")
    return cobs.encode(body + struct.pack("<H", crc16(body))) + DELIMITER


def decode_frame(encoded: bytes) -> Frame:
    """Decode one frame (without its delimiter); raise ProtocolError if it is not valid."""
    if len(encoded) > MAX_ENCODED:
        raise ProtocolError(f"frame of {len(encoded)} encoded bytes exceeds {MAX_ENCODED}")
    try:
        raw = cobs.decode(encoded)
    except cobs.DecodeError as exc:
        raise ProtocolError(f"bad COBS: {exc}") from None
    if len(raw) < HEAD_LEN + CRC_LEN:
        raise ProtocolError(f"frame of {len(raw)} bytes is shorter than {HEAD_LEN + CRC_LEN}")
    body, (crc,) = raw[:-CRC_LEN], struct.unpack("<H", raw[-CRC_LEN:])
    if crc16(body) != crc:
        raise ProtocolError("CRC mismatch")
    if body[0] != VERSION:
        raise ProtocolError(f"protocol version {body[0]}, expected {VERSION}")
    try:
        msg_type = MsgType(body[1])
    except ValueError:
        raise ProtocolError(f"unknown message type 0x{body[1]:02x}") from None
    payload = body[3:]
    if len(payload) != PAYLOAD[msg_type].size:
        raise ProtocolError(
            f"{msg_type.name} payload of {len(payload)} bytes, expected {PAYLOAD[msg_type].size}"
        )
    return Frame(msg_type, body[2], payload)


#: What StreamDecoder.events yields for a frame that was rejected.
BAD_FRAME = None


class StreamDecoder:
    """Split a byte stream into frames. Never raises; bad frames are counted and dropped.

    The buffer never holds more than MAX_ENCODED bytes: a longer run without a delimiter is
    discarded up to the next 0x00 (it cannot be a valid frame).
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.bad_frames = 0

    def events(self, data: bytes) -> list[Frame | None]:
        """Add received bytes; return, in the order they ended on the wire, each complete frame:
        a :class:`Frame` if it is valid, :data:`BAD_FRAME` (None) if it was rejected. A receiver
        that acts on bad frames (the MCU's storm counter) must see them in this order."""
        out: list[Frame | None] = []
        for piece, ends_frame in _split_points(data):
            if not self._overflow:
                self._buf += piece
                if len(self._buf) > MAX_ENCODED:
                    self._overflow = True
                    self._buf.clear()
            if ends_frame:
                if self._overflow:
                    out.append(BAD_FRAME)
                elif self._buf:
                    try:
                        out.append(decode_frame(bytes(self._buf)))
                    except ProtocolError:
                        out.append(BAD_FRAME)
                self._buf.clear()
                self._overflow = False
        self.bad_frames += sum(e is BAD_FRAME for e in out)
        return out

    def line_error(self) -> None:
        """A line error (framing error, overrun, a lost byte) at the next byte: the frame that
        byte belongs to, or ends if it is the 0x00, is rejected, and counted once."""
        self._overflow = True
        self._buf.clear()

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the complete valid frames among them, in order."""
        return [e for e in self.events(data) if e is not BAD_FRAME]

    @property
    def buffered(self) -> int:
        """Bytes waiting for a delimiter."""
        return len(self._buf)


def _split_points(data: bytes):
    start = 0
    while True:
        end = data.find(DELIMITER, start)
        if end < 0:
            if start < len(data):
                yield data[start:], False
            return
        yield data[start:end], True
        start = end + 1


# --- message builders and readers ---------------------------------------------------------
def state_request(seq: int) -> bytes:
    """PC -> MCU: ask for the encoder counts now."""
    return encode_frame(MsgType.STATE_REQUEST, seq)


def motor_command(seq: int, duty: int) -> bytes:
    """PC -> MCU: signed PWM duty (-levels..levels) until the next command."""
    return encode_frame(MsgType.MOTOR_COMMAND, seq, PAYLOAD[MsgType.MOTOR_COMMAND].pack(duty))


def arm(seq: int) -> bytes:
    """PC -> MCU: clear latched faults and allow the motor to be driven."""
    return encode_frame(MsgType.ARM, seq)


def disarm(seq: int) -> bytes:
    """PC -> MCU: motor off, commands ignored until the next ARM."""
    return encode_frame(MsgType.DISARM, seq)


def version_request(seq: int) -> bytes:
    """PC -> MCU: which protocol version do you speak?"""
    return encode_frame(MsgType.VERSION_REQUEST, seq)


def version_reply(seq: int, major: int, minor: int, pwm_levels: int) -> bytes:
    """MCU -> PC: the protocol version (major, minor: VERSION, MINOR) and the largest |duty| it
    accepts."""
    return encode_frame(
        MsgType.VERSION_REPLY, seq, PAYLOAD[MsgType.VERSION_REPLY].pack(major, minor, pwm_levels)
    )


def state_reply(
    seq: int, x_counts: int, theta_counts: int, t_us: int, status: int, faults: int
) -> bytes:
    """MCU -> PC: the counts (signed 32-bit), the MCU time (us, wraps at 2^32), flags."""
    return encode_frame(
        MsgType.STATE_REPLY,
        seq,
        PAYLOAD[MsgType.STATE_REPLY].pack(
            x_counts, theta_counts, t_us & 0xFFFFFFFF, status, faults
        ),
    )


def ack(seq: int, status: int, faults: int, duty: int) -> bytes:
    """MCU -> PC: a command was handled; ``duty`` is the one now applied."""
    return encode_frame(MsgType.ACK, seq, PAYLOAD[MsgType.ACK].pack(status, faults, duty))


def loop_select(seq: int, loop: int, law_id: int) -> bytes:
    """PC -> MCU (v1.2): who closes the loop. ``loop`` = Loop.MCU hands it to the MCU's law
    if ``law_id`` (controller.mcu_law.Deployment.ident) names the law the firmware holds;
    Loop.PC takes it back. The ACK's status says which loop runs."""
    return encode_frame(
        MsgType.LOOP_SELECT, seq, PAYLOAD[MsgType.LOOP_SELECT].pack(loop, law_id & 0xFFFF)
    )


def loop_report_request(seq: int) -> bytes:
    """PC -> MCU (v1.2): what did your ticks apply since the last report?"""
    return encode_frame(MsgType.LOOP_REPORT_REQUEST, seq)


def loop_report(seq: int, ticks: int, low: int, high: int, total: int, law: int) -> bytes:
    """MCU -> PC (v1.2): over the ``ticks`` safety ticks since the last report (armed), the
    applied duty's ``low``est, ``high``est and ``total``, and the ``law`` ticks that the MCU's
    own law drove."""
    return encode_frame(
        MsgType.LOOP_REPORT,
        seq,
        PAYLOAD[MsgType.LOOP_REPORT].pack(ticks, low, high, total, law),
    )
