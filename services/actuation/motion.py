"""Pure motion logic of the 50 Hz loop: frame checks, utterance timelines, limits.

Nothing here touches Zenoh, serial ports or the clock: every function takes the time it needs.
"""
from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from shared.messages import MotorFrame
from shared.robot_spec import RobotSpec

NS = 1_000_000_000


def check_frame(frame: MotorFrame, known_ids: np.ndarray, now_ns: int, play_ns: int,
                due_ns: int | None, stale_s: float, live_stale_s: float) -> str | None:
    """The reason to reject a frame (wrong_length, nan, out_of_range, unknown_motor, stale), or
    None if it is good.

    `due_ns` is when a queued frame is due on its timeline (None for live frames and for the
    first frame of an utterance that has no t0 yet)."""
    ids = np.asarray(frame.motor_ids)
    targets = np.asarray(frame.targets, dtype=np.float64)
    if ids.ndim != 1 or targets.ndim != 1 or ids.size == 0 or ids.size != targets.size:
        return "wrong_length"
    if not np.all(np.isfinite(targets)):
        return "nan"
    if np.any(targets < 0.0) or np.any(targets > 1.0):
        return "out_of_range"
    if not np.all(np.isin(ids, known_ids)):
        return "unknown_motor"
    if frame.live:
        if now_ns - frame.stamp_ns > live_stale_s * NS:
            return "stale"
    elif due_ns is not None and due_ns < play_ns - stale_s * NS:
        return "stale"
    return None


def frame_due_ns(t0_ns: int, frame_index: int, fps: float) -> int:
    return t0_ns + int(round(frame_index * NS / fps))


@dataclass
class Utterance:
    """The queued future frames of one utterance, ordered by due time."""
    utterance_id: str
    t0_ns: int
    fps: float
    due: list[int] = field(default_factory=list)
    frames: list[dict[int, float]] = field(default_factory=list)
    final_due: int | None = None  # due time of the frame marked final, once it has arrived

    def add(self, due_ns: int, values: dict[int, float], final: bool) -> None:
        i = bisect.bisect_left(self.due, due_ns)
        if i < len(self.due) and self.due[i] == due_ns:  # a repeat replaces the frame
            self.frames[i] = values
        else:
            self.due.insert(i, due_ns)
            self.frames.insert(i, values)
        if final:
            self.final_due = due_ns

    @property
    def first_due(self) -> int:
        return self.due[0]

    def sample(self, t_ns: int) -> dict[int, float] | None:
        """Linear interpolation between the frames around `t_ns` (30 fps -> 50 Hz), holding the
        last frame past the end; None before the first frame."""
        if not self.due or t_ns < self.due[0]:
            return None
        i = bisect.bisect_right(self.due, t_ns) - 1
        a = self.frames[i]
        if i + 1 >= len(self.due):
            return dict(a)
        b, da, db = self.frames[i + 1], self.due[i], self.due[i + 1]
        w = (t_ns - da) / (db - da)
        out = dict(a)
        for mid, vb in b.items():
            va = a.get(mid)
            out[mid] = vb if va is None else va + w * (vb - va)
        return out

    def prune(self, t_ns: int) -> None:
        """Forget frames that can no longer matter (keep the one bracketing `t_ns`)."""
        i = bisect.bisect_right(self.due, t_ns) - 1
        if i > 0:
            del self.due[:i]
            del self.frames[:i]

    def finished(self, t_ns: int, grace_ns: int) -> bool:
        if self.final_due is not None:
            return t_ns > self.final_due + grace_ns
        return bool(self.due) and t_ns > self.due[-1] + 10 * grace_ns  # the sender went away


