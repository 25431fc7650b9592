"""Each expression motor of the default head, swept on its own and seen through the twin camera by
real MediaPipe, moves the landmarks of its own region monotonically, and far-away regions less.

Criteria (MediaPipe is a biased, noisy sensor: its whole mesh shifts by ~1 px between nearly equal
frames): over 8 levels from rest to the end of the motor's longer side, the response of its region
(the 12 landmarks of the region that move most, projected on their direction) has a Spearman rank
correlation >= 0.7 with the level, ends >= 1.5 px from rest, and every far-away region's mean moves
less than that. `morpheus plot sweeps` draws the same curves."""
import numpy as np
import pytest
from scipy.stats import spearmanr

from services.vision.core import FaceMeshDetector
from services.vision.sweeps import motor_regions, region_response, region_shift, sweep_landmarks
from shared.robot_spec import load_spec
from twin.face import TwinFace

SPEC = load_spec()
LEVELS = 8


@pytest.fixture(scope="module")
def observe():
    face = TwinFace(SPEC, seed=0)
    det = FaceMeshDetector(static_image_mode=True)
    cols = [SPEC.motor_ids.index(i) for i in SPEC.expression_ids]

    def see(commands):
        raw = face.rest_raw.copy()
        raw[cols] = SPEC.to_raw(SPEC.expression_ids, commands)
        d = det.detect(face.render(raw))
        assert d.face_present
        return d.xy_px

    yield see
    det.close()


@pytest.mark.parametrize("motor_id", SPEC.expression_ids)
def test_single_motor_sweep_moves_its_region_monotonically_and_not_far_ones(observe, motor_id):
    xy = sweep_landmarks(SPEC, motor_id, observe, LEVELS)
    own, far = motor_regions(SPEC, motor_id)
    r = region_response(xy, own)
    rho = spearmanr(np.arange(LEVELS), r).correlation
    far_shift = {f: region_shift(xy, f) for f in far}
    assert rho >= 0.7, f"motor {motor_id}: response {np.round(r, 2)} is not monotonic"
    assert r[-1] >= 1.5, f"motor {motor_id}: its region moved only {r[-1]:.2f} px"
    assert max(far_shift.values()) < r[-1], (f"motor {motor_id}: far regions moved "
                                             f"{far_shift} against {r[-1]:.2f} px at its own")
