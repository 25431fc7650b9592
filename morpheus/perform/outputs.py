"""The files a performance leaves: performance.mp4, motors.csv, report.json, summary.txt."""
from __future__ import annotations

import json
import time
import wave
from pathlib import Path

import numpy as np

from morpheus.perform.head_check import HeadCheck, check_head
from morpheus.perform.report import dropped_frames, stage_latencies, write_motors_csv
from morpheus.perform.session import Session, blendshape_matrix
from shared.face_regions import REPORT_REGIONS, region_errors_mm
from shared.robot_spec import RobotSpec
from shared.speech import FPS

# What one performance leaves in its folder (the recorder's session.mcap, then write_outputs').
PERFORMANCE_FILES = ("session.mcap", "speech.wav", "motors.csv", "performance.mp4", "report.json",
                     "summary.txt")


def keep_earlier_performance(out: Path) -> Path | None:
    """Move a performance already in `out` into out/earlier/<when it was recorded, UTC>/ and
    return where; None when there is none. The recorder never writes over a recording, so a
    second `make demo` into the same folder failed; this keeps the first and lets the second run.
    Only the performance's own files move (`out` may hold other things)."""
    out = Path(out)
    mcap = out / "session.mcap"
    if not mcap.exists():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(mcap.stat().st_mtime))
    dest, n = out / "earlier" / stamp, 1
    while dest.exists():  # two performances within one second
        dest, n = out / "earlier" / f"{stamp}-{n}", n + 1
    dest.mkdir(parents=True)
    for name in PERFORMANCE_FILES:
        if (out / name).exists():
            (out / name).rename(dest / name)
    return dest


def write_wav(path: Path, pcm: np.ndarray, sample_rate: int) -> Path:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(sample_rate)
        w.writeframes(np.asarray(pcm, np.int16).tobytes())
    return path


def _nearest(stamps: np.ndarray, t: int) -> int:
    i = int(np.searchsorted(stamps, t))
    if i == 0:
        return 0
    if i >= len(stamps):
        return len(stamps) - 1
    return i if stamps[i] - t < t - stamps[i - 1] else i - 1


