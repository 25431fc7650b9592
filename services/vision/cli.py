"""Run the vision service: camera frames -> MediaPipe FaceMesh -> vision/landmarks and vision/face.

Frames come over Zenoh (camera/frame, e.g. from `morpheus twin`) by default; `--set source=device
--set device=/dev/video0` reads a V4L2 camera (or a video file) through OpenCV."""
from __future__ import annotations

from shared.service_cli import add_service_args, start_service


def add_arguments(p) -> None:
    add_service_args(p)


def run(args) -> int:
    from services.vision.config import VisionConfig
    from services.vision.core import FaceMeshDetector, OpenCVSource
    from services.vision.service import VisionService

    def make(spec, zenoh, cfg: VisionConfig) -> VisionService:
        source = None
        if cfg.source == "device":  # a camera that is not there yet is reopened until it is
            source = OpenCVSource(cfg.device, cfg.width, cfg.height, cfg.loop_file)
        detector = FaceMeshDetector(cfg.static_image_mode, cfg.min_detection_confidence,
                                    cfg.min_tracking_confidence)
        return VisionService(spec.robot_id, zenoh=zenoh, config=cfg, detector=detector,
                             source=source)

    return start_service(args, make, VisionConfig, "vision")
