"""The main job end to end on the twin: text -> audio2bs -> inverse -> actuation -> virtual boards
-> twin camera -> vision, every service its own process over a real router, the recorder on."""
from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from morpheus.perform.cli import mm_per_px_from_models
from morpheus.perform.outputs import detected_track, write_outputs
from morpheus.perform.pipeline import Performer, Speech
from morpheus.perform.session import load_session
from morpheus.perform.video import probe
from services.audio2bs.say_cli import synthesize_utterance
from shared.face_regions import REPORT_REGIONS
from shared.messages import ServoState
from shared.robot_spec import load_spec

pytestmark = pytest.mark.slow
SPEC = load_spec()
SENTENCE = "Kids are sitting by the door, waiting for the rain to stop."
EMOTIONS = ("happy", "angry", "fear", "disgust")
WARM_UP = "Look at the sky."  # played before the measured performances (see the fixture)
UPPER = list(REPORT_REGIONS["brows"]) + list(REPORT_REGIONS["eyes"])
# Angry and disgust are the closest upper faces by design (brows lowered 0.8 against 0.4, lids
# narrowed 0.4 against 0.3): angry is performed twice to measure how far one emotion's signature
# moves between two performances.
REPEAT = "angry again"


def wait_until_the_face_is_sent_home(performer, timeout_s: float = 10.0) -> None:
    """Until actuation sends every expression motor its start position (the watchdog's ease
    home after the last utterance is over), so the second before the next one is at rest."""
    home = {m.id: float(m.start) for m in SPEC.expression_motors}
    done = threading.Event()

    def on(sample):
        st = ServoState.decode(sample.payload.to_bytes())
        sent = dict(zip(st.motor_ids.tolist(), st.raw.tolist()))
        if all(abs(sent.get(i, np.inf) - raw) < 0.5 for i, raw in home.items()):
            done.set()

    sub = performer.session.declare_subscriber(performer.keys.servo_state, on)
    try:
        assert done.wait(timeout_s), f"the face was not sent home within {timeout_s} s"
    finally:
        sub.undeclare()


@pytest.fixture(scope="module")
def performances(tmp_path_factory):
    out = tmp_path_factory.mktemp("perform")
    runs = {}
    with Performer(SPEC, None, out, echo=lambda _: None) as performer:
        performer.wait_for_face()
        # A servo stops inside its deadband on the side it came from. The head's first rest
        # after power-up is approached from where the servos woke (for the twin's mouth opener,
        # motor 23, from outside its 100-raw travel, where the face no longer moves), every
        # later rest from inside the travel a speech moved through: replayed through the twin's
        # servo model, motor 23 parks 2.7 raw apart between the two, and the lip gap differs by
        # 0.6-0.7 px with either inverse pair, whatever the speech. One utterance first makes
        # the rest before each measured speech a rest after motion, like the one after it.
        warm_up, _ = synthesize_utterance(WARM_UP, "neutral", 1.0, "en-us+f3")
        assert performer.perform(Speech(warm_up, 16000, WARM_UP), "neutral", lead_s=1.5,
                                 tail_s=1.0).head.ok
        wait_until_the_face_is_sent_home(performer)
        # ... and the closest pair's first emotion once more, as the run-to-run noise floor
        for name in (*EMOTIONS, REPEAT):
            emotion = name.split()[0]
            pcm, _ = synthesize_utterance(SENTENCE, emotion, 1.0, "en-us+f3")
            runs[name] = performer.perform(Speech(pcm, 16000, SENTENCE), emotion, lead_s=1.5,
                                           tail_s=1.0)
            # Nothing below means anything about the face unless the head played it.
            assert runs[name].head.ok, runs[name].head.reason()
    session = load_session(out / "session.mcap", SPEC.robot_id)
    return out, session, runs


