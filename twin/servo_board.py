"""Virtual servo boards on real pseudo-terminals: the twin's side of the serial cable.

A `VirtualBoard` opens a pty and serves the board's protocol in a thread: it decodes the Pololu
Maestro (compact and Pololu protocol) or Lynxmotion SSC-32U bytes exactly as they arrive, answers
queries like the real board, and moves simulated servos. The actuation service opens the slave
path with pyserial exactly as it would open /dev/ttyACM0: only the port name differs.

Contract (the rest of the twin relies on it):
- `VirtualBoard(board, link=None, seed=0)`: `.start()`, `.port` (slave path; `link` is a symlink to
  it), `.positions_raw()` (board.channels,) float64 in raw units (pulse_us - pulse_offset_us), NaN
  where no pulse is output, `.unplug()` / `.replug()` (the port disappears, then comes back at the
  same link), `.stop()`.
- `VirtualHead(spec, link_dir, seed=0)`: one board per spec board linked at `<link_dir>/<name>`;
  `.start()`, `.stop()`, `.ports`, `.motor_positions_raw()` (spec.motor_ids order),
  `.settled(tol_raw=2.0)`, context manager.

Servo model, per channel: the controller's output pulse (Maestro speed/acceleration ramp, SSC-32U
S/T group moves) drives a servo with a speed limit, a deadband, travel limits and a little
first-order lag. Positions change only as the byte protocol commands them.
"""
from __future__ import annotations

import math
import os
import re
import select
import threading
import time
import tty
from pathlib import Path

import numpy as np

from services.actuation import protocol as p
from shared.robot_spec import Board, Protocol, RobotSpec

SUBSTEP_S = 0.001  # integration step of the servo model
TRAVEL_US = (500.0, 2500.0)  # a hobby servo's mechanical travel in pulse width
SSC32U_VERSION = b"SSC32-V2.50USB\r"


