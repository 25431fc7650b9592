"""Board links: connect, power-up, health checks, loss detection and reconnect with backoff.

Each board has a `BoardLink`. Opening a port and waiting for a board's first answer can block, so
that happens in the link's own connector thread; the 50 Hz loop only ever writes frames and reads
answers that have already arrived (`send` never blocks on a missing board).

States: disconnected -> waiting (port open, asking) -> startup (answered; holding the start pose)
-> running; any error -> disconnected, retried with a doubling backoff.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Mapping

from services.actuation.driver import BoardLost, ServoDriver
from shared.robot_spec import Board

log = logging.getLogger("morpheus.actuation.supervisor")

DISCONNECTED, WAITING, STARTUP, RUNNING = "disconnected", "waiting", "startup", "running"


class BoardLink:
    def __init__(self, board: Board, channels: list[int], open_driver: Callable[[Board],
                 ServoDriver], *, startup_hold_s: float, health_period_s: float,
                 health_answer_s: float, reconnect_min_s: float, reconnect_max_s: float,
                 clock: Callable[[], float] = time.monotonic):
        self.board, self.channels, self.open_driver = board, channels, open_driver
        self.startup_hold_s, self.health_period_s = startup_hold_s, health_period_s
        self.health_answer_s = health_answer_s
        self.backoff_min, self.backoff_max = reconnect_min_s, reconnect_max_s
        self.clock = clock
        self._lock = threading.Lock()
        self._driver: ServoDriver | None = None
        # Connected by the connector, not yet taken by the loop: (driver, positions it holds).
        self._ready: tuple[ServoDriver, dict[int, float]] | None = None
        self.state = WAITING
        self.connects = 0
        self.losses = 0
        self.bytes_sent = 0
        self.frames_sent = 0
        self.last_error = ""
        self._startup_until = 0.0
        self._next_health = 0.0
        self._health_sent_at: float | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._connector, daemon=True,
                                        name=f"connect:{board.name}")

    # -- connector thread ---------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=3.0)
        with self._lock:
            for d in (self._driver, self._ready[0] if self._ready else None):
                if d is not None:
                    d.close()
            self._driver = self._ready = None

    def _connector(self) -> None:
        backoff = self.backoff_min
        while not self._stop.is_set():
            with self._lock:
                need = self._driver is None and self._ready is None
            if not need:
                self._wake.wait(0.5)
                self._wake.clear()
                backoff = self.backoff_min
                continue
            driver = None
            try:
                driver = self.open_driver(self.board)
                driver.ping()  # power-up: no motion until the board answers
                driver.configure(self.channels)
                holding = driver.read_positions(self.channels)
            except BoardLost as e:
                if driver is not None:
                    driver.close()
                if str(e) != self.last_error:
                    log.warning("%s; retrying every %.1f s at most", e, self.backoff_max)
                self.last_error = str(e)
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.backoff_max)
                continue
            with self._lock:
                self._ready = (driver, holding)
            log.info("board %s answered on %s%s", self.board.name, self.board.port,
                     f"; still pulsing {len(holding)} channels: resuming from there" if holding
                     else "")

    # -- called by the loop -------------------------------------------------------------------
    def poll(self) -> dict[int, float] | None:
        """Advance the state. When the board has just (re)connected, return {channel: raw} of
        the channels it is still pulsing (its motors resume from there, the rest from the start
        pose); otherwise None."""
        now = self.clock()
        with self._lock:
            ready, self._ready = self._ready, None
        if ready is not None:
            self._driver, holding = ready
            self.connects += 1
            self.state = STARTUP
            self._startup_until = now + self.startup_hold_s
            self._next_health = now + self.health_period_s
            self._health_sent_at = None
            return holding
        if self._driver is None:
            return None
        if self.state == STARTUP and now >= self._startup_until:
            self.state = RUNNING
        try:
            if self._health_sent_at is not None:
                if self._driver.poll_health():
                    self._health_sent_at = None
                elif now - self._health_sent_at > self.health_answer_s:
                    raise BoardLost(f"board {self.board.name} stopped answering health queries")
            elif now >= self._next_health and self._driver.start_health_check():
                self._health_sent_at = now  # (a busy shared line: try again next tick)
                self._next_health = now + self.health_period_s
        except BoardLost as e:
            self._lose(e)
        return None

    @property
    def connected(self) -> bool:
        return self._driver is not None and self.state in (STARTUP, RUNNING)

    def send(self, raw_by_channel: Mapping[int, float]) -> None:
        self._do(lambda d: d.send(raw_by_channel))

    def send_off(self) -> None:
        self._do(lambda d: d.send_off(self.channels))

    def _do(self, what: Callable[[ServoDriver], int]) -> None:
        if self._driver is None:
            return
        try:
            self.bytes_sent += what(self._driver)
            self.frames_sent += 1
        except BoardLost as e:
            self._lose(e)

    def _lose(self, e: BoardLost) -> None:
        log.warning("%s: board %s lost; reconnecting", e, self.board.name)
        self.losses += 1
        self.last_error = str(e)
        driver, self._driver = self._driver, None
        self.state = DISCONNECTED
        if driver is not None:
            driver.close()
        self._wake.set()

    def status(self) -> dict:
        return {"state": self.state, "port": self.board.port, "connects": self.connects,
                "losses": self.losses, "bytes_sent": self.bytes_sent,
                "frames_sent": self.frames_sent,
                "bytes_per_frame": (self.bytes_sent / self.frames_sent
                                    if self.frames_sent else None),
                "last_error": self.last_error}