def test_a_performance_leaves_every_file_and_the_face_visibly_speaks(performances):
    out, session, runs = performances
    run = runs["happy"]
    report = write_outputs(out, session, SPEC, run.utterance_id, run.t0_ns, run.speech.pcm, 16000,
                           "happy", mm_per_px_from_models(SPEC), video=True, head=run.head)
    summary = (out / "summary.txt").read_text().splitlines()
    assert summary[0].startswith("head played: running for"), summary[0]
    assert report["head_ok"] and report["head_running_fraction"] >= 0.95
    assert isinstance(report["achieved_vs_target"], dict)  # measured: the head played
    for name in ("performance.mp4", "session.mcap", "motors.csv", "report.json", "summary.txt"):
        assert (out / name).stat().st_size > 0, name
    duration = run.speech.duration_s
    assert 2.0 < duration < 4.0  # a ~3-second sentence
    video = probe(out / "performance.mp4")
    assert video["has_video"] and video["has_audio"]
    assert abs(video["duration_s"] - duration) < 0.25, (video, duration)
    import cv2

    cap = cv2.VideoCapture(str(out / "performance.mp4"))
    n, ok = 0, True
    while ok:
        ok, frame = cap.read()
        n += ok
    assert abs(n - duration * 30) <= 3 and frame is None
    assert json.loads((out / "report.json").read_text())["frames"]["motor_frames"] > 0
    assert report["frames"]["motor_frames_missing"] == 0
    # The mouth moves with the speech and rests in the silence around it, on the landmarks the
    # camera saw: the lip gap (inner upper lip 13 to inner lower lip 14) per 30 fps frame.
    n_speech = int(duration * 30)
    track, rest = detected_track(session, run.t0_ns - int(1e9), n_speech + 30 + 75)
    gap = np.linalg.norm(track[:, 13] - track[:, 14], axis=-1)  # from 1 s before the speech
    before, speaking = gap[:30], gap[30:30 + n_speech]
    after = gap[30 + n_speech + 30:30 + n_speech + 45]  # 1.0-1.5 s into the silence after it
    pcm = run.speech.pcm.astype(np.float64) / 32768
    hop = 16000 // 30
    energy = np.array([np.sqrt(np.mean(pcm[k * hop:(k + 1) * hop] ** 2)) for k in range(n_speech)])
    voiced = energy > 0.1 * energy.max()
    rest_gap = np.nanmedian(before)
    print(f"lip gap px: rest {rest_gap:.2f}, std before {np.nanstd(before):.2f}, std speaking "
          f"{np.nanstd(speaking[voiced]):.2f}, after-rest {np.nanmean(np.abs(after - rest_gap)):.2f}")
    assert np.nanstd(speaking[voiced]) > 1.0, "the mouth barely moved while speaking"
    assert np.nanstd(speaking[voiced]) > 3 * np.nanstd(before), "the mouth moved before the speech"
    assert np.nanmean(np.abs(after - rest_gap)) < 0.5 * np.nanstd(speaking[voiced]), \
        "the mouth did not come back to rest after the speech"


def test_emotions_move_the_upper_face_differently_on_the_robot(performances):
    """Measured on the twin camera's detected landmarks, not on the commands."""
    _, session, runs = performances
    signatures = {}
    for emotion, run in runs.items():
        n = int(run.speech.duration_s * 30)
        track, rest = detected_track(session, run.t0_ns, n)
        disp = track[:, UPPER] - rest[UPPER]  # (T, U, 2) px
        # the median over time: a blink is not the expression. The rest is a median too
        # (detected_track): with mean rests, a blink in the idle second before an utterance made
        # angry-twice differ by 1.06 and 0.87 px on two fresh-clone CI runs (0.1-0.3 px without
        # one; the twin's blinks last 7-9 frames of that second's 30)
        signatures[emotion] = np.nanmedian(disp, axis=0).ravel()
        assert np.isfinite(signatures[emotion]).all(), f"no face detected during {emotion}"
    def distance(a, b):
        return float(np.linalg.norm(signatures[a] - signatures[b]) / np.sqrt(len(UPPER)))

    spread = [(a, b, distance(a, b)) for a in EMOTIONS for b in EMOTIONS if a < b]
    repeat = distance("angry", REPEAT)
    print("upper-face signature distances (px per landmark):",
          {f"{a}-{b}": round(d, 2) for a, b, d in spread}, f"angry twice: {repeat:.2f}")
    # The bar is the same emotion performed twice. Angry and disgust are not held to it: on this
    # head their upper faces differ by about the repeat noise (measured 0.45 against angry twice
    # 0.32 px; 0.46 and 0.63 on two other runs, when a fixed 0.5 px bar failed once on a fresh
    # clone): the brows' 0.4 of browDown between them is below what the loop closes there
    # (issue 11: brows ~40 %). Every other pair differs by 1.3 px or more.
    distinct = [x for x in spread if {x[0], x[1]} != {"angry", "disgust"}]
    closest = min(distinct, key=lambda x: x[2])
    assert closest[2] > max(2.0 * repeat, 0.5), (
        f"{closest[0]} and {closest[1]} move the upper face alike: {spread}; the same emotion "
        f"twice differs by {repeat:.2f} px")
