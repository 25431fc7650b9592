"""The rest face a performance is measured against: the second before the utterance, robust to
the blink the head may make in it (blinks are allowed while nothing plays)."""
import numpy as np

from morpheus.perform.outputs import detected_track
from morpheus.perform.session import Session, Stamped
from shared.messages import Landmarks
from twin.face_model import RIGHT_EYE_UPPER

FPS = 30
T0 = 10_000_000_000  # the utterance starts here (ns)


def frame(k: int, xy: np.ndarray) -> Stamped:
    stamp = T0 - int(1e9) + int(k * 1e9 / FPS)
    msg = Landmarks(frame_seq=k, face_present=True, width=480, height=480, xy_px=xy,
                    xyz_norm=np.zeros((468, 3), np.float32), frame_stamp_ns=stamp, stamp_ns=stamp)
    return Stamped(msg=msg, log_ns=stamp)


def test_a_blink_in_the_second_before_the_speech_does_not_move_the_rest_face():
    rng = np.random.default_rng(0)
    face = rng.uniform(100, 380, (468, 2)).astype(np.float32)
    lids = list(RIGHT_EYE_UPPER)
    frames = []
    for k in range(2 * FPS):  # the second before the utterance, and the utterance's first
        xy = face.copy()
        if 10 <= k < 19:  # a 0.3 s blink (the twin's last 7-9 frames): the upper lid 4 px down
            xy[lids, 1] += 4.0
        frames.append(frame(k, xy))
    track, rest = detected_track(Session(landmarks=frames), T0, FPS)
    assert np.abs(rest - face).max() < 1e-4, "the blink moved the rest face"
    assert track.shape == (FPS, 468, 2) and np.allclose(track, face)
