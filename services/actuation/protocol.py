"""Servo-controller byte protocols, as pure functions (no serial port, no clock).

Pololu Maestro ("Pololu Maestro Servo Controller User's Guide", Command Reference):
- compact protocol: a command byte with its MSB set, then 7-bit data bytes;
- Pololu protocol (daisy chains): `0xAA <device> <command & 0x7F> data...`; only the board whose
  device number matches acts and answers.
Targets are quarter-microseconds, sent as two 7-bit bytes, low first; target 0 stops the pulses.

Lynxmotion SSC-32U: ASCII `#<ch>P<us>` terms (one group, executed together) ending `T<ms>\\r`.

The virtual board in `twin/servo_board.py` decodes exactly what these functions encode.
"""
from __future__ import annotations

from typing import Iterable, Mapping

from shared.robot_spec import Board, Protocol

# -- Maestro command bytes (compact protocol) ---------------------------------------------------
SET_TARGET = 0x84
SET_SPEED = 0x87
SET_ACCELERATION = 0x89
GET_POSITION = 0x90
GET_MOVING_STATE = 0x93
SET_MULTIPLE_TARGETS = 0x9F
GET_ERRORS = 0xA1
GO_HOME = 0xA2
POLOLU_START = 0xAA

# Get Errors bits (the guide's "Errors" section).
ERR_SERIAL_SIGNAL = 1 << 0
ERR_SERIAL_OVERRUN = 1 << 1
ERR_SERIAL_BUFFER_FULL = 1 << 2
ERR_SERIAL_CRC = 1 << 3
ERR_SERIAL_PROTOCOL = 1 << 4
ERR_SERIAL_TIMEOUT = 1 << 5

QUARTER_US_MAX = (1 << 14) - 1  # two 7-bit bytes
SSC32U_VERSION_QUERY = b"VER\r"
SSC32U_MOVING_QUERY = b"Q\r"


class ProtocolError(ValueError):
    """A value that the protocol cannot carry (the message says which and why)."""


def _7bit(value: int, what: str) -> tuple[int, int]:
    if not 0 <= value <= QUARTER_US_MAX:
        raise ProtocolError(f"{what}={value} does not fit two 7-bit bytes (0..{QUARTER_US_MAX})")
    return value & 0x7F, (value >> 7) & 0x7F


def _check_channel(channel: int) -> None:
    if not 0 <= channel <= 0x7F:
        raise ProtocolError(f"channel {channel} is not a 7-bit channel number")


def quarter_us(board: Board, raw: float) -> int:
    """Raw command units -> Maestro target in quarter-microseconds (pulse = offset + raw)."""
    return int(round((board.pulse_offset_us + raw) * 4))


def pulse_us(board: Board, raw: float) -> int:
    return int(round(board.pulse_offset_us + raw))


class MaestroCodec:
    """Encoders for one Maestro: compact, or Pololu protocol with a device number."""

    def __init__(self, pololu_device: int | None = None):
        if pololu_device is not None and not 0 <= pololu_device <= 0x7F:
            raise ProtocolError(f"Pololu device number {pololu_device} is not 0..127")
        self.device = pololu_device

    def _cmd(self, command: int, *data: int) -> bytes:
        if self.device is None:
            return bytes((command, *data))
        return bytes((POLOLU_START, self.device, command & 0x7F, *data))

    def set_target(self, channel: int, target_qus: int) -> bytes:
        _check_channel(channel)
        return self._cmd(SET_TARGET, channel, *_7bit(target_qus, "target"))

    def set_multiple_targets(self, first_channel: int, targets_qus: Iterable[int]) -> bytes:
        targets = list(targets_qus)
        _check_channel(first_channel)
        if not targets or first_channel + len(targets) - 1 > 0x7F:
            raise ProtocolError(f"{len(targets)} targets from channel {first_channel}: need 1 or "
                                f"more, ending at channel 127 or below")
        data = [b for t in targets for b in _7bit(t, "target")]
        return self._cmd(SET_MULTIPLE_TARGETS, len(targets), first_channel, *data)

    def set_speed(self, channel: int, speed: int) -> bytes:
        """Speed in 0.25 us per 10 ms (0 = unlimited)."""
        _check_channel(channel)
        return self._cmd(SET_SPEED, channel, *_7bit(speed, "speed"))

    def set_acceleration(self, channel: int, accel: int) -> bytes:
        """Acceleration 0..255 (0 = unlimited)."""
        _check_channel(channel)
        if not 0 <= accel <= 255:
            raise ProtocolError(f"acceleration {accel} is outside 0..255")
        return self._cmd(SET_ACCELERATION, channel, *_7bit(accel, "acceleration"))

    def get_position(self, channel: int) -> bytes:
        _check_channel(channel)
        return self._cmd(GET_POSITION, channel)

    def get_moving_state(self) -> bytes:
        return self._cmd(GET_MOVING_STATE)

    def get_errors(self) -> bytes:
        return self._cmd(GET_ERRORS)

    def go_home(self) -> bytes:
        return self._cmd(GO_HOME)

    def frame(self, targets_qus: Mapping[int, int]) -> bytes:
        """One Set Multiple Targets per run of consecutive channels (one run on a full board)."""
        out = bytearray()
        for first, run in _runs(targets_qus):
            out += self.set_multiple_targets(first, run)
        return bytes(out)


