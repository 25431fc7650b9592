"""The twin camera's skin folds: appearance that comes only from how the warp strains the skin."""
import numpy as np
import pytest

from shared.messages import NUM_LANDMARKS
from shared.robot_spec import load_spec
from twin.camera import TwinCamera
from twin.face import TwinFace

SPEC = load_spec()
# Either side of the brows' inner ends and the glabella between them (MediaPipe ids).
RIGHT_BROW_INNER, LEFT_BROW_INNER, GLABELLA = (55, 107, 65, 66), (285, 336, 295, 296), 9


@pytest.fixture(scope="module")
def face():
    return TwinFace(SPEC, "astronaut", seed=0)


def cameras(face, folds=1.0):
    cam = face.camera
    kw = dict(shading=0.0)
    return (TwinCamera(cam.image, cam.rest_px, cam.mm_per_px, folds=0.0, **kw),
            TwinCamera(cam.image, cam.rest_px, cam.mm_per_px, folds=folds, **kw))


def brows_drawn_together(face, mm):
    """The inner brows pulled towards the midline by `mm` each (a corrugator's frown)."""
    d = np.zeros((NUM_LANDMARKS, 3))
    d[list(RIGHT_BROW_INNER), 0] = mm
    d[list(LEFT_BROW_INNER), 0] = -mm
    return d


def test_folds_leave_the_rest_face_exactly_as_it_was(face):
    plain, folded = cameras(face)
    rest = np.zeros((NUM_LANDMARKS, 3))
    assert np.array_equal(plain.render(rest), folded.render(rest))
    # and the twin as shipped (shading on) too
    with_folds = TwinFace(SPEC, "astronaut", seed=0, folds=1.0)
    assert np.array_equal(with_folds.render(with_folds.rest_raw), face.render(face.rest_raw))


def test_folds_darken_where_the_warp_compresses_the_skin_and_nowhere_else(face):
    plain, folded = cameras(face)
    d = brows_drawn_together(face, 4.0)
    diff = folded.render(d).astype(float).mean(2) - plain.render(d).astype(float).mean(2)
    pos = plain.landmarks_px(d)
    gx, gy = np.round(pos[GLABELLA]).astype(int)
    between = diff[gy - 6:gy + 7, gx - 4:gx + 5]
    assert between.mean() < -30  # grey levels: the squeezed skin between the brows is darker
    moved = pos[list(RIGHT_BROW_INNER + LEFT_BROW_INNER)]
    yy, xx = np.mgrid[0:diff.shape[0], 0:diff.shape[1]]
    dist = np.min([np.hypot(xx - x, yy - y) for x, y in moved], axis=0)
    far = dist > 35  # px: well beyond the pulled skin
    assert np.abs(diff[far]).max() <= 1.0


def test_a_stronger_squeeze_makes_a_darker_fold(face):
    plain, folded = cameras(face)
    x, y = np.round(plain.landmarks_px(np.zeros((NUM_LANDMARKS, 3)))[GLABELLA]).astype(int)

    def darkening(mm):
        d = brows_drawn_together(face, mm)
        diff = folded.render(d).astype(float) - plain.render(d).astype(float)
        return -diff[y - 6:y + 7, x - 4:x + 5].mean()

    small, large = darkening(1.0), darkening(4.0)
    assert large > small + 30 and small >= -0.5


def test_moving_the_whole_face_rigidly_makes_no_folds_on_it(face):
    plain, folded = cameras(face)
    d = np.zeros((NUM_LANDMARKS, 3))
    d[:, 0], d[:, 1] = 2.0, -1.5  # every landmark the same way: no strain inside the face
    diff = np.abs(folded.render(d).astype(float) - plain.render(d).astype(float)).max(2)
    pos = plain.landmarks_px(d)
    lo, hi = pos[[234, 10]], pos[[454, 152]]  # the face's sides and its top and bottom
    x0, x1 = int(lo[0, 0]) + 40, int(hi[0, 0]) - 40
    y0, y1 = int(lo[1, 1]) + 40, int(hi[1, 1]) - 40
    assert np.percentile(diff[y0:y1, x0:x1], 99) <= 1.0


def test_the_folds_setting_is_off_by_default_checked_and_reaches_the_camera():
    from twin.config import TwinConfig

    assert TwinConfig().folds == 0.0  # the shipped self-model was trained on renders without
    with pytest.raises(ValueError, match="folds"):
        TwinConfig(folds=3.0)
    assert TwinFace(SPEC, "astronaut", seed=0, folds=TwinConfig(folds=1.0).folds).camera.folds == 1.0
