"""Servo-board drivers over a serial port, behind one small interface.

A driver talks to one board over a `SerialLine`: an open port (anything with pyserial's `write`,
`read`, `in_waiting`, `reset_input_buffer` and `close`) that boards on a daisy chain share. It turns
raw command units per channel into the board's bytes.
Vendor differences live in the vendor modules (shared/boards/); the driver only decides what to
send when.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Iterable, Mapping
from typing import Protocol as TypingProtocol

from shared.boards.base import (
    DEFAULT_SETTINGS,
    BoardCodec,
    DriveSettings,
    Health,
    Identity,
    ProtocolError,
    Question,
)
from shared.robot_spec import Board

try:  # pyserial's POSIX port lets termios.error (not an OSError) out of a vanished pty or tty
    from termios import error as _TermiosError
except ImportError:  # not POSIX: no termios, nothing of the kind to catch
    class _TermiosError(Exception):
        pass

# What a port that went away raises: SerialException is an OSError; ValueError: a closed port;
# termios.error: a flush (reset_input_buffer) on a pty whose other end closed.
PORT_ERRORS = (OSError, ValueError, _TermiosError)

log = logging.getLogger("morpheus.actuation.driver")


class SerialPort(TypingProtocol):
    in_waiting: int

    def write(self, data: bytes) -> int | None: ...
    def read(self, size: int = 1) -> bytes: ...
    def reset_input_buffer(self) -> None: ...
    def close(self) -> None: ...


class BoardLost(ConnectionError):
    """The board stopped answering or its port failed; reconnect and start over."""


class SerialLine:
    """One open serial port, shared by the boards on it (a Pololu-protocol daisy chain: every
    board hears every command and only the addressed one acts or answers).

    Frames are written whole, one `write` each. Questions are serialized: a blocking question
    (`ServoDriver.ask`, from a connector thread) holds `lock` for its answer, and the loop's
    non-blocking health query holds `asker` until its answer is in, so no one reads another's
    answer or flushes it away."""

    def __init__(self, port: SerialPort, path: str):
        self.port, self.path = port, path
        self.lock = threading.Lock()
        self.users = 1
        self.asker: "ServoDriver | None" = None
        self.broken = False  # a failed operation: the next connect opens the port afresh

    def release(self, driver: "ServoDriver") -> None:
        with self.lock:
            if self.asker is driver:
                self.asker = None
            self.users -= 1
            last = self.users == 0
        if last:
            try:
                self.port.close()
            except PORT_ERRORS as e:
                log.debug("port %s: close: %s", self.path, e)


class ServoDriver:
    """One servo board on a serial line (its own, or one it shares in a daisy chain). What to
    send and how to read the answers is its vendor's codec (shared/boards/); the driver decides
    when, and owns the line."""

    def __init__(self, board: Board, line: SerialLine | SerialPort,
                 settings: DriveSettings = DEFAULT_SETTINGS):
        if not isinstance(line, SerialLine):
            line = SerialLine(line, board.port)
        self.board, self.line, self.port = board, line, line.port
        self.codec: BoardCodec = board.vendor.codec(board, settings)
        self.bytes_sent = 0
        self.frames_sent = 0
        self.last_health = Health()
        self._pending_query: Question | None = None
        self._reply = bytearray()
        self._closed = False

    # -- what every board does -------------------------------------------------------------
    def ping(self, channels: Iterable[int] = ()) -> None:
        """Ask the board something it must answer; raise BoardLost if it does not."""
        note = self._read(self.codec.read_hello, self.ask_question(self.codec.hello(channels)))
        self.codec.reset()  # after a reconnect every channel is sent again
        if note:
            log.info("board %s: %s", self.board.name, note)

    def configure(self, channels: Iterable[int]) -> None:
        """Board-side settings sent once after each connect."""
        self._write(self.codec.configure(channels))

    def read_positions(self, channels: Iterable[int]) -> dict[int, float]:
        """Raw positions of the channels the board is still driving (a board that kept power
        while the host was away); channels it does not drive are left out."""
        out = {}
        for ch in channels:
            question = self.codec.position_question(ch)
            if question is None:
                return {}
            raw = self._read(self.codec.read_position, self.ask_question(question))
            if raw is not None:
                out[ch] = raw
        return out

    def frame_bytes(self, raw_by_channel: Mapping[int, float]) -> bytes:
        return self.codec.frame(raw_by_channel)

    def off_bytes(self, channels: Iterable[int]) -> bytes:
        return self.codec.off(channels)

    def _read(self, decode: Callable[[bytes], object], answer: bytes):
        try:
            return decode(answer)
        except ProtocolError as e:
            raise BoardLost(f"board {self.board.name} on {self.board.port} answered garbage "
                            f"({e}): is it set to the {self.board.protocol} protocol, at "
                            f"{self.board.baud} baud?") from e

    # -- shared machinery -------------------------------------------------------------------
    def _write(self, data: bytes) -> int:
        if not data:
            return 0
        try:
            self.port.write(data)
        except PORT_ERRORS as e:
            self.line.broken = True
            raise BoardLost(f"board {self.board.name}: write failed ({e})") from e
        self.bytes_sent += len(data)
        return len(data)

    def _exchange(self, query: bytes, read: Callable[[], bytes], what: str) -> bytes:
        """Ask and wait for the answer, with the line to ourselves (connector threads only)."""
        deadline = time.monotonic() + 1.0
        while True:
            with self.line.lock:
                if self.line.asker is None:
                    try:
                        self.port.reset_input_buffer()
                        self._write(query)
                        return read()
                    except PORT_ERRORS as e:
                        self.line.broken = True
                        raise BoardLost(f"board {self.board.name}: {what} failed ({e})") from e
            if time.monotonic() > deadline:
                raise BoardLost(f"board {self.board.name}: the line stayed busy for 1 s")
            time.sleep(0.002)

    def ask(self, query: bytes, n: int, what: str) -> bytes:
        """Send a query and read its `n`-byte answer under the line's lock (a connector's or a
        bring-up tool's question, never the 50 Hz loop's); BoardLost if it does not come."""
        return self.ask_question(Question(query, what, length=n))

    def ask_question(self, q: Question) -> bytes:
        """`ask` for a vendor's question: a fixed-length answer, or one ending at `q.until`."""
        if q.until:
            answer = self._exchange(q.query, lambda: self.port.read_until(q.until), q.what)
            if answer.endswith(q.until):
                return answer
            got = f"{len(answer)} bytes, no {q.until!r} at the end"
        else:
            answer = self._exchange(q.query, lambda: self.port.read(q.length), q.what)
            if len(answer) == q.length:
                return answer
            got = f"{len(answer)} of {q.length} bytes"
        raise BoardLost(f"board {self.board.name} on {self.board.port} did not answer {q.what} "
                        f"(got {got}): is it powered, on this port, at {self.board.baud} baud "
                        f"and set to the {self.board.protocol} protocol?")

    def send(self, raw_by_channel: Mapping[int, float]) -> int:
        n = self._write(self.frame_bytes(raw_by_channel))
        self.frames_sent += 1
        return n

    def send_off(self, channels: Iterable[int]) -> int:
        return self._write(self.off_bytes(channels))

    def start_health_check(self, channels: Iterable[int] = ()) -> bool:
        """Send the health query now, unless the line is busy (then False: try next tick);
        `poll_health` collects the answer on later ticks. Never blocks."""
        if self._pending_query is not None:
            return True
        if not self.line.lock.acquire(blocking=False):
            return False
        try:
            if self.line.asker is not None:
                return False
            question = self.codec.health(channels)
            try:
                self.port.reset_input_buffer()
            except PORT_ERRORS as e:
                self.line.broken = True
                raise BoardLost(f"board {self.board.name}: port failed ({e})") from e
            self._reply.clear()
            self._write(question.query)
            self.line.asker = self
            self._pending_query = question
            return True
        finally:
            self.line.lock.release()

    def poll_health(self) -> Health | None:
        """Non-blocking: the decoded answer once it is complete, None while waiting."""
        question = self._pending_query
        if question is None:
            return self.last_health
        n = question.length
        try:
            waiting = self.port.in_waiting
            if waiting:
                self._reply += self.port.read(min(waiting, n - len(self._reply)))
        except PORT_ERRORS as e:
            self.line.broken = True
            raise BoardLost(f"board {self.board.name}: read failed ({e})") from e
        if len(self._reply) < n:
            return None
        self._pending_query = None
        self.line.asker = None
        self.last_health = self._read(self.codec.read_health, bytes(self._reply))
        return self.last_health

    def identify(self, channels: Iterable[int]) -> Identity:
        """Bring-up: what the board says about itself (its vendor decides what to ask)."""
        return self.codec.identify(lambda q: self._read(bytes, self.ask_question(q)), channels)

    def close(self) -> None:
        if self._closed:
            return
        self._closed, self._pending_query = True, None
        self.line.release(self)


