"""Settings of the vision service (`[vision]` in a config TOML, or `--set key=value`)."""
from __future__ import annotations

from dataclasses import dataclass

SOURCES = ("zenoh", "device")


@dataclass(frozen=True)
class VisionConfig:
    # Where frames come from: "zenoh" (camera/frame, e.g. the twin) or "device" (OpenCV: a V4L2
    # device such as /dev/video0, a camera index, or a video file).
    source: str = "zenoh"
    # The OpenCV device, index or file when source = "device".
    device: str = "/dev/video0"
    # Requested capture size for a device (0 = the device's default). The benchmarks use 480x480.
    width: int = 0
    height: int = 0
    # Play a video file in a loop instead of treating its end as a lost camera.
    loop_file: bool = False
    # MediaPipe: True runs the face detector on every frame, so the landmarks are a function of
    # the image alone. Measured on 300 twin babbling poses: the same pose gives the same landmarks
    # (0 px neutral jitter, against 1.0 px when tracking) and MediaPipe follows the skin better
    # (gain 0.62 against 0.51), at 82 against 121 fps on one core. False tracks across frames.
    static_image_mode: bool = True
    # MediaPipe defaults; lower them for a dim room.
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    # No frame for this long: report the camera as stalled (status) and, for a device, reopen it.
    frame_timeout_s: float = 1.0
    # Reopening a lost device: first retry, doubling up to the maximum (a replugged USB camera
    # takes about a second to enumerate).
    reconnect_min_s: float = 0.2
    reconnect_max_s: float = 5.0
    # Publish vision/face (centre and size, for gaze and neck) as well as the landmarks.
    publish_face: bool = True

    def __post_init__(self):
        if self.source not in SOURCES:
            raise ValueError(f"source={self.source!r}: use one of {SOURCES} (--set source=device "
                             f"device=/dev/video0 for a USB camera)")
        if self.source == "device" and not self.device:
            raise ValueError("source=device needs a device: --set device=/dev/video0 (or a file)")
        if self.width < 0 or self.height < 0 or (self.width == 0) != (self.height == 0):
            raise ValueError("width and height: both 0 (device default) or both positive")
        for name in ("min_detection_confidence", "min_tracking_confidence"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in 0..1, got {getattr(self, name)}")
        for name in ("frame_timeout_s", "reconnect_min_s", "reconnect_max_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError(f"reconnect_max_s={self.reconnect_max_s} is below reconnect_min_s="
                             f"{self.reconnect_min_s}: raise it")


ORDERS = ("nearest", "shuffled")
FRAME_CLOCKS = ("shared", "receipt")


@dataclass(frozen=True)
class BabbleConfig:
    """Settings of `morpheus babble` (`[babble]` in a config TOML, or `--set key=value`)."""
    # The head's interpupillary distance (mm): the camera calibration (pixels -> mm) is this over
    # the eye-centre distance measured on the neutral samples. Measure it on your head.
    ipd_mm: float = 63.0
    # A pose counts as reached when servo/state reports every commanded motor within this many
    # raw units of its target (actuation ramps at its speed limit, so this is the ramp's end).
    settle_tol_raw: float = 2.0
    # Then wait this long for the servos and the skin to catch up with the last pulse (servo lag
    # ~10-15 ms, a few time constants, plus silicone creep), before taking a frame.
    settle_extra_s: float = 0.06
    # Give up waiting for a pose after this long (the sample is kept and counted as unsettled).
    settle_timeout_s: float = 3.0
    # Motor frames are re-sent this often while a pose is held: actuation's watchdog eases the
    # face home when frames stop (0.5 s), and fresh frames suppress its idle blinks.
    publish_hz: float = 50.0
    # "nearest": visit the plan's poses in a greedy nearest-neighbour order (short servo moves,
    # ~2x faster babbling); "shuffled": the plan's random order.
    order: str = "nearest"
    # Which landmarks belong to a settled pose: "shared" = the first whose camera frame was taken
    # after the settle time (camera, vision and babbler clocks agree: one host, or NTP);
    # "receipt" = skip `skip_frames` landmark messages received after it (any clocks).
    frame_clock: str = "shared"
    skip_frames: int = 1
    # No landmarks within this long after a pose settled: the camera or vision is gone.
    landmark_timeout_s: float = 3.0
    # At start, wait this long for actuation to report "running" and for landmarks to flow.
    ready_timeout_s: float = 30.0
    # Also record the run (face/motors, servo/state, vision/landmarks) to MCAP next to the dataset.
    record: bool = True

    def __post_init__(self):
        if not 20.0 <= self.ipd_mm <= 120.0:
            raise ValueError(f"ipd_mm={self.ipd_mm}: a head's interpupillary distance is "
                             f"20..120 mm; measure it between the eye centres")
        for name in ("settle_tol_raw", "settle_timeout_s", "publish_hz", "landmark_timeout_s",
                     "ready_timeout_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.settle_extra_s < 0 or self.skip_frames < 0:
            raise ValueError("settle_extra_s and skip_frames must be >= 0")
        if self.publish_hz < 1.0 / 0.5 * 2:
            raise ValueError(f"publish_hz={self.publish_hz}: re-send at least 4 times a second, "
                             f"or actuation's watchdog takes the face home between frames")
        if self.order not in ORDERS:
            raise ValueError(f"order={self.order!r}: use one of {ORDERS}")
        if self.frame_clock not in FRAME_CLOCKS:
            raise ValueError(f"frame_clock={self.frame_clock!r}: use one of {FRAME_CLOCKS}")
