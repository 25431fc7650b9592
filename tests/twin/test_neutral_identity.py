"""The twin's neutral identity (matplotlib's Grace Hopper) at rest: real MediaPipe tracks it with
brows, lids and lips where a face has them, and (where the independent classifier is installed)
it reads as neutral, where the default astronaut reads as happy."""
import numpy as np
import pytest

from services.vision.core import FaceMeshDetector
from shared.face_regions import REGIONS, interpupillary_px
from shared.robot_spec import load_spec
from twin.face import NEUTRAL_IDENTITY, TwinFace
from twin.face_model import (
    LEFT_EYE_LOWER,
    LEFT_EYE_UPPER,
    LOWER_LIP_INNER,
    RIGHT_EYE_LOWER,
    RIGHT_EYE_UPPER,
    UPPER_LIP_INNER,
)

SPEC = load_spec()


@pytest.fixture(scope="module")
def rest():
    face = TwinFace(SPEC, NEUTRAL_IDENTITY, seed=0)
    det = FaceMeshDetector(static_image_mode=True)
    try:
        found = det.detect(face.render(face.rest_raw))
    finally:
        det.close()
    return face, found


def test_mediapipe_finds_the_neutral_face_where_the_twin_says_its_landmarks_are(rest):
    face, found = rest
    assert found.face_present, f"MediaPipe finds no face in the {NEUTRAL_IDENTITY} twin at rest"
    err = np.linalg.norm(found.xy_px - face.expected_landmarks_px(face.rest_raw), axis=1)
    # The twin's rest landmarks are MediaPipe's own on this image: a stale cache or a changed
    # crop shows here first.
    assert np.median(err) < 1.0 and err.max() < 4.0, (np.median(err), err.max())


def test_neutral_rest_face_has_brows_over_open_eyes_over_a_closed_mouth(rest):
    face, found = rest
    xy = found.xy_px
    ipd = interpupillary_px(xy)
    assert 0.2 * 480 < ipd < 0.5 * 480, f"the face is {ipd:.0f} px between the eyes in 480"
    for brow, upper, lower in ((REGIONS["brow_right"], RIGHT_EYE_UPPER, RIGHT_EYE_LOWER),
                               (REGIONS["brow_left"], LEFT_EYE_UPPER, LEFT_EYE_LOWER)):
        lid_up, lid_low = xy[list(upper[2:-2]), 1].mean(), xy[list(lower[2:-2]), 1].mean()
        assert xy[list(brow), 1].mean() < lid_up - 0.05 * ipd  # image y grows downwards
        # The lids where open eyes have them: apart by more than 6 % of the IPD (0.096-0.102
        # measured here). Not a gauge of closing: MediaPipe's lid landmarks hardly follow the
        # twin's lid (fully closed, the left one still reads 0.10 on this face).
        assert lid_low - lid_up > 0.06 * ipd, (lid_low - lid_up) / ipd
    nose_tip, chin = xy[1, 1], xy[152, 1]
    mouth_gap = np.abs(xy[list(LOWER_LIP_INNER[3:8]), 1]
                       - xy[list(UPPER_LIP_INNER[3:8]), 1]).mean()
    assert nose_tip < xy[13, 1] < chin
    assert mouth_gap < 0.05 * ipd, f"the mouth is open by {mouth_gap / ipd:.2f} IPD at rest"


def test_neutral_rest_face_reads_neutral_to_a_classifier_trained_on_human_faces(rest):
    from morpheus.expressions.classifier import missing_reason, read_expressions

    reason = missing_reason()
    if reason:
        pytest.skip(reason)
    face, _ = rest
    reading, = read_expressions([face.render(face.rest_raw)])
    assert reading.face
    assert reading.label == "neutral", reading.probs
