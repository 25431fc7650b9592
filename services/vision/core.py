"""Vision core, without Zenoh: camera sources behind one interface, and MediaPipe FaceMesh turning a
frame into landmark and face-position messages.

A source yields frames or says why it has none; nothing here is fatal for a missing face, a dropped
camera or a corrupt frame: each is a result the service reports and counts.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from shared.messages import NUM_LANDMARKS, CameraFrame, DecodeError, FacePosition, Landmarks

log = logging.getLogger("morpheus.vision")


@dataclass
class Frame:
    """One camera image (BGR uint8, H x W x 3), its sequence number and source timestamp."""
    image: np.ndarray
    seq: int
    stamp_ns: int


class SourceError(RuntimeError):
    """A camera source cannot deliver (device lost, file unreadable); the service reconnects."""


class FrameSource(Protocol):
    """What the service reads frames from. `read` returns the next frame, None when none arrived
    within `timeout` s, and raises SourceError when the source is broken (then `reopen`)."""

    def read(self, timeout: float) -> Frame | None: ...

    def reopen(self) -> None: ...

    def close(self) -> None: ...


def decode_camera_frame(msg: CameraFrame) -> np.ndarray:
    """CameraFrame -> BGR image; DecodeError for a frame that does not decode (corrupt JPEG)."""
    img = msg.image()
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return img


class LatestFrame:
    """The newest frame handed in from another thread (Zenoh frames): older ones are dropped,
    because the detector only ever wants the present."""

    def __init__(self):
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self.dropped = 0

    def put(self, frame: Frame) -> None:
        with self._cond:
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame
            self._cond.notify()

    def read(self, timeout: float) -> Frame | None:
        with self._cond:
            if self._frame is None:
                self._cond.wait(timeout)
            frame, self._frame = self._frame, None
            return frame

    def reopen(self) -> None:
        pass

    def close(self) -> None:
        pass


class OpenCVSource:
    """A V4L2 device (`/dev/video0` or an index) or a video file, through OpenCV.

    `capture_factory` builds the capture (cv2.VideoCapture by default), so that tests can pass a
    real capture of a real file, and a lost device is reopened by the same path."""

    def __init__(self, device: str, width: int = 0, height: int = 0, loop: bool = False,
                 capture_factory=None):
        import cv2

        self.device, self.width, self.height, self.loop = device, width, height, loop
        self._factory = capture_factory or (lambda d: cv2.VideoCapture(
            int(d) if d.isdigit() else d))
        self._cap = None
        self._seq = 0
        try:
            self.reopen()
        except SourceError as e:  # not fatal: the service keeps reopening it
            log.warning("%s", e)

    READ_TIMEOUT_MS = 2000

    def reopen(self) -> None:
        import cv2

        self.close()
        cap = self._factory(self.device)
        if not cap.isOpened():
            raise SourceError(f"cannot open camera {self.device!r}: check the device path "
                              f"(ls /dev/video*) or the video file, and that no other program "
                              f"holds it")
        if self.width and self.height:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        # A stalled V4L2 device would otherwise block read() for good: bound it, so a lost camera
        # is reported and reopened (backends without the property ignore it).
        cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, self.READ_TIMEOUT_MS)
        self._cap = cap

    def read(self, timeout: float) -> Frame | None:
        import cv2

        if self._cap is None:
            raise SourceError(f"camera {self.device!r} is not open")
        ok, img = self._cap.read()
        if not ok and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, img = self._cap.read()
        if not ok or img is None:
            raise SourceError(f"camera {self.device!r} delivered no frame (unplugged, or the "
                              f"end of the file)")
        self._seq += 1
        return Frame(img, self._seq, time.time_ns())

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


@dataclass
class Detection:
    face_present: bool
    xy_px: np.ndarray  # (468, 2) float32, or (0, 2)
    xyz_norm: np.ndarray  # (468, 3) float32, or (0, 3)
    width: int
    height: int


class FaceMeshDetector:
    """MediaPipe FaceMesh from the model bundled with mediapipe 0.10.21 (offline), 468 points.

    Built once; `detect` is called per frame. `static_image_mode=False` tracks the face from
    frame to frame (faster; it re-detects when it loses the face), True detects on every frame."""

    def __init__(self, static_image_mode: bool = True, min_detection_confidence: float = 0.5,
                 min_tracking_confidence: float = 0.5):
        import mediapipe as mp

        self._fm = mp.solutions.face_mesh.FaceMesh(
            static_image_mode=static_image_mode, max_num_faces=1, refine_landmarks=False,
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence)

    def detect(self, bgr: np.ndarray) -> Detection:
        import cv2

        if bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError(f"detector wants an H x W x 3 uint8 BGR image, got {bgr.shape} "
                             f"{bgr.dtype}")
        h, w = bgr.shape[:2]
        res = self._fm.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        if not res.multi_face_landmarks:
            return Detection(False, np.zeros((0, 2), np.float32), np.zeros((0, 3), np.float32),
                             w, h)
        lm = res.multi_face_landmarks[0].landmark
        norm = np.array([(p.x, p.y, p.z) for p in lm], np.float32)[:NUM_LANDMARKS]
        xy = norm[:, :2] * np.array([w, h], np.float32)
        return Detection(True, xy.astype(np.float32), norm, w, h)

    def close(self) -> None:
        self._fm.close()


def landmarks_message(det: Detection, frame_seq: int, frame_stamp_ns: int) -> Landmarks:
    return Landmarks(frame_seq=frame_seq, face_present=det.face_present, width=det.width,
                     height=det.height, xy_px=det.xy_px, xyz_norm=det.xyz_norm,
                     frame_stamp_ns=frame_stamp_ns)


def face_position(det: Detection, frame_stamp_ns: int) -> FacePosition:
    """Centre (normalized) and width (of the image width) of the detected face, for gaze."""
    if not det.face_present:
        return FacePosition(face_present=False, frame_stamp_ns=frame_stamp_ns)
    lo, hi = det.xyz_norm[:, :2].min(0), det.xyz_norm[:, :2].max(0)
    cx, cy = (lo + hi) / 2
    return FacePosition(face_present=True, cx=float(np.clip(cx, -1, 2)),
                        cy=float(np.clip(cy, -1, 2)), size=float(np.clip(hi[0] - lo[0], 0, 4)),
                        frame_stamp_ns=frame_stamp_ns)


__all__ = ["Frame", "SourceError", "FrameSource", "LatestFrame", "OpenCVSource", "Detection",
           "FaceMeshDetector", "landmarks_message", "face_position", "decode_camera_frame",
           "DecodeError"]
