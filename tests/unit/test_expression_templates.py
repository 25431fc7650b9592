"""The emotion templates (the ground truth audio2bs learns) are FACS prototypes, and on the rig's
virtual face the independent classifier reads them as the emotion asked (`morpheus eval
templates`)."""
import numpy as np
import pytest

from morpheus.expressions.classifier import missing_reason, read_expressions
from morpheus.expressions.templates import POSES, score, template_poses
from services.audio2bs.groundtruth import TEMPLATES, template_vector, viseme_vector
from shared.blendshapes import INDEX
from shared.virtual_face import EXPRESSION_SHAPES

# Each prototype's action units as blendshapes (groundtruth.py's table): all must be active.
PROTOTYPES = {
    "happy": ("cheekSquint", "mouthSmile"),  # AU6 + AU12
    "angry": ("browDown", "eyeWide", "eyeSquint", "mouthPress"),  # AU4 + AU5 + AU7 + AU23
    "fear": ("browInnerUp", "browOuterUp", "browDown", "eyeWide", "mouthStretch",
             "jawOpen"),  # AU1 + AU2 + AU4 + AU5 + AU20 + AU26
    "disgust": ("noseSneer", "mouthUpperUp", "mouthFrown"),  # AU9 + AU10 + AU15
    "sad": ("browInnerUp", "browDown", "mouthFrown"),  # AU1 + AU4 + AU15
    "surprise": ("browInnerUp", "browOuterUp", "eyeWide", "jawOpen"),  # AU1 + AU2 + AU5 + AU26
}


def _active(emotion: str, prefix: str) -> bool:
    names = [n for n in INDEX if n == prefix or (n.startswith(prefix) and n[len(prefix):] in
                                                  ("Left", "Right"))]
    return all(TEMPLATES[emotion].get(n, 0.0) >= 0.3 for n in names) and bool(names)


@pytest.mark.parametrize("emotion", sorted(PROTOTYPES))
def test_each_template_carries_every_action_unit_of_its_facs_prototype(emotion):
    missing = [au for au in PROTOTYPES[emotion] if not _active(emotion, au)]
    assert not missing, f"{emotion} lacks {missing}"
    assert template_vector("neutral").sum() == 0.0


def test_the_speaking_pose_adds_the_vowel_and_the_rig_gain_scales_only_expression_shapes():
    full, third = template_poses(1.0), template_poses(1 / 3)
    fear_still, fear_speaking = full[("fear", "still")], full[("fear", "speaking")]
    assert np.allclose(fear_still, template_vector("fear"))
    assert fear_speaking[INDEX["jawOpen"]] == pytest.approx(
        template_vector("fear")[INDEX["jawOpen"]] + viseme_vector("@")[INDEX["jawOpen"]])
    expr = [INDEX[n] for n in EXPRESSION_SHAPES]
    speech = [i for i in range(33) if i not in expr]
    assert np.allclose(third[("fear", "speaking")][expr], fear_speaking[expr] / 3)
    assert np.allclose(third[("fear", "speaking")][speech], fear_speaking[speech])
    with pytest.raises(ValueError, match="rig-gain"):
        template_poses(1.5)


@pytest.mark.skipif(missing_reason() is not None, reason=str(missing_reason()))
def test_the_classifier_reads_happy_fear_and_disgust_templates_on_the_virtual_face():
    from morpheus.perform.virtual_render import PhotoVirtualFace

    poses = {k: c for k, c in template_poses().items()
             if k[0] in ("neutral", "happy", "fear", "disgust")}
    face = PhotoVirtualFace()
    frames = {k: face.render(c) for k, c in poses.items()}
    readings = dict(zip(frames, read_expressions(list(frames.values()))))
    got = {k: (r.label, round(r.probs[r.label], 2)) for k, r in readings.items()}
    for emotion in ("happy", "fear", "disgust"):
        for pose in POSES:
            assert got[(emotion, pose)][0] == emotion, got
    assert got[("neutral", "still")][0] == "neutral", got


def test_template_scores_count_the_four_emotions_in_both_poses():
    class R:  # a reading of a face with one label
        face = True

        def __init__(self, label):
            self.label, self.probs = label, {label: 0.9}

    labels = {("neutral", "still"): "neutral", ("neutral", "speaking"): "happy"}
    for e in ("happy", "angry", "disgust", "fear", "sad", "surprise"):
        for pose in POSES:
            labels[(e, pose)] = e if e != "angry" else "disgust"
    f = score({k: R(v) for k, v in labels.items()})
    assert f["template_accuracy"] == 0.75 and f["per_emotion"]["angry"] == 0.0
    assert f["neutral_read_as"] == {"still": "neutral", "speaking": "happy"}
