"""Emotion recognised from prosody relative to the speaker: the features, the baseline, the
forest shipped as arrays, and the runtime's use of it."""
import io
from dataclasses import replace

import numpy as np
import pytest
import torch

from services.audio2bs import prosody
from services.audio2bs.espeak import Prosody, synthesize
from services.audio2bs.features import resample
from services.audio2bs.prosody import PROSODY_DIM, SpeakerBaseline, prosody_features
from services.audio2bs.recognise import (
    EmotionRecogniser,
    Forest,
    RecogniserConfig,
    sharpen,
    train_recogniser,
    voice_normalised,
)
from shared.emotions import EMOTION_INDEX, EMOTIONS
from shared.speech import SAMPLE_RATE


def _speech(pitch: int, text: str = "the old man found a red balloon") -> np.ndarray:
    s = synthesize(text, Prosody(voice="en-us+m1", pitch=pitch))
    return resample(s.pcm, s.sample_rate)


def test_prosody_features_follow_the_voice_pitch_and_survive_silence():
    low, high = prosody_features(_speech(20)), prosody_features(_speech(80))
    f0 = prosody._SCALARS.index("f0_mean")
    assert low.shape == high.shape == (PROSODY_DIM,)
    # espeak-ng's pitch 20 -> 80 is well over 4 semitones: log2 F0 rises by more than 1/3
    assert high[f0] - low[f0] > 1 / 3
    silent = prosody_features(np.zeros(SAMPLE_RATE, np.float32))
    assert np.all(silent == 0) and np.all(np.isfinite(low))


def test_a_speaker_baseline_moves_from_the_population_to_the_speaker():
    prior_mean, prior_std = np.zeros(3, np.float32), np.ones(3, np.float32)
    b = SpeakerBaseline(prior_mean, prior_std, prior_utterances=3, window=50)
    assert np.allclose(b.normalise(np.array([1, 2, 3])), [1, 2, 3])  # not heard yet: population
    rng = np.random.default_rng(0)
    for _ in range(200):
        b.add(np.array([10, 20, 30]) + rng.normal(0, 0.5, 3))
    assert len(b.seen) == 50  # only the recent utterances count
    centre, spread = b.centre_spread()
    assert np.allclose(centre, [10 * 50 / 53, 20 * 50 / 53, 30 * 50 / 53], atol=0.3)
    assert np.all(spread < 1.0)


def test_the_forest_as_arrays_gives_scikit_learns_posteriors():
    from sklearn.ensemble import RandomForestClassifier

    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 5)).astype(np.float32)
    y = (x[:, 0] > 0).astype(int) * 2 + (x[:, 1] > 0.5)  # classes 0..3 of the 7
    rf = RandomForestClassifier(n_estimators=7, min_samples_leaf=3, random_state=0).fit(x, y)
    forest = Forest.from_sklearn(rf)
    q = rng.normal(size=(50, 5)).astype(np.float32)
    ours = np.stack([forest.predict_proba(v) for v in q])
    theirs = rf.predict_proba(q)
    assert ours.shape == (50, len(EMOTIONS))
    assert np.allclose(ours[:, :4], theirs, atol=1e-6) and np.all(ours[:, 4:] == 0)


def _voices(n_voices: int, per_emotion: int, seed: int):
    """Synthetic prosody vectors: each voice has its own offset (much larger than the emotions'
    differences), each emotion shifts a few features from that voice's own level."""
    rng = np.random.default_rng(seed)
    emotion_shift = np.random.default_rng(99).normal(0, 1.0, (len(EMOTIONS), PROSODY_DIM))
    vecs, labels, voices = [], [], []
    for v in range(n_voices):
        offset = rng.normal(0, 4.0, PROSODY_DIM)
        for e in range(len(EMOTIONS)):
            for _ in range(per_emotion):
                vecs.append(offset + emotion_shift[e] + rng.normal(0, 0.6, PROSODY_DIM))
                labels.append(e)
                voices.append(v)
    return np.asarray(vecs, np.float32), np.asarray(labels), np.asarray(voices)


