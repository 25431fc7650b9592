"""Drawing faces for people: the virtual face (rig landmarks in mm) as a shaded mesh, and detected
landmarks over a camera frame. Used by `morpheus perform` for its side-by-side video.

The mesh topology (`face_mesh_topology.npz`) is MediaPipe FaceMesh's: its triangles were taken once
from mediapipe 0.10.21's FACEMESH_TESSELATION (every 3-cycle of its edges) and its face-oval and eye
loops from FACEMESH_FACE_OVAL / _EYE, so drawing needs no mediapipe at run time.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np

TOPOLOGY_PATH = Path(__file__).resolve().parent / "face_mesh_topology.npz"
# Inner lip contour, subject's right corner -> upper lip -> left corner -> lower lip (MediaPipe ids)
INNER_MOUTH = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308, 324, 318, 402, 317, 14, 87, 178,
               88, 95)
SKIN_BGR = np.array([150, 175, 215], np.float32)
LIGHT = np.array([0.25, -0.35, -0.9])  # from the front, a little above and to the side


@lru_cache(maxsize=1)
def topology() -> dict[str, np.ndarray]:
    with np.load(TOPOLOGY_PATH) as z:
        return {k: z[k].astype(np.int64) for k in z.files}


def _fit(points: np.ndarray, size: int, margin: float = 0.08,
         frame: tuple[np.ndarray, float] | None = None) -> tuple[np.ndarray, tuple]:
    """Scale x, y (mm, y down) into a size x size image; `frame` fixes centre and scale."""
    if frame is None:
        lo, hi = points[:, :2].min(0), points[:, :2].max(0)
        centre = (lo + hi) / 2
        scale = size * (1 - 2 * margin) / float(max(hi - lo))
        frame = (centre, scale)
    centre, scale = frame
    return (points[:, :2] - centre) * scale + size / 2, frame


class FaceRenderer:
    """Renders rig landmarks with a fixed framing (taken from the neutral face), so the face does
    not jump around as it moves."""

    def __init__(self, neutral_mm: np.ndarray, size: int = 480):
        self.size = size
        _, self.frame = _fit(np.asarray(neutral_mm, np.float64), size)

    def render(self, landmarks_mm: np.ndarray, label: str = "") -> np.ndarray:
        import cv2

        pts3 = np.asarray(landmarks_mm, np.float64)
        xy, _ = _fit(pts3, self.size, frame=self.frame)
        img = np.full((self.size, self.size, 3), 30, np.uint8)
        topo = topology()
        # The mouth cavity first: the mesh has no triangles across the open lips.
        cv2.fillPoly(img, [np.round(xy[list(INNER_MOUTH)]).astype(np.int32)], (25, 20, 45),
                     cv2.LINE_AA)
        tri = topo["triangles"]
        a, b, c = pts3[tri[:, 0]], pts3[tri[:, 1]], pts3[tri[:, 2]]
        normals = np.cross(b - a, c - a)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-9
        shade = np.abs(normals @ (LIGHT / np.linalg.norm(LIGHT)))
        depth = (a[:, 2] + b[:, 2] + c[:, 2]) / 3
        for k in np.argsort(-depth):  # far to near
            colour = tuple(int(v) for v in np.clip(SKIN_BGR * (0.35 + 0.65 * shade[k]), 0, 255))
            cv2.fillConvexPoly(img, np.round(xy[tri[k]]).astype(np.int32), colour, cv2.LINE_AA)
        for loop in ("left_eye", "right_eye"):
            cv2.fillPoly(img, [np.round(xy[topo[loop]]).astype(np.int32)], (60, 50, 40),
                         cv2.LINE_AA)
        cv2.polylines(img, [np.round(xy[list(INNER_MOUTH)]).astype(np.int32)], True,
                      (70, 60, 150), 2, cv2.LINE_AA)
        if label:
            cv2.putText(img, label, (10, self.size - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                        (230, 230, 230), 1, cv2.LINE_AA)
        return img


def draw_landmarks(image: np.ndarray, xy_px: np.ndarray | None, label: str = "") -> np.ndarray:
    """A copy of `image` with detected landmarks as dots (none drawn when no face was found)."""
    import cv2

    out = image.copy()
    if xy_px is not None and len(xy_px):
        for x, y in np.round(xy_px).astype(int):
            cv2.circle(out, (int(x), int(y)), 1, (80, 255, 80), -1, cv2.LINE_AA)
    if label:
        cv2.putText(out, label, (10, out.shape[0] - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                    (230, 230, 230), 1, cv2.LINE_AA)
    return out
