"""The replayer's timing core, free of Zenoh: plays recorded messages through `publish` with
their original spacing scaled by `rate`, in their original order, payloads untouched."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from shared.recording.reader import RecordedMessage


@dataclass
class ReplayStats:
    published: int = 0
    loops_done: int = 0
    max_late_ms: float = 0.0  # worst lateness of a message against its due time
    by_topic: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"published": self.published, "loops_done": self.loops_done,
                "max_late_ms": round(self.max_late_ms, 3), "by_topic": dict(self.by_topic)}


def replay(source: Callable[[], Iterable[RecordedMessage]], publish: Callable[[str, bytes], None],
           *, rate: float = 1.0, loops: int = 1, start_s: float = 0.0,
           stop: threading.Event | None = None, clock: Callable[[], float] = time.monotonic,
           wait: Callable[[float], bool] | None = None) -> ReplayStats:
    """Play `source()` (called once per loop) `loops` times (0 = until `stop`).

    Message i is due at t_start + (log_i - log_first) / rate, where log_first is the first message
    at or after `start_s` seconds into the recording. `wait(seconds)` sleeps and returns True when
    the replay should stop (default: `stop.wait`)."""
    stop = stop or threading.Event()
    wait = wait or stop.wait
    stats = ReplayStats()
    while loops == 0 or stats.loops_done < loops:
        recording_start = ref_log = None
        t_start = 0.0
        for msg in source():
            if stop.is_set():
                return stats
            if recording_start is None:
                recording_start = msg.log_time_ns
            if msg.log_time_ns - recording_start < start_s * 1e9:
                continue
            if ref_log is None:
                ref_log, t_start = msg.log_time_ns, clock()
            if rate > 0:
                due = t_start + (msg.log_time_ns - ref_log) / 1e9 / rate
                delay = due - clock()
                if delay > 0 and wait(delay):
                    return stats
                stats.max_late_ms = max(stats.max_late_ms, (clock() - due) * 1e3)
            publish(msg.topic, msg.data)
            stats.published += 1
            stats.by_topic[msg.topic] = stats.by_topic.get(msg.topic, 0) + 1
        stats.loops_done += 1
        if recording_start is None:  # an empty recording would spin forever with --loop
            break
    return stats
