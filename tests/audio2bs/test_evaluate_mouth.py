"""The mouth metrics of `morpheus eval audio2bs` on constructed arrays: what a perfect, a halved
and a silent prediction score."""
from __future__ import annotations

import numpy as np
import pytest

from services.audio2bs.espeak import Phoneme
from services.audio2bs.evaluate import (
    bilabial_closure_rate,
    bilabial_closures,
    jaw_peak_ratio,
    pearson,
    rms_envelope,
)
from services.audio2bs.groundtruth import ground_truth
from shared.blendshapes import INDEX
from shared.speech import FPS, SAMPLE_RATE

# "mama, papa" with pauses: /m/, /p/ are the bilabials, the vowels open the jaw
PHONEMES = (Phoneme("_", 0.0, 0.2), Phoneme("m", 0.2, 0.3), Phoneme("'a", 0.3, 0.45),
            Phoneme("m", 0.45, 0.55), Phoneme("a", 0.55, 0.7), Phoneme("_:", 0.7, 0.9),
            Phoneme("p", 0.9, 0.98), Phoneme("'a", 0.98, 1.15), Phoneme("p", 1.15, 1.23),
            Phoneme("a", 1.23, 1.4), Phoneme("_", 1.4, 1.6))
K = int(1.6 * FPS)


@pytest.fixture(scope="module")
def truth() -> np.ndarray:
    return ground_truth(PHONEMES, K, "neutral", 1.0)


def test_a_perfect_prediction_scores_ratio_one_and_closes_every_bilabial(truth):
    assert jaw_peak_ratio([truth, truth], [truth, truth]) == pytest.approx(1.0)
    pairs = bilabial_closures(truth, truth, PHONEMES)
    assert len(pairs) == 4
    assert bilabial_closure_rate(pairs) == 1.0
    assert pearson(truth[:, INDEX["jawOpen"]], truth[:, INDEX["jawOpen"]]) == pytest.approx(1.0)


def test_a_halved_prediction_scores_half_the_peaks_and_no_closure(truth):
    half = truth * 0.5
    assert jaw_peak_ratio([half], [truth]) == pytest.approx(0.5)
    assert bilabial_closure_rate(bilabial_closures(half, truth, PHONEMES)) == 0.0
    # correlation does not see the scale: a halved mouth still moves in time with the truth
    assert pearson(half[:, INDEX["jawOpen"]], truth[:, INDEX["jawOpen"]]) == pytest.approx(1.0)


def test_closing_the_lips_on_only_the_p_phonemes_scores_half_the_bilabials(truth):
    pred = truth.copy()
    m_frames = slice(int(0.2 * FPS), int(0.6 * FPS))  # the two /m/s
    for name in ("mouthClose", "mouthPressLeft", "mouthPressRight"):
        pred[m_frames, INDEX[name]] = 0.0
    assert bilabial_closure_rate(bilabial_closures(pred, truth, PHONEMES)) == pytest.approx(0.5)


def test_correlation_is_undefined_for_a_mouth_that_never_moves(truth):
    assert pearson(np.zeros(K), truth[:, INDEX["jawOpen"]]) is None
    assert pearson(-truth[:, INDEX["jawOpen"]], truth[:, INDEX["jawOpen"]]) == pytest.approx(-1)
    with pytest.raises(ValueError, match="equal lengths"):
        pearson(np.zeros(3), np.zeros(4))


def test_jaw_peak_ratio_refuses_a_truth_that_never_opens():
    z = np.zeros((10, 33), np.float32)
    with pytest.raises(ValueError, match="never opens"):
        jaw_peak_ratio([z], [z])


def test_rms_envelope_follows_the_voice_at_the_frame_times():
    t = np.arange(SAMPLE_RATE) / SAMPLE_RATE  # 1 s: silence, a 0.5-amplitude tone, silence
    pcm = np.where((t >= 0.3) & (t < 0.7), 0.5 * np.sin(2 * np.pi * 200 * t), 0.0)
    env = rms_envelope(pcm.astype(np.float32), int(FPS))
    assert env.shape == (FPS,)
    assert env[:7].max() < 1e-6 and env[23:].max() < 1e-6  # frames 0-6, 23-29 are silent
    assert env[12:18] == pytest.approx(0.5 / np.sqrt(2), rel=1e-3)  # a sine's RMS


def test_held_out_evaluation_reports_jaw_peaks_and_lip_closures_of_the_shipped_model(model,
                                                                                     heldout):
    """The keys `morpheus eval audio2bs` adds, on the session's small held-out set (28 clips)
    packed as a split the way corpus.pack stores one."""
    from services.audio2bs.corpus import Split, pack
    from services.audio2bs.evaluate import evaluate_model

    d = pack([it for it, _ in heldout], [r for _, r in heldout])
    split = Split(**{k: d[k] for k in ("mel", "mel_off", "bs", "bs_off", "emotion", "intensity",
                                       "voice", "sentence", "group", "text", "pcm", "pcm_off")})
    phonemes = [tuple(Phoneme(*p) for p in r["phonemes"]) for _, r in heldout]
    out = evaluate_model(model, split, range(len(split)), None, phonemes=phonemes)
    assert out["n_bilabials"] >= 28  # "beach", "tomorrow", ... in every emotion
    assert 0.3 < out["jaw_peak_ratio"] < 1.5
    assert 0.0 <= out["bilabial_closure_rate"] <= 1.0
    assert out["lve_mm"] < 2.5  # the existing keys are still there


def test_a_labelled_stream_scores_the_utterance_modes_lve_and_reports_it_by_time(model, heldout):
    """With the emotion given, streaming in 100 ms chunks decodes the same frames as the whole
    clip (the look-ahead is bounded, not approximated), so stream_lve_mm_label equals the
    label-controlled utterance LVE; the spans split the same frames by time since the start."""
    from services.audio2bs.corpus import Split, pack
    from services.audio2bs.evaluate import evaluate_model, stream_lve

    items = heldout[:6]
    d = pack([it for it, _ in items], [r for _, r in items])
    split = Split(**{k: d[k] for k in ("mel", "mel_off", "bs", "bs_off", "emotion", "intensity",
                                       "voice", "sentence", "group", "text", "pcm", "pcm_off")})
    idx = range(len(split))
    clip = evaluate_model(model, split, idx, None, emotion_mode="label")
    stream = stream_lve(model, split, idx, None, emotion_mode="label")
    assert stream["stream_lve_mm"] == pytest.approx(clip["lve_mm"], rel=1e-4)
    assert set(stream["stream_lve_mm_by_time"]) >= {"0-1s", "1-2s"}
    assert all(v > 0 for v in stream["stream_lve_mm_by_time"].values())