class ControllerSim:
    """The controller and its servos, in pulse microseconds; thread-compatible (callers lock)."""

    def __init__(self, board: Board, seed: int = 0, now: float | None = None):
        n = board.channels
        rng = np.random.default_rng(seed)
        self.board = board
        self.target = np.full(n, np.nan)  # commanded pulse, NaN = off
        self.output = np.full(n, np.nan)  # pulse actually output (ramped), NaN = off
        self.out_vel = np.zeros(n)
        self.speed = np.zeros(n)  # output ramp limit, us/s (0 = unlimited)
        self.accel = np.zeros(n)  # output ramp acceleration, us/s^2 (0 = unlimited)
        self.move_rate = np.zeros(n)  # SSC-32U per-move rate, us/s (0 = immediate)
        # Servos: where they physically are (they start wherever the last power-off left them).
        self.pos = 1500.0 + rng.uniform(-80.0, 80.0, n)
        self.servo_speed = rng.uniform(4000.0, 6000.0, n)  # us/s: ~0.1 s/60 deg for a 9g servo
        self.tau = rng.uniform(0.008, 0.015, n)  # s: first-order lag
        self.deadband = rng.uniform(0.5, 1.5, n)  # us
        self.errors = 0
        self.serial_timeout_s = board.serial_timeout_ms / 1000.0
        self._last_rx: float | None = None
        self._t = time.monotonic() if now is None else now

    # -- commands ---------------------------------------------------------------------------
    def set_target_qus(self, ch: int, qus: int) -> None:
        if not self._valid(ch):
            return
        if qus == 0:
            self.target[ch] = self.output[ch] = np.nan
            self.out_vel[ch] = 0.0
            return
        us = float(np.clip(qus / 4.0, *TRAVEL_US))
        if math.isnan(self.output[ch]):  # from off: the first target applies at once
            self.output[ch] = us
        self.target[ch] = us
        self.move_rate[ch] = 0.0

    def set_speed(self, ch: int, units: int) -> None:
        if self._valid(ch):
            self.speed[ch] = units * 0.25 / 0.010  # 0.25 us per 10 ms

    def set_accel(self, ch: int, units: int) -> None:
        if self._valid(ch):
            self.accel[ch] = units * 0.25 / 0.010 / 0.080  # 0.25 us per 10 ms per 80 ms

    def go_home(self) -> None:
        """Home is "off" (the Maestro's default): pulses stop, the servos go limp."""
        self.target[:] = np.nan
        self.output[:] = np.nan
        self.out_vel[:] = 0.0

    def get_position_qus(self, ch: int) -> int:
        if not 0 <= ch < self.board.channels or math.isnan(self.output[ch]):
            return 0
        return int(round(self.output[ch] * 4))

    def moving(self) -> bool:
        on = ~np.isnan(self.target)
        return bool(np.any(np.abs(self.output[on] - self.target[on]) > 0.0))

    def take_errors(self) -> int:
        e, self.errors = self.errors, 0
        return e

    def ssc_move(self, moves: dict[int, tuple[int, int | None]], time_ms: int | None) -> None:
        """One SSC-32U group: {ch: (pulse_us, speed_us_s or None)}, all arriving together."""
        span = []
        for ch, (us, _) in moves.items():
            if self._valid(ch) and not math.isnan(self.output[ch]):
                span.append(abs(us - self.output[ch]))
        # The group's duration: the T time, or the slowest channel's S speed, whichever is longer.
        duration = (time_ms or 0) / 1000.0
        for ch, (us, spd) in moves.items():
            if spd and self._valid(ch) and not math.isnan(self.output[ch]):
                duration = max(duration, abs(us - self.output[ch]) / spd)
        for ch, (us, _) in moves.items():
            if not self._valid(ch):
                continue
            us = float(np.clip(us, *TRAVEL_US))
            if math.isnan(self.output[ch]):
                self.output[ch] = us
            d = abs(us - self.output[ch])
            self.move_rate[ch] = d / duration if duration > 0 and d > 0 else 0.0
            self.target[ch] = us

    def off(self, ch: int) -> None:
        if self._valid(ch):
            self.target[ch] = self.output[ch] = np.nan

    def _valid(self, ch: int) -> bool:
        if 0 <= ch < self.board.channels:
            return True
        self.errors |= p.ERR_SERIAL_PROTOCOL
        return False

    # -- time -------------------------------------------------------------------------------
    def received(self, now: float) -> None:
        self._last_rx = now

    def advance(self, now: float) -> None:
        """Integrate the output ramps and the servos up to `now`."""
        if (self.serial_timeout_s > 0 and self._last_rx is not None
                and now - self._last_rx > self.serial_timeout_s):
            # The board's serial timeout: error bit 5 and every channel home.
            self.errors |= p.ERR_SERIAL_TIMEOUT
            self.go_home()
            self._last_rx = None
        while self._t < now:
            dt = min(SUBSTEP_S, now - self._t)
            self._step(dt)
            self._t += dt

    def _step(self, dt: float) -> None:
        on = ~np.isnan(self.target)
        d = np.where(on, self.target - np.nan_to_num(self.output), 0.0)
        vmax = np.where(self.move_rate > 0, self.move_rate,
                        np.where(self.speed > 0, self.speed, np.inf))
        brake = np.where(self.accel > 0, np.sqrt(2.0 * self.accel * np.abs(d)), np.inf)
        want = np.sign(d) * np.minimum(np.minimum(vmax, brake), np.abs(d) / dt)
        dv = np.where(self.accel > 0, self.accel * dt, np.inf)
        v = np.clip(want, self.out_vel - dv, self.out_vel + dv)
        self.out_vel = np.where(on, v, 0.0)
        self.output = np.where(on, self.output + self.out_vel * dt, np.nan)
        # Servos follow the output pulse: first-order lag, speed limit, deadband, travel limits.
        goal = np.clip(np.nan_to_num(self.output, nan=0.0), *TRAVEL_US)
        err = goal - self.pos
        step = err * (1.0 - np.exp(-dt / self.tau))
        step = np.clip(step, -self.servo_speed * dt, self.servo_speed * dt)
        move = on & (np.abs(err) > self.deadband)
        self.pos = np.where(move, self.pos + step, self.pos)

    # -- views ------------------------------------------------------------------------------
    def positions_raw(self) -> np.ndarray:
        return np.where(np.isnan(self.output), np.nan, self.pos - self.board.pulse_offset_us)

    def targets_raw(self) -> np.ndarray:
        return np.where(np.isnan(self.target), np.nan,
                        np.clip(np.nan_to_num(self.target), *TRAVEL_US)
                        - self.board.pulse_offset_us)


