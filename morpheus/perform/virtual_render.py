"""The virtual face as a person sees it: the rig's target drawn on the photograph its neutral was
measured on, for the left half of performance.mp4 and for `morpheus eval expressions`.

The rig's neutral (shared/virtual_face.py) is MediaPipe's landmarks on matplotlib's Grace Hopper
portrait, and the twin's identity `hopper` is the same photograph (cropped to 480 px, its landmarks
detected on the crop). So the virtual face is that photo deformed by the rig's displacement from
its neutral, carried onto the crop's landmarks by a similarity (the scale, and the eye line's roll
the rig removed), and drawn by the twin camera's warp: the eyes seen through the moving lids, a
mouth cavity with teeth between parted lips, shading from the deformed surface's normals and the
skin's folds where the warp compresses it (twin/camera.py). Nothing is painted per expression: what
changes is what the rig's landmarks do.

This lives in morpheus/ (the composition layer) because it joins the rig (shared/) and the twin's
camera (twin/); shared/face_render.py keeps the low-poly mesh that needs neither a photo nor twin/.
"""
from __future__ import annotations

import numpy as np

# Captions sit on a dark strip at the bottom, as over the robot half.
CAPTION_H = 28
# The warp is held by a ring of fixed points at this multiple of the face outline's size (about its
# centre): the rig's motion stays on the face and a margin around it, and the cap, the collar and
# the flag behind do not follow the jaw or the brows.
HOLD = 1.3


class PhotoVirtualFace:
    """`render(coeffs, label)` -> (size, size, 3) BGR: the rig's face at blendshape `coeffs` (33,)
    on the photograph of the rig's neutral."""

    def __init__(self, size: int = 480, shading: float = 1.0, folds: float = 1.0,
                 hold: float = HOLD, rigid_eyes: bool = False, rig=None):
        """`rig`: the virtual face drawn (default_rig(); another over the same neutral, such as
        `morpheus eval templates`' scaled one). `rigid_eyes`: still eyeballs under the moving lids (TwinCamera); off, the eye follows
        the warp as on the twin: on one recording the classifier read the virtual half 0.27 with
        them against 0.34 without (docs/expressions.md)."""
        from services.inverse.retarget import similarity
        from shared.face_regions import interpupillary_px
        from shared.virtual_face import default_rig
        from twin.camera import TwinCamera, rest_face
        from twin.face import HEAD_IPD_MM

        self.rig = default_rig() if rig is None else rig
        image, rest_px = rest_face("hopper", size)
        mm_per_px = HEAD_IPD_MM / interpupillary_px(rest_px[:, :2])
        scale, rot, _ = similarity(self.rig.neutral[:, :2], rest_px[:, :2] * mm_per_px)
        self._xy = scale * rot  # (2, 2): rig mm -> the photo's mm, in the image plane
        self._z = -scale  # the rig's z grows away from the camera, the twin's towards it
        self.camera = TwinCamera(image, rest_px, mm_per_px, shading=shading, folds=folds,
                                 hold=hold, rigid_eyes=rigid_eyes)
        self.size = size

    def displacement_mm(self, coeffs: np.ndarray) -> np.ndarray:
        """(468, 3) mm on the photo's face (twin camera axes) for the rig at `coeffs` (33,)."""
        d = self.rig.displacement(np.asarray(coeffs, np.float64))
        return np.column_stack([d[:, :2] @ self._xy.T, d[:, 2] * self._z])

    def landmarks_px(self, coeffs: np.ndarray) -> np.ndarray:
        """Where the rig's landmarks are drawn (468, 2 px) at `coeffs`."""
        return self.camera.landmarks_px(self.displacement_mm(coeffs))

    def render(self, coeffs: np.ndarray, label: str = "") -> np.ndarray:
        import cv2

        img = self.camera.render(self.displacement_mm(coeffs))
        if label:
            img[-CAPTION_H:] //= 3
            cv2.putText(img, label, (10, self.size - 9), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (230, 230, 230), 1, cv2.LINE_AA)
        return img
