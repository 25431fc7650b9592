"""A drift-free fixed-rate ticker: tick n is due at t0 + n * period, whatever the work took.

`sleep(period)` in a loop drifts by the work time every tick; here lateness never accumulates. A
tick that falls more than one period behind is skipped (counted as missed) rather than run in a
burst, so the servos never see a catch-up stampede.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Callable

import numpy as np


class Ticker:
    def __init__(self, rate_hz: float, spin_s: float = 0.0003,
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, history: int = 3000):
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self.spin_s = spin_s  # the last stretch is spun, not slept: sleep wakes late by ~0.1 ms
        self.clock, self.sleep = clock, sleep
        self.t0: float | None = None
        self.n = 0  # index of the next tick
        self.missed = 0
        self.ticks = 0
        self.starts: deque[float] = deque(maxlen=history + 1)  # actual start times (s)

    def wait(self) -> float:
        """Block until the next tick is due; return its scheduled time."""
        now = self.clock()
        if self.t0 is None:
            self.t0 = now
        due = self.t0 + self.n * self.period
        if now - due >= self.period:  # more than a whole tick late: skip to the current slot
            behind = int((now - due) // self.period)
            self.missed += behind
            self.n += behind
            due = self.t0 + self.n * self.period
        while True:
            left = due - self.clock()
            if left <= 0:
                break
            if left > self.spin_s:
                self.sleep(left - self.spin_s)
        start = self.clock()
        if start - due >= self.period:  # woke so late that this tick ran in the next one's slot
            self.missed += 1
        self.n += 1
        self.ticks += 1
        self.starts.append(start)
        return due

    def jitter_ms(self) -> dict:
        """Tick-period jitter |period_i - period| over the kept history, in ms."""
        starts = np.asarray(list(self.starts))  # a copy: the loop keeps appending
        if starts.size < 3:
            return {"jitter_p50_ms": None, "jitter_p99_ms": None, "jitter_max_ms": None,
                    "periods": int(max(0, starts.size - 1))}
        dev = np.abs(np.diff(starts) - self.period) * 1000.0
        return {"jitter_p50_ms": float(np.percentile(dev, 50)),
                "jitter_p99_ms": float(np.percentile(dev, 99)),
                "jitter_max_ms": float(dev.max()), "periods": int(dev.size)}