class MaestroDecoder:
    """Bytes -> Maestro commands: compact protocol, and Pololu protocol for `device`."""

    _DATA_LEN = {p.SET_TARGET: 3, p.SET_SPEED: 3, p.SET_ACCELERATION: 3, p.GET_POSITION: 1,
                 p.GET_MOVING_STATE: 0, p.GET_ERRORS: 0, p.GO_HOME: 0}

    def __init__(self, sim: ControllerSim, device: int):
        self.sim, self.device = sim, device
        self._buf: list[int] = []  # the command being assembled: [cmd, data...]
        self._pololu: list[int] | None = None  # bytes after 0xAA: [device, ...]
        self._for_me = True

    def feed(self, data: bytes) -> bytes:
        out = bytearray()
        for b in data:
            out += self._byte(b)
        return bytes(out)

    def _byte(self, b: int) -> bytes:
        if b & 0x80:  # a command byte always starts a new command
            if self._buf or self._pololu is not None:
                self.sim.errors |= p.ERR_SERIAL_PROTOCOL  # the previous one was cut short
            self._buf, self._pololu = [], None
            if b == p.POLOLU_START:
                self._pololu = []
                return b""
            if b not in self._DATA_LEN and b != p.SET_MULTIPLE_TARGETS:
                self.sim.errors |= p.ERR_SERIAL_PROTOCOL
                return b""
            self._for_me = True
            self._buf = [b]
            return self._maybe_run()
        if self._pololu is not None:  # 0xAA <device> <cmd & 0x7F>
            self._pololu.append(b)
            if len(self._pololu) == 2:
                dev, cmd = self._pololu
                self._pololu = None
                cmd |= 0x80
                if cmd not in self._DATA_LEN and cmd != p.SET_MULTIPLE_TARGETS:
                    self.sim.errors |= p.ERR_SERIAL_PROTOCOL
                    return b""
                self._for_me = dev == self.device
                self._buf = [cmd]
                return self._maybe_run()
            return b""
        if not self._buf:
            self.sim.errors |= p.ERR_SERIAL_PROTOCOL  # a data byte with no command
            return b""
        self._buf.append(b)
        return self._maybe_run()

    def _needed(self) -> int:
        cmd = self._buf[0]
        if cmd == p.SET_MULTIPLE_TARGETS:
            return 2 + (2 * self._buf[1] if len(self._buf) > 1 else 0)
        return self._DATA_LEN[cmd]

    def _maybe_run(self) -> bytes:
        if len(self._buf) - 1 < self._needed() or (
                self._buf[0] == p.SET_MULTIPLE_TARGETS and len(self._buf) < 2):
            return b""
        cmd, *d = self._buf
        self._buf = []
        if not self._for_me:
            return b""
        s = self.sim
        if cmd == p.SET_TARGET:
            s.set_target_qus(d[0], d[1] | d[2] << 7)
        elif cmd == p.SET_MULTIPLE_TARGETS:
            count, first = d[0], d[1]
            for i in range(count):
                s.set_target_qus(first + i, d[2 + 2 * i] | d[3 + 2 * i] << 7)
        elif cmd == p.SET_SPEED:
            s.set_speed(d[0], d[1] | d[2] << 7)
        elif cmd == p.SET_ACCELERATION:
            s.set_accel(d[0], d[1] | d[2] << 7)
        elif cmd == p.GET_POSITION:
            q = s.get_position_qus(d[0])
            return bytes((q & 0xFF, q >> 8))
        elif cmd == p.GET_MOVING_STATE:
            return bytes((1 if s.moving() else 0,))
        elif cmd == p.GET_ERRORS:
            e = s.take_errors()
            return bytes((e & 0xFF, e >> 8))
        elif cmd == p.GO_HOME:
            s.go_home()
        return b""


