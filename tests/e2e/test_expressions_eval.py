"""`morpheus eval expressions` scoring: what counts as recognised, and the independent classifier
(face-api's expression network in tools/js) on frames whose expression is known."""
import json
import subprocess
import sys

import numpy as np
import pytest

from morpheus.expressions.classifier import Reading, missing_reason, parse_line, read_expressions
from morpheus.expressions.evaluate import frame_labels, score_readings, scored_instants
from twin.camera import IDENTITIES, crop_photo, load_photo, rest_face


def test_a_frame_is_recognised_only_when_the_top_label_is_the_asked_emotion():
    labels = {"happy": ["happy", "happy", "neutral", "no_face"],
              "angry": ["sad", "angry"],
              "neutral": ["happy", "neutral", "happy"]}
    got = score_readings(labels)
    assert got["accuracy"]["happy"] == 0.5  # the frame without a face counts against it
    assert got["accuracy"]["angry"] == 0.5
    assert got["accuracy"]["mean"] == 0.5  # over the paper's four that were asked; not neutral
    assert got["neutral_read_as"] == {"label": "happy", "share": 0.667}
    assert got["confusion"]["happy"] == {"happy": 0.5, "neutral": 0.25, "no_face": 0.25}


def test_the_classifier_labels_map_onto_the_papers_emotion_names():
    line = ('{"face":true,"score":0.99,"box":[1,2,3,4],"expressions":{"neutral":0.1,"happy":0,'
            '"sad":0,"angry":0,"fearful":0.8,"disgusted":0.1,"surprised":0}}')
    r = parse_line(line)
    assert r.label == "fear" and r.box == (1, 2, 3, 4)
    assert frame_labels([r, Reading(False)]) == ["fear", "no_face"]


def test_scored_instants_leave_out_the_utterances_onset_and_release():
    k = scored_instants(90, 12)  # 3 s at 30 fps
    assert len(k) == 12 and k[0] == 9 and k[-1] == 80


def test_classifier_reads_the_smiling_astronaut_happy_hopper_neutral_and_no_face_in_grey():
    reason = missing_reason()
    if reason:
        pytest.skip(reason)
    smiling = crop_photo(load_photo(IDENTITIES["astronaut"]), IDENTITIES["astronaut"], 480)
    calm, _ = rest_face("hopper", 480)
    grey = np.full_like(calm, 128)
    readings = read_expressions([smiling, calm, grey])
    got = score_readings({"happy": frame_labels(readings[:1]),
                          "neutral": frame_labels(readings[1:2]),
                          "fear": frame_labels(readings[2:])})
    assert got["accuracy"]["happy"] == 1.0, readings[0].probs
    assert got["neutral_read_as"]["label"] == "neutral", readings[1].probs
    assert got["confusion"]["fear"] == {"no_face": 1.0}


@pytest.mark.slow
def test_eval_expressions_command_scores_every_frame_of_both_halves_through_the_services(tmp_path):
    """The command end to end, through the real services on the twin's neutral identity (with
    its skin folds on, `--twin-folds 1`): one sentence, the control and happy, 5 frames a half
    (~35 s). It asserts what the command must do (play both, find the face in every robot and
    every virtual frame, read every frame with the classifier's labels, write the report and
    picture), not what the face achieves: those are the figures it
    measures, and they are short of the aims (a fresh-clone run read the twin's happy as disgust
    in 5 of 5 frames while the neutral control read neutral 3 of 5; the dev run had happy happy)."""
    reason = missing_reason()
    if reason:
        pytest.skip(reason)
    res = subprocess.run([sys.executable, "-m", "morpheus", "eval", "expressions", "--emotions",
                          "happy,neutral", "--sentences", "1", "--frames", "5",
                          "--twin-folds", "1", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    last = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(last) >= {"robot_accuracy", "virtual_accuracy", "neutral_read_as", "confusion"}
    report = json.loads((tmp_path / "report.json").read_text())
    figures = report["figures"]
    assert figures["utterances_played"] == 2 and figures["face"] == "twin hopper"
    assert figures["twin_folds"] == 1.0
    labels = set(figures["labels"])
    assert [r["emotion"] for r in report["runs"]] == ["happy", "neutral"]
    for run in report["runs"]:
        assert len(run["robot"]) == len(run["virtual"]) == 5
        assert set(run["robot"]) <= labels, run  # the twin's face is found in every frame
        assert set(run["virtual"]) <= labels  # and a face in every virtual frame (the photo)
    assert last["neutral_read_as"]["label"] in labels
    assert 0 <= last["robot_accuracy"]["mean"] <= 1
    assert (tmp_path / "expressions.png").stat().st_size > 0
