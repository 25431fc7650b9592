"""The actuation core: frames, face positions and e-stops in; raw targets per motor out, per tick.

Pure and single-threaded: the service feeds it from its subscription threads through a lock and
calls `tick(now_ns)` at 50 Hz. What `tick` returns is what the boards are sent.

Order of precedence each tick: start pose < idle life (gaze, neck, blinks) < frames (queued
utterance, interpolated; or live, latest-wins) < watchdog (ease to the start pose) < e-stop.
Soft limits clip every target; the limiter enforces speed and acceleration on what is sent.
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass

import numpy as np

from services.actuation.config import ActuationConfig
from services.actuation.life import Life
from services.actuation.motion import NS, Limiter, Timeline, check_frame, soft_limits
from shared.messages import Estop, FacePosition, MotorFrame
from shared.robot_spec import RobotSpec, Role

log = logging.getLogger("morpheus.actuation.core")


@dataclass
class TickOut:
    raw: np.ndarray  # (M,) raw units in spec.motor_ids order: what to send
    mode: str  # running, watchdog, estop or cut (board states are added by the service)
    utterance_id: str = ""
    frame_time_s: float = 0.0


class ActuationCore:
    def __init__(self, spec: RobotSpec, cfg: ActuationConfig):
        self.spec, self.cfg = spec, cfg
        self.ids = spec.motor_ids
        self.index = {mid: i for i, mid in enumerate(self.ids)}
        self.known = np.array(self.ids)
        self.start_norm = spec.start_norm()
        self.start_raw = np.array([m.start for m in spec.motors], dtype=np.float64)
        self.lo, self.hi = soft_limits(spec, cfg.soft_margin_raw)
        # Motor.denormalize, vectorized for the 50 Hz path (spec.to_raw looks motors up one by one).
        self.lower = np.array([m.lower for m in spec.motors], dtype=np.float64)
        self.span = np.array([m.upper - m.lower for m in spec.motors], dtype=np.float64)
        speeds = {m.id: cfg.max_speed_raw_s for m in spec.motors}
        speeds.update({k: v for k, v in cfg.speed_limit_ids().items() if k in self.index})
        self.limiter = Limiter(self.start_raw, np.array([speeds[i] for i in self.ids]),
                               cfg.max_accel_raw_s2, self.lo, self.hi)
        self.life = Life(spec, cfg, speeds)
        self.tongue = np.array([m.role is Role.TONGUE for m in spec.motors])
        self.timeline = Timeline(cfg.max_utterances, cfg.max_queue_frames)
        self.held: dict[int, float] = {}  # last good frame target per motor (normalized)
        self.live: MotorFrame | None = None  # newest live frame not yet applied
        self.live_utterance = ""  # id of the live stream being played, while it is fresh
        self.live_stamp = -1
        self.last_fresh_ns: int | None = None
        self.estop: Estop | None = None
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        self.dt = 1.0 / cfg.rate_hz
        self.lag_ns = int(cfg.servo_lag_s * NS)
        self.watchdog_ns = int(cfg.watchdog_s * NS)
        self._watchdog_speed = np.full(len(self.ids), float(cfg.watchdog_speed_raw_s))
        self._life_paced: set[int] = set()  # motors life moved and no frame has commanded since

    # -- inputs -------------------------------------------------------------------------------
    def on_motor_frame(self, frame: MotorFrame, now_ns: int) -> str | None:
        """Queue or apply one frame; returns the rejection reason, or None when accepted."""
        play_ns = now_ns + self.lag_ns
        due = None if frame.live else self.timeline.due_for(frame)
        reason = check_frame(frame, self.known, now_ns, play_ns, due, self.cfg.stale_s,
                             self.cfg.live_stale_s)
        if reason is None:
            if frame.live:
                if frame.stamp_ns >= self.live_stamp:  # latest wins; an older one is dropped
                    self.live, self.live_stamp = frame, frame.stamp_ns
            elif not self.timeline.add(frame, now_ns, self.cfg.start_lead_s):
                reason = "queue_full"
        if reason is not None:
            self.rejected[reason] += 1
            return reason
        self.accepted += 1
        return None

    def on_face(self, face: FacePosition, now_ns: int) -> None:
        self.life.on_face(face, now_ns / NS)

    def on_estop(self, msg: Estop) -> None:
        if msg.stop:
            self.estop = msg
            # What was queued before the stop must not resume part-way on release: after it the
            # head eases to its start pose until fresh frames arrive.
            self.timeline.utterances.clear()
            self.live, self.live_utterance = None, ""
            self.held.clear()
            log.warning("e-stop from %r (%s)%s", msg.source, msg.reason or "no reason",
                        ": pulses cut" if msg.cut_pulses else ": holding")
        elif self.estop is not None:
            log.info("e-stop released by %r", msg.source)
            self.estop = None

    def hold_motors(self, mask: np.ndarray, raw: np.ndarray) -> None:
        """Motors whose board (re)started: they are at `raw` now and ramp from there."""
        self.limiter.reset(mask, np.clip(raw, self.lo, self.hi))

    # -- the tick -----------------------------------------------------------------------------
    def tick(self, now_ns: int) -> TickOut:
        if self.estop is not None:
            self.limiter.hold()  # hold within this tick: no further motion, no ramp-down
            return TickOut(self.limiter.pos.copy(), "cut" if self.estop.cut_pulses else "estop")

        play_ns = now_ns + self.lag_ns
        utterance_id, frame_time = "", 0.0
        played = self.timeline.play(play_ns, grace_ns=int(2 * self.dt * NS))
        if played is not None:
            u, values = played
            self.held.update(values)
            self.last_fresh_ns = now_ns
            utterance_id, frame_time = u.utterance_id, (play_ns - u.t0_ns) / NS
        if self.live is not None:
            f, self.live = self.live, None
            self.held.update({int(i): float(v) for i, v in zip(f.motor_ids, f.targets)})
            self.last_fresh_ns = now_ns
            self.live_utterance = f.utterance_id
            utterance_id = utterance_id or f.utterance_id

        fresh = (self.last_fresh_ns is not None
                 and now_ns - self.last_fresh_ns <= self.watchdog_ns)
        if not utterance_id and fresh and self.live_utterance:
            # 30 fps live frames into 50 Hz ticks: the ticks between two frames still play the
            # stream, so they carry its id (the recording and perform count them).
            utterance_id = self.live_utterance
        if not fresh:
            self.live_utterance = ""
        if not fresh and self.held:
            log.info("watchdog: no fresh frame for %.2f s, easing to the start pose",
                     self.cfg.watchdog_s)
            self.held.clear()
        # Blinks only while nothing plays: frames (which may command the eyelids) are not fresh.
        life = self.life.update(now_ns / NS, self.dt, blinks_allowed=not fresh)
        # A motor life moved keeps life's pace until frames command it again: the lids a blink
        # closed reopen at their speed limit. (They came home at the watchdog's ease instead,
        # 590 raw at 600 raw/s: every idle blink held the eyes shut for ~1 s, and a performance
        # starting then was scored against a closed-eyed rest; issue 11's loop runs that had it
        # closed 0.22-0.24 where the others closed 0.27-0.29.)
        self._life_paced.update(life)
        self._life_paced.difference_update(self.held)

        norm = self.start_norm.copy()
        for mid, v in life.items():
            norm[self.index[mid]] = v
        for mid, v in self.held.items():
            norm[self.index[mid]] = v
        norm[self.tongue] = self.start_norm[self.tongue]  # unused by the pipeline: held at start
        target = np.clip(self.lower + np.clip(norm, 0.0, 1.0) * self.span, self.lo, self.hi)
        if fresh:
            raw = self.limiter.step(target, self.dt)
            mode = "running"
        else:
            # Ease home slowly, except the life motors (eyes, neck, lids) at their own pace.
            speed = self._watchdog_speed.copy()
            for mid in self._life_paced:
                speed[self.index[mid]] = np.inf
            raw = self.limiter.step(target, self.dt, speed)
            mode = "watchdog"
        return TickOut(raw, mode, utterance_id, frame_time)

    def status(self) -> dict:
        return {"accepted": self.accepted, "rejected_by_reason": dict(self.rejected),
                "utterances_queued": len(self.timeline.utterances),
                "estop": self.estop is not None}