_SSC_TOKEN = re.compile(
    rb"#\s*(?P<ch>\d+)\s*(?:P\s*(?P<pw>\d+)(?:\s*S\s*(?P<spd>\d+))?|(?P<low>L)|(?P<high>H))"
    rb"|T\s*(?P<t>\d+)|QP\s*(?P<qp>\d+)|(?P<ver>VER)|(?P<q>Q)|(?P<junk>\S)")


class Ssc32uDecoder:
    """SSC-32U ASCII lines -> group moves and query answers."""

    def __init__(self, sim: ControllerSim):
        self.sim = sim
        self._line = bytearray()
        self.bad_tokens = 0

    def feed(self, data: bytes) -> bytes:
        out = bytearray()
        for b in data:
            if b == 0x0D:
                out += self._run(bytes(self._line))
                self._line.clear()
            elif b != 0x0A:
                self._line.append(b)
        return bytes(out)

    def _run(self, line: bytes) -> bytes:
        moves: dict[int, tuple[int, int | None]] = {}
        time_ms = None
        out = bytearray()
        for m in _SSC_TOKEN.finditer(line):
            if m["ch"] is not None:
                ch = int(m["ch"])
                if m["pw"] is not None:
                    moves[ch] = (int(m["pw"]), int(m["spd"]) if m["spd"] else None)
                else:  # L or H: a digital level, no pulses
                    self.sim.off(ch)
            elif m["t"] is not None:
                time_ms = int(m["t"])
            elif m["qp"] is not None:
                q = self.sim.get_position_qus(int(m["qp"]))
                out.append(min(255, q // 40))  # pulse width / 10
            elif m["ver"]:
                out += SSC32U_VERSION
            elif m["q"]:
                out += b"+" if self.sim.moving() else b"."
            else:
                self.bad_tokens += 1
        if moves:
            self.sim.ssc_move(moves, time_ms)
        return bytes(out)


class VirtualBoard:
    """One servo controller on a pseudo-terminal, served by a thread.

    `chained` boards (Maestros, told apart by device number) hang on the same line, as in a
    Pololu-protocol daisy chain: every board hears every byte; the `*_raw(name)` views take the
    board's name (default: `board`)."""

    def __init__(self, board: Board, link: str | None = None, seed: int = 0,
                 chained: tuple[Board, ...] = ()):
        if chained and any(b.protocol is Protocol.SSC32U for b in (board, *chained)):
            raise ValueError("an SSC-32U cannot share a line: daisy chains are Maestros")
        self.board = board
        self.link = str(link) if link is not None else None
        self.sims = {b.name: ControllerSim(b, seed + 101 * i)
                     for i, b in enumerate((board, *chained))}
        self.sim = self.sims[board.name]
        self.decoders = [Ssc32uDecoder(sim) if sim.board.protocol is Protocol.SSC32U
                         else MaestroDecoder(sim, sim.board.device) for sim in self.sims.values()]
        self.decoder = self.decoders[0]
        self.bytes_received = 0
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self.port: str | None = None
        self._stop = threading.Event()
        self._unplug_req = threading.Event()
        self._unplugged = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle --------------------------------------------------------------------------
    def start(self) -> "VirtualBoard":
        if self._thread is not None:
            raise RuntimeError(f"virtual board {self.board.name} is already started")
        self._open_pty()
        self._thread = threading.Thread(target=self._serve, name=f"vboard:{self.board.name}",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_pty()

    def unplug(self) -> None:
        """The cable is pulled: the port errors for whoever has it open and disappears."""
        self._unplugged.clear()
        self._unplug_req.set()
        if not self._unplugged.wait(2.0):
            raise RuntimeError(f"virtual board {self.board.name}: unplug not acknowledged")

    def replug(self) -> None:
        """The cable is back: a fresh port, at the same link path."""
        if self._master is not None:
            raise RuntimeError(f"virtual board {self.board.name} is plugged in already")
        self._open_pty()

    def __enter__(self) -> "VirtualBoard":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- views ------------------------------------------------------------------------------
    def _now(self) -> None:
        now = time.monotonic()
        for sim in self.sims.values():
            sim.advance(now)

    def positions_raw(self, name: str | None = None) -> np.ndarray:
        with self._lock:
            self._now()
            return self.sims[name or self.board.name].positions_raw()

    def targets_raw(self, name: str | None = None) -> np.ndarray:
        """What the board was last told, raw units (NaN: off)."""
        with self._lock:
            self._now()
            return self.sims[name or self.board.name].targets_raw()

    def settled(self, tol_raw: float = 2.0) -> bool:
        with self._lock:
            self._now()
            views = [(sim.positions_raw(), sim.targets_raw()) for sim in self.sims.values()]
        return all(bool(np.all(np.abs(pos[~np.isnan(tgt)] - tgt[~np.isnan(tgt)]) <= tol_raw))
                   for pos, tgt in views)

    # -- pty --------------------------------------------------------------------------------
    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: bytes pass untouched
        os.set_blocking(master, False)
        self.port = os.ttyname(slave)
        if self.link:
            tmp = f"{self.link}.tmp{os.getpid()}"
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(self.port, tmp)
            os.replace(tmp, self.link)
        with self._lock:
            self._master, self._slave = master, slave

    def _close_pty(self) -> None:
        with self._lock:
            fds, self._master, self._slave = (self._master, self._slave), None, None
        for fd in fds:
            if fd is not None:
                os.close(fd)
        if self.link and os.path.islink(self.link):
            os.unlink(self.link)

    def _serve(self) -> None:
        while not self._stop.is_set():
            if self._unplug_req.is_set():
                self._unplug_req.clear()
                self._close_pty()
                self._unplugged.set()
            fd = self._master
            data = b""
            if fd is None:
                time.sleep(0.005)
            else:
                ready, _, _ = select.select([fd], [], [], 0.005)
                if ready:
                    try:
                        data = os.read(fd, 4096)
                    except (BlockingIOError, InterruptedError):
                        data = b""
                    except OSError:  # the other side hung up: nothing to read until reopened
                        data = b""
                        time.sleep(0.002)
            now = time.monotonic()
            with self._lock:
                self._now()
                reply = b""
                if data:
                    self.bytes_received += len(data)
                    for sim in self.sims.values():
                        sim.received(now)
                    reply = b"".join(d.feed(data) for d in self.decoders)
            if reply and fd is not None:
                try:
                    os.write(fd, reply)
                except OSError:
                    pass  # nobody is listening on the slave side: the answer is lost, as on a wire


class VirtualHead:
    """Every board of a robot spec, each on its own pseudo-terminal linked at link_dir/<board>."""

    def __init__(self, spec: RobotSpec, link_dir: str | Path, seed: int = 0):
        self.spec = spec
        self.link_dir = Path(link_dir)
        # Boards that share a port in the spec are a daisy chain: one line, linked at the name of
        # its first board. `boards` maps every board name to the VirtualBoard that carries it.
        lines: dict[str, list[Board]] = {}
        for b in spec.boards:
            lines.setdefault(b.port, []).append(b)
        self.boards: dict[str, VirtualBoard] = {}
        self._lines: list[VirtualBoard] = []
        for i, (first, *rest) in enumerate(lines.values()):
            vb = VirtualBoard(first, str(self.link_dir / first.name), seed=seed * 1000 + i,
                              chained=tuple(rest))
            self._lines.append(vb)
            for b in (first, *rest):
                self.boards[b.name] = vb
        self._index = [(m.board, m.channel) for m in spec.motors]

    def start(self) -> "VirtualHead":
        self.link_dir.mkdir(parents=True, exist_ok=True)
        started = []
        try:
            for b in self._lines:
                b.start()
                started.append(b)
        except BaseException:
            for b in started:
                b.stop()
            raise
        return self

    def stop(self) -> None:
        for b in self._lines:
            b.stop()

    @property
    def ports(self) -> dict[str, str]:
        return {name: b.link for name, b in self.boards.items()}

    def motor_positions_raw(self) -> np.ndarray:
        per_board = {name: b.positions_raw(name) for name, b in self.boards.items()}
        return np.array([per_board[name][ch] for name, ch in self._index], dtype=np.float64)

    def motor_targets_raw(self) -> np.ndarray:
        per_board = {name: b.targets_raw(name) for name, b in self.boards.items()}
        return np.array([per_board[name][ch] for name, ch in self._index], dtype=np.float64)

    def settled(self, tol_raw: float = 2.0) -> bool:
        return all(b.settled(tol_raw) for b in self._lines)

    def __enter__(self) -> "VirtualHead":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _serve_head(spec: RobotSpec, link_dir: str, seed: int, positions, targets, ready, stop,
                parent_pid: int) -> None:
    """Child process body: the boards, and a copy of their state in shared memory every 5 ms
    (a 30 fps camera and a 2-raw-unit settle check need no more; each copy advances the sims)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when the boards go
    head = VirtualHead(spec, link_dir, seed=seed).start()
    try:
        ready.put(head.ports)
        while not stop.wait(0.005):
            positions[:] = head.motor_positions_raw()
            targets[:] = head.motor_targets_raw()
            if os.getppid() != parent_pid:  # the twin died without stopping us
                break
    finally:
        head.stop()


class VirtualHeadProcess:
    """A VirtualHead in a process of its own, with the same interface.

    Real servo boards have their own processor: they answer the host within a millisecond however
    busy the camera is. In the twin's process the boards' threads share the interpreter lock with
    the camera renderer, and under load their answers came late enough for actuation to declare the
    boards lost (measured: health answers > 0.5 s with the renderer at 30 fps on a loaded 2-core
    machine). Here the boards run in a spawned process and publish their simulated state to shared
    memory, which the renderer reads without any lock."""

    def __init__(self, spec: RobotSpec, link_dir: str | Path, seed: int = 0,
                 start_timeout: float = 30.0):
        self.spec, self.link_dir, self.seed = spec, Path(link_dir), seed
        self.start_timeout = start_timeout
        self._proc = None
        self._ports: dict[str, str] = {}

    def start(self) -> "VirtualHeadProcess":
        import multiprocessing as mp
        import queue as queue_mod

        ctx = mp.get_context("spawn")  # never fork a process that may hold Zenoh sessions
        n = len(self.spec.motors)
        self._positions = ctx.Array("d", [float("nan")] * n, lock=False)
        self._targets = ctx.Array("d", [float("nan")] * n, lock=False)
        ready, self._stop = ctx.Queue(), ctx.Event()
        self._proc = ctx.Process(target=_serve_head, name="virtual-boards", daemon=True,
                                 args=(self.spec, str(self.link_dir), self.seed, self._positions,
                                       self._targets, ready, self._stop, os.getpid()))
        self._proc.start()
        deadline = time.monotonic() + self.start_timeout
        while True:  # poll, so a child that dies at start is reported at once, not after 30 s
            try:
                self._ports = ready.get(timeout=0.2)
                return self
            except queue_mod.Empty:
                code = self._proc.exitcode
                if code is not None or time.monotonic() > deadline:
                    self.stop()
                    raise RuntimeError(f"the virtual boards did not start (exit code {code}); "
                                       f"is {self.link_dir} writable?") from None

    def stop(self) -> None:
        if self._proc is None:
            return
        self._stop.set()
        self._proc.join(timeout=5)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
            for link in self._ports.values():  # the child's own clean-up never ran
                try:
                    os.unlink(link)
                except OSError:
                    pass
        self._proc = None

    @property
    def ports(self) -> dict[str, str]:
        return dict(self._ports)

    def motor_positions_raw(self) -> np.ndarray:
        return np.frombuffer(self._positions, dtype=np.float64).copy()

    def motor_targets_raw(self) -> np.ndarray:
        return np.frombuffer(self._targets, dtype=np.float64).copy()

    def settled(self, tol_raw: float = 2.0) -> bool:
        pos, tgt = self.motor_positions_raw(), self.motor_targets_raw()
        driven = ~np.isnan(tgt)
        return bool(np.all(np.abs(pos[driven] - tgt[driven]) <= tol_raw))

    def __enter__(self) -> "VirtualHeadProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