def detected_track(s: Session, t0_ns: int, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, 468, 2) detected landmarks (px, NaN without a face) nearest each frame's due time, and
    the (468, 2) rest face: the median over the second before the utterance started (the median,
    because the head blinks while nothing plays, and a blink in that second moved a mean rest's
    lids by ~1 px: a fresh-clone CI run read angry performed twice 0.87 px apart)."""
    lms = [x.msg for x in s.landmarks]
    if not lms:
        raise ValueError("no landmarks were recorded: vision did not run or saw nothing")
    stamps = np.array([m.frame_stamp_ns or m.stamp_ns for m in lms])
    track = np.full((n_frames, 468, 2), np.nan, np.float32)
    for k in range(n_frames):
        m = lms[_nearest(stamps, t0_ns + int(k / FPS * 1e9))]
        if m.face_present:
            track[k] = m.xy_px
    rest = [m.xy_px for m, st in zip(lms, stamps) if m.face_present and t0_ns - 1e9 <= st < t0_ns]
    if not rest:
        rest = [m.xy_px for m in lms if m.face_present][:10]
    return track, (np.median(rest, axis=0).astype(np.float32) if rest
                   else np.full((468, 2), np.nan, np.float32))


def achieved_errors(coeffs: np.ndarray, track_px: np.ndarray, rest_px: np.ndarray,
                    mm_per_px: float) -> dict:
    """Per region, mean L2 (mm) between what was asked (the virtual displacement retargeted onto
    the head's own rest face) and what the camera saw, over frames with a detected face."""
    from services.inverse.retarget import Retargeter
    from shared.virtual_face import default_rig

    target = Retargeter(default_rig(), rest_px * mm_per_px).targets_mm(coeffs)  # (T, 468, 2)
    ok = ~np.isnan(track_px).any(axis=(1, 2))
    if not ok.any():
        return {"frames": 0}
    achieved = track_px[ok] * mm_per_px
    err = region_errors_mm(achieved, target[ok], REPORT_REGIONS)
    # How far the asked motion itself went, so an error can be read against it.
    asked = region_errors_mm(target[ok], np.broadcast_to(rest_px * mm_per_px, target[ok].shape))
    return {"frames": int(ok.sum()), "error_mm": {k: round(v, 3) for k, v in err.items()},
            "asked_motion_mm": {k: round(v, 3) for k, v in asked.items()}}


def virtual_renderer(size: int = 480):
    """What draws the virtual half of performance.mp4 (and what `morpheus eval expressions`
    scores): `render(coeffs, label)`, the rig's target on the photograph of its neutral
    (morpheus/perform/virtual_render.py)."""
    from morpheus.perform.virtual_render import PhotoVirtualFace

    return PhotoVirtualFace(size)


def camera_frames(s: Session) -> tuple[list, np.ndarray]:
    """The recorded camera frames and their stamps (ns), for the robot half of the video."""
    cams = [x.msg for x in s.camera]
    if not cams:
        raise ValueError("no camera frames were recorded: the twin camera (or camera) did not run")
    return cams, np.array([c.stamp_ns for c in cams])


def render_video(path: Path, s: Session, coeffs: np.ndarray, t0_ns: int, wav: Path,
                 label: str) -> Path:
    import cv2

    from morpheus.perform.video import write_mp4
    from shared.face_render import draw_landmarks

    renderer = virtual_renderer(480)
    cams, cam_stamps = camera_frames(s)
    lm_by_frame = s.landmarks_by_frame_stamp()
    n_audio = wav_frames(wav)

    def frames():
        for k in range(max(len(coeffs), n_audio)):
            c = coeffs[min(k, len(coeffs) - 1)] if len(coeffs) else np.zeros(33)
            left = renderer.render(c, f"virtual  {label}  {k / FPS:5.2f}s")
            cam = cams[_nearest(cam_stamps, t0_ns + int(k / FPS * 1e9))]
            img = cv2.resize(cam.image(), (480, 480))
            lm = lm_by_frame.get(cam.stamp_ns)
            scale = 480.0 / cam.width
            xy = lm.xy_px * scale if lm is not None and lm.face_present else None
            right = draw_landmarks(img, xy, "robot (twin camera) + MediaPipe")
            yield np.hstack([left, right])

    return write_mp4(path, frames(), FPS, wav)


def wav_frames(wav: Path) -> int:
    with wave.open(str(wav), "rb") as w:
        return int(np.ceil(w.getnframes() / w.getframerate() * FPS))


def write_outputs(out: Path, s: Session, spec: RobotSpec, utterance_id: str, t0_ns: int,
                  pcm: np.ndarray, sample_rate: int, emotion: str, mm_per_px: float | None,
                  video: bool = True, head: HeadCheck | None = None) -> dict:
    """Write every file of a performance. `head` (from the live run) says whether the head
    played; without it, it is judged from the recorded ticks (board states then unknown)."""
    s_utt = s.for_utterance(utterance_id)
    coeffs = blendshape_matrix(s_utt)
    duration = len(pcm) / sample_rate
    if head is None:
        head = check_head([x.msg for x in s.servo if x.msg.utterance_id == utterance_id],
                          duration)
    wav = write_wav(out / "speech.wav", pcm, sample_rate)
    write_motors_csv(s, spec, out / "motors.csv")
    # The head's verdict comes first, in both files: nothing below it means anything about the
    # face unless the head played.
    report = {**head.as_dict(),
              "utterance_id": utterance_id, "emotion": emotion, "duration_s": round(duration, 3),
              "latency": stage_latencies(s_utt, utterance_id),
              "frames": dropped_frames(s_utt, utterance_id, duration),
              "rejected_payloads": s.rejected}
    track, rest = detected_track(s, t0_ns, len(coeffs))
    if not head.ok:
        report["achieved_vs_target"] = "not measured: the head did not play (see head_reason)"
    elif mm_per_px and len(coeffs):
        report["achieved_vs_target"] = achieved_errors(coeffs, track, rest, mm_per_px)
    mouth = list(REPORT_REGIONS["mouth"])
    ok = ~np.isnan(track).any(axis=(1, 2))
    if ok.any():
        mouth_open = np.nanmean(np.linalg.norm(track[:, mouth] - rest[mouth], axis=-1), axis=1)
        report["mouth_motion_px"] = [None if np.isnan(v) else round(float(v), 3) for v in mouth_open]
    if video:
        render_video(out / "performance.mp4", s, coeffs, t0_ns, wav, emotion)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    (out / "summary.txt").write_text(summary_text(report))
    return report


def summary_text(r: dict) -> str:
    lat, fr = r["latency"], r["frames"]
    lines = [r["head_reason"],
             f"utterance {r['utterance_id']} ({r['emotion']}, {r['duration_s']} s)",
             f"frames: {fr['blendshape_frames']}/{fr['blendshape_frames_expected']} blendshape, "
             f"{fr['motor_frames']} motor ({fr['motor_frames_missing']} missing), "
             f"{fr['camera_frames']} camera ({fr['camera_frames_missing']} missing), "
             f"{fr['landmark_frames_without_face']} without a face"]
    for stage, v in lat.items():
        if isinstance(v, dict):
            lines.append(f"latency {stage}: p50 {v['p50_ms']} ms, p99 {v['p99_ms']} ms (n={v['n']})")
        else:
            lines.append(f"latency {stage}: {v} ms")
    avt = r.get("achieved_vs_target", {})
    if isinstance(avt, str):
        lines.append(f"achieved vs target: {avt}")
    elif avt.get("error_mm"):
        lines.append("achieved vs target (mm): " + ", ".join(
            f"{k} {v}" for k, v in avt["error_mm"].items()))
    return "\n".join(lines) + "\n"
