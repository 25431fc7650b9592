"""Motor babbling: the plan's order under the actuation limits, and the collector that turns
(command, landmarks) pairs into a `BabbleDataset`. No Zenoh here (see services.babble.service).
The plan itself (`make_plan`) is shared.babble_plan's, re-exported here.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.babble_dataset import BabbleDataset
from shared.babble_plan import BabblePlan, PlanMix, make_plan, sweep_values
from shared.face_regions import interpupillary_px
from shared.messages import NUM_LANDMARKS, Landmarks
from shared.robot_spec import RobotSpec

__all__ = ["BabblePlan", "Collector", "MotionLimits", "PlanMix", "make_plan", "move_seconds",
           "order_nearest", "sweep_values", "travel_seconds"]


@dataclass(frozen=True)
class MotionLimits:
    """The speed and acceleration limits actuation ramps each motor with (raw units/s, /s^2):
    what a move between two poses costs in time. Defaults are actuation's ([actuation]
    max_speed_raw_s, max_accel_raw_s2, speed_limits); a run reads them from actuation's status."""
    speed_raw_s: float = 4000.0
    accel_raw_s2: float = 60000.0
    per_motor_speed: tuple[tuple[int, float], ...] = ()

    def speeds(self, motor_ids) -> np.ndarray:
        over = dict(self.per_motor_speed)
        return np.array([min(over.get(int(i), self.speed_raw_s), self.speed_raw_s)
                         for i in motor_ids])


def move_seconds(d_raw: np.ndarray, speed: np.ndarray, accel: float) -> np.ndarray:
    """Time of a rest-to-rest move of `d_raw` under a trapezoidal ramp; (..., M) -> (...) : the
    slowest motor sets the time, since a pose counts as reached when every motor is there."""
    d = np.abs(d_raw)
    short = d <= speed ** 2 / accel  # never reaches full speed: a triangle profile
    t = np.where(short, 2.0 * np.sqrt(d / accel), d / speed + speed / accel)
    return t.max(axis=-1)


def order_nearest(plan: BabblePlan, spec: RobotSpec, limits: MotionLimits = MotionLimits(),
                  start: np.ndarray | None = None) -> BabblePlan:
    """The same poses, visited greedily quickest-move-first under the speed and acceleration
    limits (the slowest motor's ramp time, which is what a speed-limited head waits for), from
    `start` (normalized; the rest pose by default); the neutral repeats keep their places."""
    span = np.array([abs(spec.motor(i).upper - spec.motor(i).lower) for i in plan.motor_ids])
    speed = limits.speeds(plan.motor_ids)
    neutral = plan.kinds == "neutral"
    slots = np.flatnonzero(~neutral)
    pts = plan.commands[slots] * span
    left = np.ones(len(slots), bool)
    cur = (spec.start_norm(plan.motor_ids) if start is None else np.asarray(start)) * span
    order = []
    for _ in range(len(slots)):
        t = move_seconds(pts - cur, speed, limits.accel_raw_s2)
        t[~left] = np.inf
        k = int(np.argmin(t))
        order.append(k)
        left[k] = False
        cur = pts[k]
    cmds, kinds = plan.commands.copy(), plan.kinds.copy()
    cmds[slots] = plan.commands[slots][order]
    kinds[slots] = plan.kinds[slots][order]
    return BabblePlan(plan.motor_ids, cmds, kinds, plan.seed)


def travel_seconds(plan: BabblePlan, spec: RobotSpec, limits: MotionLimits = MotionLimits()
                   ) -> float:
    """The ramp time of visiting the plan's poses in order, from the rest pose."""
    span = np.array([abs(spec.motor(i).upper - spec.motor(i).lower) for i in plan.motor_ids])
    pts = np.vstack([spec.start_norm(plan.motor_ids), plan.commands]) * span
    return float(move_seconds(np.diff(pts, axis=0), limits.speeds(plan.motor_ids),
                              limits.accel_raw_s2).sum())


def _quantize(a: np.ndarray, step: float = 1 / 64) -> np.ndarray:
    return (np.round(np.asarray(a, np.float64) / step) * step).astype(np.float32)


@dataclass
class Collector:
    """Accumulates (command, landmarks) pairs and builds the dataset at the end."""
    spec: RobotSpec
    plan: BabblePlan
    ipd_mm: float  # the head's interpupillary distance: the camera calibration
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        n = len(self.plan)
        self.landmarks_px = np.full((n, NUM_LANDMARKS, 2), np.nan, np.float32)
        self.landmarks_z = np.full((n, NUM_LANDMARKS), np.nan, np.float32)
        self.face_present = np.zeros(n, bool)
        self.done = np.zeros(n, bool)
        self.image_size: tuple[int, int] | None = None

    def extend(self, batch: BabblePlan) -> int:
        """Append a batch of poses to collect (a plan source's next batch); returns the index
        of its first pose."""
        if tuple(batch.motor_ids) != tuple(self.plan.motor_ids):
            raise ValueError(f"batch drives motors {batch.motor_ids}, the run "
                             f"{self.plan.motor_ids}")
        first, n = len(self.plan), len(batch)
        self.plan = BabblePlan(self.plan.motor_ids, np.vstack([self.plan.commands,
                                                               batch.commands]),
                               np.concatenate([self.plan.kinds, batch.kinds]), self.plan.seed)
        self.landmarks_px = np.concatenate(
            [self.landmarks_px, np.full((n, NUM_LANDMARKS, 2), np.nan, np.float32)])
        self.landmarks_z = np.concatenate(
            [self.landmarks_z, np.full((n, NUM_LANDMARKS), np.nan, np.float32)])
        self.face_present = np.concatenate([self.face_present, np.zeros(n, bool)])
        self.done = np.concatenate([self.done, np.zeros(n, bool)])
        return first

    def add(self, i: int, lm: Landmarks) -> None:
        self.done[i] = True
        self.image_size = (lm.width, lm.height)
        if lm.face_present:
            self.face_present[i] = True
            # Kept to 1/64 px (~0.01 mm, far below the detector's noise): the dataset compresses
            # to well under half its size.
            self.landmarks_px[i] = _quantize(lm.xy_px)
            self.landmarks_z[i] = _quantize(lm.xyz_norm[:, 2] * lm.width)  # z in width units

    def mm_per_px(self) -> float:
        sel = (self.plan.kinds == "neutral") & self.face_present
        if not sel.any():
            raise RuntimeError("no neutral sample had a face: the camera calibration needs the "
                               "rest face in view; check the camera and lighting and babble again")
        ipd = np.median([interpupillary_px(x) for x in self.landmarks_px[sel]])
        return float(self.ipd_mm / ipd)

    def dataset(self) -> BabbleDataset:
        idx = np.flatnonzero(self.done)
        if self.image_size is None:
            raise RuntimeError("no landmarks were collected")
        return BabbleDataset(
            motor_ids=np.array(self.plan.motor_ids, np.int32),
            commands=self.plan.commands[idx].astype(np.float32),
            landmarks_px=self.landmarks_px[idx], landmarks_z=self.landmarks_z[idx],
            face_present=self.face_present[idx], kinds=self.plan.kinds[idx],
            mm_per_px=self.mm_per_px(), image_size=self.image_size, robot_id=self.spec.robot_id,
            spec_hash=self.spec.spec_hash, seed=self.plan.seed,
            meta={"ipd_mm": self.ipd_mm, **self.meta})
