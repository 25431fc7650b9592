"""The twin's face as one object: rest photo + face model + camera, from an identity and a seed."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from shared.face_regions import interpupillary_px
from shared.robot_spec import RobotSpec
from twin.camera import IDENTITIES, TwinCamera, rest_face
from twin.face_data import load_face_data
from twin.face_model import FaceModel
from twin.head_pose import REST, Pose, PoseReader

DEFAULT_IDENTITY = "astronaut"  # see TwinConfig.identity for the measurements
# The identity whose rest face reads neutral to an expression classifier trained on human faces
# (face-api's: neutral 0.96; the astronaut reads happy 1.00 even with her smile made neutral):
# `morpheus eval expressions` performs on it. Not the default, as MediaPipe follows 20 of the 26
# expression motors on it in the sweep test (the glasses): see twin/README.md.
NEUTRAL_IDENTITY = "hopper"
HEAD_IPD_MM = 63.0  # the twin head's interpupillary distance: fixes its millimetre scale


class TwinFace:
    """`render(raw)` -> BGR frame of the face with the servos at `raw` (ordered as spec.motor_ids).
    """

    def __init__(self, spec: RobotSpec, identity: str = DEFAULT_IDENTITY, seed: int = 0,
                 size: int = 480, shading: float = 0.6, face_file: str | Path | None = None,
                 look: bool = True, folds: float = 0.0):
        """`face_file`: what each motor moves (default: the spec's `.twin.toml`, see
        twin/face_data.py); `look`: the gaze and neck motors turn the eyes and the head;
        `folds`: strength of the skin's folds and bulges where the face model compresses it
        (TwinConfig.folds says why it is off by default)."""
        if identity not in IDENTITIES:
            raise ValueError(f"unknown twin identity {identity!r}; choose one of "
                             f"{sorted(IDENTITIES)}")
        self.spec, self.identity, self.seed = spec, identity, seed
        face = load_face_data(spec, face_file)  # before the photo: a spec it cannot move fails fast
        image, rest_px = rest_face(identity, size)
        self.mm_per_px = HEAD_IPD_MM / interpupillary_px(rest_px[:, :2])
        self.model = FaceModel(spec, rest_px * self.mm_per_px, seed, face)
        self.camera = TwinCamera(image, rest_px, self.mm_per_px, shading=shading, folds=folds)
        self.rest_raw = np.array([m.start for m in spec.motors], np.float64)
        # The gaze and neck motors (the face file's [look]; `look=False`: they hold still).
        self.look = PoseReader(spec, face.look) if look else None
        if self.look is not None and self.look.active:
            self.camera.prepare_look()  # now, not on the first frame that looks

    def displacements(self, raw: np.ndarray) -> np.ndarray:
        return self.model.displacements(raw)

    def pose(self, raw: np.ndarray) -> Pose:
        """Eye and head angles (degrees) of the gaze and neck servos at `raw`."""
        return self.look.pose(np.asarray(raw, np.float64)) if self.look is not None else REST

    def render(self, raw: np.ndarray) -> np.ndarray:
        return self.camera.render(self.model.displacements(raw), self.pose(raw))

    def expected_landmarks_px(self, raw: np.ndarray) -> np.ndarray:
        """Where the landmarks truly are (the twin's ground truth, for tests and plots only)."""
        return self.camera.landmarks_px(self.model.displacements(raw), self.pose(raw))
