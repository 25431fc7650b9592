"""The proposed emotion templates are FACS prototypes, and on the rig's virtual face (its
expression shapes 1.5x) the independent classifier reads them as the emotion asked; the shipped
ones it reads only in part (`morpheus eval templates`)."""
import numpy as np
import pytest

from morpheus.expressions.classifier import missing_reason, read_expressions
from morpheus.expressions.templates import (
    POSES,
    scaled_rig,
    score,
    template_poses,
)
from services.audio2bs.groundtruth import FACS_TEMPLATES, template_vector, viseme_vector
from shared.blendshapes import EXPRESSION_SHAPES, INDEX
from shared.virtual_face import default_rig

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
    return all(FACS_TEMPLATES[emotion].get(n, 0.0) >= 0.3 for n in names) and bool(names)


@pytest.mark.parametrize("emotion", sorted(PROTOTYPES))
def test_each_template_carries_every_action_unit_of_its_facs_prototype(emotion):
    missing = [au for au in PROTOTYPES[emotion] if not _active(emotion, au)]
    assert not missing, f"{emotion} lacks {missing}"
    assert template_vector("neutral", FACS_TEMPLATES).sum() == 0.0


def test_the_speaking_pose_adds_the_vowel_and_the_rig_gain_scales_only_expression_shapes():
    facs = template_poses("facs")
    fear = template_vector("fear", FACS_TEMPLATES)
    assert np.allclose(facs[("fear", "still")], fear)
    assert facs[("fear", "speaking")][INDEX["jawOpen"]] == pytest.approx(
        fear[INDEX["jawOpen"]] + viseme_vector("@")[INDEX["jawOpen"]])
    assert np.allclose(template_poses()[("happy", "still")], template_vector("happy"))
    rig, big = default_rig(), scaled_rig(1.5)
    expr = [INDEX[n] for n in EXPRESSION_SHAPES]
    speech = [i for i in range(33) if i not in expr]
    assert "browDownLeft" in EXPRESSION_SHAPES and "jawOpen" not in EXPRESSION_SHAPES
    assert np.allclose(big.basis[expr], 1.5 * rig.basis[expr])
    assert np.array_equal(big.basis[speech], rig.basis[speech])
    with pytest.raises(ValueError, match="rig-gain"):
        scaled_rig(0.0)


@pytest.mark.skipif(missing_reason() is not None, reason=str(missing_reason()))
def test_the_classifier_reads_the_facs_templates_on_a_stronger_rig_and_not_the_shipped_fear():
    from morpheus.perform.virtual_render import PhotoVirtualFace

    stronger, shipped = PhotoVirtualFace(rig=scaled_rig(1.5)), PhotoVirtualFace()
    keep = ("neutral", "happy", "fear", "disgust")
    frames = {("facs", emotion, pose): stronger.render(c)
              for (emotion, pose), c in template_poses("facs").items() if emotion in keep}
    frames[("shipped", "fear", "still")] = shipped.render(template_poses()[("fear", "still")])
    readings = dict(zip(frames, read_expressions(list(frames.values()))))
    got = {k: (r.label, round(r.probs[r.label], 2)) for k, r in readings.items()}
    for emotion in ("happy", "fear", "disgust"):
        for pose in POSES:
            assert got[("facs", emotion, pose)][0] == emotion, got
    assert got[("facs", "neutral", "still")][0] == "neutral", got
    assert got[("shipped", "fear", "still")][0] != "fear", got  # what the proposal is for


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