class Timeline:
    """Per-utterance queues; the newest utterance that has started is the one that plays."""

    def __init__(self, max_utterances: int, max_frames: int):
        self.max_utterances, self.max_frames = max_utterances, max_frames
        self.utterances: dict[str, Utterance] = {}

    def due_for(self, frame: MotorFrame) -> int | None:
        u = self.utterances.get(frame.utterance_id)
        t0 = frame.t0_ns or (u.t0_ns if u else 0)
        return frame_due_ns(t0, frame.frame_index, frame.fps) if t0 else None

    def add(self, frame: MotorFrame, now_ns: int, start_lead_s: float) -> bool:
        """Queue a checked frame; False when the queues are full."""
        u = self.utterances.get(frame.utterance_id)
        if u is None:
            if len(self.utterances) >= self.max_utterances:
                return False
            t0 = frame.t0_ns or (now_ns + int(start_lead_s * NS)
                                 - int(round(frame.frame_index * NS / frame.fps)))
            u = self.utterances[frame.utterance_id] = Utterance(frame.utterance_id, t0, frame.fps)
        if len(u.due) >= self.max_frames:
            return False
        values = {int(i): float(v) for i, v in zip(frame.motor_ids, frame.targets)}
        u.add(frame_due_ns(u.t0_ns, frame.frame_index, u.fps), values, frame.final)
        return True

    def play(self, t_ns: int, grace_ns: int) -> tuple[Utterance, dict[int, float]] | None:
        """The values due at `t_ns`, from the newest started utterance."""
        for uid in [uid for uid, u in self.utterances.items() if u.finished(t_ns, grace_ns)]:
            del self.utterances[uid]
        started = [u for u in self.utterances.values() if u.due and u.first_due <= t_ns]
        if not started:
            return None
        u = max(started, key=lambda x: x.first_due)
        for other in started:  # an older utterance is over once a newer one has begun
            if other is not u:
                del self.utterances[other.utterance_id]
        values = u.sample(t_ns)
        u.prune(t_ns)
        return (u, values) if values is not None else None


class Limiter:
    """Per-motor speed and acceleration limits in raw units, braking in time to stop at the
    target (a target moved inside the stopping distance is overshot and returned to, within the
    limits); `lo`/`hi` are hard walls.

    `step(target, dt, speed)` moves `pos` toward `target`; the state is what was actually sent."""

    def __init__(self, start_raw: np.ndarray, max_speed: np.ndarray, max_accel: float,
                 lo: np.ndarray | None = None, hi: np.ndarray | None = None):
        self.lo, self.hi = lo, hi
        self.pos = np.asarray(start_raw, dtype=np.float64).copy()
        self.vel = np.zeros_like(self.pos)
        self.max_speed = np.asarray(max_speed, dtype=np.float64)
        self.max_accel = float(max_accel)

    def reset(self, mask: np.ndarray, raw: np.ndarray) -> None:
        self.pos[mask] = raw[mask]
        self.vel[mask] = 0.0

    def hold(self) -> None:
        self.vel[:] = 0.0

    def step(self, target: np.ndarray, dt: float, speed: np.ndarray | None = None) -> np.ndarray:
        vmax = self.max_speed if speed is None else np.minimum(self.max_speed, speed)
        a = self.max_accel
        if self.lo is not None:  # plan to stop at the wall, not to hit it
            target = np.clip(target, self.lo, self.hi)
        d = target - self.pos
        # The fastest speed from which discrete steps of a*dt deceleration still stop at the
        # target (v^2/2a + v*dt/2 <= |d|), planned with 80% of `a` so the last, clamped step
        # stays within the limit too; and no faster than vmax.
        ab = 0.8 * a
        v_stop = ab * (np.sqrt(dt * dt / 4.0 + 2.0 * np.abs(d) / ab) - dt / 2.0)
        want = np.sign(d) * np.minimum(np.minimum(vmax, v_stop), np.abs(d) / dt)
        v = np.clip(want, self.vel - a * dt, self.vel + a * dt)
        new = self.pos + v * dt
        if self.lo is not None:  # the soft limits are a wall, whatever the dynamics say
            hit = (new < self.lo) | (new > self.hi)
            new = np.clip(new, self.lo, self.hi)
            v = np.where(hit, 0.0, v)
        self.pos, self.vel = new, v
        return self.pos.copy()


def soft_limits(spec: RobotSpec, margin_raw: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-motor (low, high) raw limits in spec.motor_ids order, `margin_raw` inside the range
    (a range that runs downwards is handled by taking min/max)."""
    lo = np.array([m.raw_low for m in spec.motors], dtype=np.float64)
    hi = np.array([m.raw_high for m in spec.motors], dtype=np.float64)
    margin = np.minimum(margin_raw, (hi - lo) / 2.0)
    return lo + margin, hi - margin

