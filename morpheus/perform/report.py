"""What a performance measured: per-stage latency, frames dropped, servo commands per tick."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from morpheus.perform.session import Session
from shared.robot_spec import RobotSpec


def stats_ms(values_ns: list[float]) -> dict:
    if not values_ns:
        return {"n": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
    v = np.asarray(values_ns, np.float64) / 1e6
    return {"n": int(v.size), "p50_ms": round(float(np.percentile(v, 50)), 3),
            "p99_ms": round(float(np.percentile(v, 99)), 3), "max_ms": round(float(v.max()), 3)}


def stage_latencies(s: Session, utterance_id: str) -> dict:
    """Latency of each stage, from the stamps each message carries (one host's clock)."""
    utt = next((u.msg for u in s.utterances if u.msg.utterance_id == utterance_id), None)
    bs = {b.msg.frame_index: b.msg for b in s.blendshapes}
    mo = {f.msg.frame_index: f.msg for f in s.motors}
    out: dict = {}
    if utt is not None and bs:
        out["audio2bs_first_frame"] = stats_ms([min(b.stamp_ns for b in bs.values()) - utt.stamp_ns])
    # Motor frames carry their blendshape frame's source stamp, so the inverse stage is measured
    # by when the recorder received each (one clock, one process).
    bs_rx = {b.msg.frame_index: b.log_ns for b in s.blendshapes}
    mo_rx = {f.msg.frame_index: f.log_ns for f in s.motors}
    out["inverse_per_frame"] = stats_ms([mo_rx[k] - bs_rx[k] for k in mo_rx if k in bs_rx])
    # Actuation: from a motor frame being both received and due to the first tick that plays it.
    ticks = [x.msg for x in s.servo if x.msg.utterance_id == utterance_id]
    lags = []
    if ticks and mo:
        times = np.array([t.frame_time_s for t in ticks])
        stamps = np.array([t.stamp_ns for t in ticks])
        for k, f in mo.items():
            due = f.t0_ns + int(k / f.fps * 1e9)
            i = int(np.searchsorted(times, k / f.fps - 1e-6))
            if i < len(ticks):
                lags.append(stamps[i] - max(due, f.stamp_ns))
    out["actuation_play"] = stats_ms(lags)
    out["vision_per_frame"] = stats_ms([x.msg.stamp_ns - x.msg.frame_stamp_ns for x in s.landmarks
                                        if x.msg.frame_stamp_ns])
    if utt is not None and ticks:
        out["first_servo_command_ms"] = round((ticks[0].stamp_ns - utt.stamp_ns) / 1e6, 3)
    return out


def dropped_frames(s: Session, utterance_id: str, duration_s: float, fps: float = 30.0) -> dict:
    expected = int(math.ceil(duration_s * fps))
    bs = {b.msg.frame_index for b in s.blendshapes if b.msg.utterance_id == utterance_id}
    mo = {f.msg.frame_index for f in s.motors if f.msg.utterance_id == utterance_id}
    cams = [c.msg.seq for c in s.camera]
    cam_gaps = int(sum(max(0, b - a - 1) for a, b in zip(cams, cams[1:])))
    return {"blendshape_frames_expected": expected, "blendshape_frames": len(bs),
            "motor_frames": len(mo), "motor_frames_missing": len(bs - mo),
            "camera_frames": len(cams), "camera_frames_missing": cam_gaps,
            "landmark_frames": len(s.landmarks),
            "landmark_frames_without_face": sum(1 for x in s.landmarks if not x.msg.face_present)}


def write_motors_csv(s: Session, spec: RobotSpec, path: str | Path) -> Path:
    """One row per actuation tick: what was actually sent, raw units per motor."""
    path = Path(path)
    ids = list(spec.motor_ids)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tick", "stamp_ns", "mode", "utterance_id", "frame_time_s",
                    *[f"m{i}" for i in ids]])
        for x in s.servo:
            st = x.msg
            raw = dict(zip(st.motor_ids.tolist(), st.raw.tolist()))
            w.writerow([st.tick, st.stamp_ns, st.mode, st.utterance_id, f"{st.frame_time_s:.4f}",
                        *[f"{raw[i]:.1f}" if i in raw else "" for i in ids]])
    return path
