"""The virtual half of performance.mp4: the rig's target on the photograph of its neutral."""
import time

import numpy as np
import pytest

from morpheus.perform.outputs import virtual_renderer
from shared.blendshapes import INDEX, NUM_BLENDSHAPES


@pytest.fixture(scope="module")
def face():
    return virtual_renderer(480)


def coeffs(**shapes):
    c = np.zeros(NUM_BLENDSHAPES)
    for name, v in shapes.items():
        c[INDEX[name]] = v
    return c


def test_the_neutral_virtual_face_is_the_neutral_photograph(face):
    img = face.render(coeffs())
    assert img.shape == (480, 480, 3) and img.dtype == np.uint8
    assert np.abs(img.astype(int) - face.camera.image.astype(int)).mean() < 1.0


def test_the_virtual_face_changes_where_the_rig_moves_and_nowhere_else(face):
    import cv2

    from morpheus.perform.virtual_render import HOLD
    from twin.face_model import FACE_OVAL

    rest_px = face.landmarks_px(coeffs())
    oval = rest_px[list(FACE_OVAL)]
    held = np.zeros((480, 480), np.uint8)  # the face and the margin the warp may move
    ring = oval.mean(0) + HOLD * (oval - oval.mean(0))
    cv2.fillPoly(held, [np.round(ring).astype(np.int32)], 1)
    held = cv2.dilate(held, np.ones((17, 17), np.uint8))
    rest = face.render(coeffs()).astype(int)
    for shape in ("browDownLeft", "mouthSmileRight", "jawOpen", "eyeBlinkLeft", "noseSneerRight"):
        c = coeffs(**{shape: 1.0})
        diff = np.abs(face.render(c).astype(int) - rest).max(axis=2)
        changed = diff > 12
        motion = np.linalg.norm(face.landmarks_px(c) - rest_px, axis=1)  # px
        near = np.zeros((480, 480), np.uint8)  # around each moved landmark, as far as it moved
        for (x, y), m in zip(rest_px[motion > 0.5], motion[motion > 0.5]):
            cv2.circle(near, (int(x), int(y)), int(10 + 2 * m), 1, -1)
        assert changed.sum() > 500, shape  # px: the face visibly changes
        assert (changed & (near == 0)).sum() < 0.15 * changed.sum(), shape
        assert diff[held == 0].max() < 10, shape  # cap, collar, flag: still


def test_mediapipe_sees_the_rig_motion_on_the_virtual_face(face):
    from services.vision.core import FaceMeshDetector

    det = FaceMeshDetector(static_image_mode=True)
    try:
        rest = det.detect(face.render(coeffs())).xy_px
        jaw = det.detect(face.render(coeffs(jawOpen=1.0))).xy_px - rest
        brows = det.detect(face.render(coeffs(browInnerUp=1.0))).xy_px - rest
    finally:
        det.close()
    asked_jaw = face.landmarks_px(coeffs(jawOpen=1.0)) - face.landmarks_px(coeffs())
    asked_brow = face.landmarks_px(coeffs(browInnerUp=1.0)) - face.landmarks_px(coeffs())
    chin, inner_brows = [152, 175, 199, 17, 14], [107, 336, 55, 285]
    assert jaw[chin, 1].mean() > 0.6 * asked_jaw[chin, 1].mean() > 0  # down, px
    # Up, and less than asked: the glasses' top bar hides Hopper's brows from MediaPipe (measured
    # 2.7 px seen of 8.8 asked; docs/expressions.md, the neutral twin).
    assert brows[inner_brows, 1].mean() < 0.2 * asked_brow[inner_brows, 1].mean() < 0


def test_with_rigid_eyes_a_widened_eye_opens_its_lids_over_a_still_eyeball():
    import cv2

    from morpheus.perform.virtual_render import PhotoVirtualFace
    from twin.camera import EYE_RINGS
    from twin.head_pose import IRIS_MM, find_iris

    face = PhotoVirtualFace(rigid_eyes=True)
    at_rest = face.render(coeffs()).astype(int)
    assert np.abs(at_rest - face.camera.image.astype(int)).mean() < 1.0  # the photo

    wide = coeffs(eyeWideLeft=1.0, eyeWideRight=1.0)
    lids = face.landmarks_px(wide) - face.landmarks_px(coeffs())
    assert lids[[159, 386], 1].max() < -3  # px: both upper lids go up
    rest, opened = face.render(coeffs()).astype(float), face.render(wide).astype(float)
    cam = face.camera
    gray = cv2.cvtColor(cam.image, cv2.COLOR_BGR2GRAY)
    for ring in EYE_RINGS:
        x, y = np.round(find_iris(gray, cam.rest_px[list(ring), :2],
                                  IRIS_MM * cam.px_per_mm)).astype(int)
        # The iris stays where it was (a warp that carried the eye with the lids moved it: 5.6
        # and 8.1 grey levels here); only the shading of the moved lids reaches it.
        assert np.abs(opened[y - 2:y + 3, x - 2:x + 3] - rest[y - 2:y + 3, x - 2:x + 3]).mean() < 3


def test_the_virtual_face_renders_in_well_under_a_video_frame(face):
    c = coeffs(jawOpen=0.4, mouthSmileLeft=0.7, mouthSmileRight=0.7, browDownLeft=0.5)
    face.render(c)
    times = []
    for _ in range(15):
        t = time.perf_counter()
        face.render(c, "virtual  happy  1.00s")
        times.append(time.perf_counter() - t)
    # ~12-20 ms here on the loaded 2-core machine; the aim is well under 30 ms, with room for a
    # slower, busier CI machine.
    assert np.median(times) < 0.045