def open_serial(board: Board, timeout_s: float = 0.1, write_timeout_s: float | None = None):
    """Open a board's port with pyserial (a real /dev/ttyACM0 or a twin pseudo-terminal):
    `timeout_s` bounds a wait for an answer, `write_timeout_s` (default the same) a write."""
    import serial

    try:
        return serial.Serial(board.port, board.baud, timeout=timeout_s,
                             write_timeout=timeout_s if write_timeout_s is None
                             else write_timeout_s)
    except (serial.SerialException, OSError) as e:
        raise BoardLost(f"cannot open board {board.name!r} on {board.port}: {e}. Check the cable "
                        f"and the port (ls /dev/ttyACM*), or override it with --set "
                        f"ports={board.name}=/dev/...") from e


def make_driver_factory(maestro_speed: int = 0, maestro_accel: int = 0, ssc_move_ms: int = 20,
                        timeout_s: float = 0.1, write_timeout_s: float | None = None
                        ) -> Callable[[Board], ServoDriver]:
    """A factory `board -> connected driver` over pyserial; what the service is given by default.
    Boards on the same port (a daisy chain) share one open line."""
    lines: dict[str, SerialLine] = {}
    lock = threading.Lock()
    settings = DriveSettings(maestro_speed, maestro_accel, ssc_move_ms)

    def open_driver(board: Board) -> ServoDriver:
        with lock:
            line, reuse = lines.get(board.port), False
            if line is not None:
                with line.lock:
                    if not line.broken and line.users > 0:
                        line.users += 1
                        reuse = True
            if not reuse:
                line = lines[board.port] = SerialLine(
                    open_serial(board, timeout_s, write_timeout_s), board.port)
        return ServoDriver(board, line, settings)

    return open_driver