def _runs(values: Mapping[int, int]) -> list[tuple[int, list[int]]]:
    """{channel: value} -> [(first_channel, [values of consecutive channels]), ...]."""
    runs: list[tuple[int, list[int]]] = []
    for ch in sorted(values):
        if runs and runs[-1][0] + len(runs[-1][1]) == ch:
            runs[-1][1].append(values[ch])
        else:
            runs.append((ch, [values[ch]]))
    return runs


def decode_u16(reply: bytes) -> int:
    """A 2-byte Maestro answer (Get Position, Get Errors), low byte first."""
    if len(reply) != 2:
        raise ProtocolError(f"expected a 2-byte answer, got {len(reply)} bytes")
    return reply[0] | (reply[1] << 8)


# -- SSC-32U ----------------------------------------------------------------------------------

def ssc32u_group(pulses_us: Mapping[int, int], time_ms: int | None = None) -> bytes:
    """One group move: `#<ch>P<us>...T<ms>\\r`; an empty mapping encodes nothing."""
    if not pulses_us:
        return b""
    terms = []
    for ch in sorted(pulses_us):
        us = pulses_us[ch]
        if not 0 <= ch <= 31:
            raise ProtocolError(f"SSC-32U channel {ch} is outside 0..31")
        if not 500 <= us <= 2500:
            raise ProtocolError(f"SSC-32U pulse {us} us on channel {ch} is outside 500..2500")
        terms.append(f"#{ch}P{us}")
    if time_ms is not None:
        terms.append(f"T{int(time_ms)}")
    return ("".join(terms) + "\r").encode("ascii")


def ssc32u_off(channels: Iterable[int]) -> bytes:
    """Drive the outputs low (`#<ch>L`): no pulses, the servos go limp."""
    chans = sorted(channels)
    return ("".join(f"#{ch}L" for ch in chans) + "\r").encode("ascii") if chans else b""


# -- bandwidth --------------------------------------------------------------------------------
BITS_PER_BYTE = 10  # 8N1: start bit + 8 data bits + stop bit


def worst_case_frame(board: Board, channels: Iterable[int]) -> bytes:
    """The longest frame the loop can send to `board` for these channels (every one changed,
    widest pulse)."""
    chans = sorted(set(channels))
    if board.protocol is Protocol.SSC32U:
        return ssc32u_group({ch: 2500 for ch in chans}, time_ms=1000)
    codec = MaestroCodec(board.device if board.protocol is Protocol.POLOLU else None)
    return codec.frame({ch: quarter_us(board, 2000) for ch in chans}) if chans else b""


def frame_seconds(n_bytes: int, baud: int) -> float:
    return n_bytes * BITS_PER_BYTE / baud


class BandwidthError(ValueError):
    """A board configuration that cannot carry the loop rate."""


def check_bandwidth(board: Board, channels: Iterable[int], rate_hz: float,
                    max_link_share: float) -> int:
    """Refuse a board whose worst-case frame takes more than `max_link_share` of a tick on the
    wire at its baud rate; returns the worst-case bytes per frame."""
    return check_line([(board, channels)], rate_hz, max_link_share)[board.name]


def check_line(boards: list[tuple[Board, Iterable[int]]], rate_hz: float,
               max_link_share: float) -> dict[str, int]:
    """The same for every board on one serial line (a daisy chain shares the wire's time)."""
    sizes = {b.name: len(worst_case_frame(b, chans)) for b, chans in boards}
    nchan = sum(len(set(chans)) for _, chans in boards)
    n, baud = sum(sizes.values()), min(b.baud for b, _ in boards)
    seconds = frame_seconds(n, baud)
    budget = max_link_share / rate_hz
    if seconds > budget:
        names = " + ".join(repr(b.name) for b, _ in boards)
        protos = "/".join(sorted({b.protocol.value for b, _ in boards}))
        raise BandwidthError(
            f"board {names} ({protos}, {baud} baud): a frame of {nchan} channels is {n} bytes = "
            f"{seconds * 1000:.1f} ms on the wire, but at {rate_hz:g} Hz a tick is "
            f"{1000 / rate_hz:.1f} ms and the link may use {max_link_share:.0%} of it "
            f"({budget * 1000:.1f} ms). Raise the baud rate, move channels to another board, or "
            f"lower rate_hz")
    return sizes