def test_emotion_is_recognised_relative_to_a_new_speakers_baseline():
    vecs, labels, voices = _voices(6, 8, seed=0)
    rec = train_recogniser(vecs, labels, voices, RecogniserConfig(trees=40, min_leaf=2))
    test, test_labels, test_voices = _voices(2, 6, seed=1)  # voices never trained on
    judged = voice_normalised(test, test_voices, rec.prior_mean, rec.prior_std,
                              rec.cfg.prior_utterances, leave_one_out=True)
    with_baseline = np.mean([rec.forest.predict_proba(x).argmax() == y
                             for x, y in zip(judged, test_labels)])
    cold = np.mean([rec.probabilities(x).argmax() == y for x, y in zip(test, test_labels)])
    assert with_baseline >= 0.9
    assert cold < with_baseline - 0.3  # the same recogniser without the speaker is lost


def test_the_recogniser_round_trips_through_a_weights_only_checkpoint():
    vecs, labels, voices = _voices(3, 4, seed=2)
    rec = train_recogniser(vecs, labels, voices, RecogniserConfig(trees=5, min_leaf=2))
    buf = io.BytesIO()
    torch.save({"emotion_recogniser": rec.to_state()}, buf)
    buf.seek(0)
    back = EmotionRecogniser.from_state(torch.load(buf, weights_only=True)["emotion_recogniser"])
    assert np.array_equal(back.probabilities(vecs[0]), rec.probabilities(vecs[0]))
    assert back.power == rec.power
    with pytest.raises(ValueError, match="refit"):
        EmotionRecogniser.from_state({**rec.to_state(), "version": 99})
    old = {k: v for k, v in rec.to_state().items() if k != "power"}  # before calibration
    assert EmotionRecogniser.from_state({**old, "version": 1}).power == 1.0


def test_sharpening_keeps_the_winner_and_sums_to_one():
    p = np.array([0.1, 0.5, 0.2, 0.05, 0.05, 0.05, 0.05], np.float32)
    assert sharpen(p, 1.0) is p
    q = sharpen(p, 4.0)
    assert q.argmax() == 1 and q[1] > 0.95 and abs(q.sum() - 1) < 1e-6


def test_calibration_sharpens_an_unsure_forest_and_lowers_the_loss_on_new_voices():
    vecs, labels, voices = _voices(6, 8, seed=0)
    cfg = RecogniserConfig(trees=40, min_leaf=12)  # big leaves: smoothed, unsure posteriors
    rec = train_recogniser(vecs, labels, voices, cfg)
    raw = train_recogniser(vecs, labels, voices, replace(cfg, calibrate=False))
    assert rec.power > 1 and raw.power == 1
    test, test_labels, test_voices = _voices(2, 6, seed=1)  # voices never trained on
    judged = voice_normalised(test, test_voices, rec.prior_mean, rec.prior_std,
                              rec.cfg.prior_utterances, leave_one_out=True)

    def log_loss(r):
        return -np.mean([np.log(sharpen(r.forest.predict_proba(x), r.power)[y] + 1e-9)
                         for x, y in zip(judged, test_labels)])

    assert log_loss(rec) < log_loss(raw)


def test_auto_emotion_uses_the_recogniser_and_the_speaker_remembers_what_it_heard(model):
    """The runtime: `auto` takes the recogniser's posterior (the decoder gets the label
    embeddings it weights), each speaker's baseline grows by one utterance per clip or stream,
    and labelled speech leaves the baseline alone."""
    from services.audio2bs.runtime import Audio2BS

    vecs, labels, voices = _voices(3, 4, seed=3)
    rec = train_recogniser(vecs, labels, voices, RecogniserConfig(trees=5, min_leaf=2))
    m = Audio2BS(model.net, model.mean, model.std, recogniser=rec, max_seconds=60)
    x = _speech(50)
    r = m.utterance(x, SAMPLE_RATE, speaker="robot-a")
    assert np.allclose(r.probabilities, rec.probabilities(prosody_features(x)), atol=1e-6)
    assert r.emotion == EMOTIONS[int(r.probabilities.argmax())]
    assert len(m.baseline("robot-a").seen) == 1 and not m.baseline("robot-b").seen
    m.utterance(x, SAMPLE_RATE, emotion="happy", speaker="robot-a")
    assert len(m.baseline("robot-a").seen) == 1
    st = m.stream(speaker="robot-a")
    for i in range(0, len(x), 1600):
        st.push(x[i:i + 1600])
    st.finish()
    assert len(m.baseline("robot-a").seen) == 2
    assert st.recognised in EMOTIONS and EMOTION_INDEX[st.recognised] == st.probabilities.argmax()
