"""The forced aligner against espeak-ng's exact phoneme timings (pocketsphinx runs on every clone:
it is in the audio2bs extras and ships its model)."""
from __future__ import annotations

import numpy as np
import pytest

from services.audio2bs import features
from services.audio2bs.align import PAUSE, Aligner, normalise_text, onset_errors, spoken_mask
from services.audio2bs.espeak import Phoneme, synthesize
from services.audio2bs.groundtruth import ground_truth, phoneme_visemes
from shared.blendshapes import INDEX
from shared.speech import SAMPLE_RATE

SENTENCES = ("we are going to the beach tomorrow", "please close the door behind you",
             "nobody answered the phone")


@pytest.fixture(scope="module")
def aligner() -> Aligner:
    return Aligner()


def _speech(text: str):
    sp = synthesize(text)
    return sp, features.resample(sp.pcm, sp.sample_rate)


def test_aligned_onsets_match_espeak_timings_within_30_ms(aligner):
    """Measured (2026-12-21) on these three sentences (55 onsets): median 11 ms, 95th percentile
    30 ms, 95 % within 30 ms; on all 20 fixed corpus sentences x voices en-us and
    en-us+f3 (643 onsets): median 8.2 ms, p95 44 ms, 88 % within 30 ms. The misses are mostly stop consonants, whose onset pocketsphinx puts at
    the closure and espeak-ng nearer the burst (docs/audio2bs-real-speech.md)."""
    errors, n_ref = [], 0
    for text in SENTENCES:
        sp, pcm = _speech(text)
        a = aligner.align(pcm, text)
        assert a.method == "forced"
        e = onset_errors(sp.phonemes, a.phonemes)
        n_ref += sum(phoneme_visemes(p.name) != ("sil",) for p in sp.phonemes)
        errors.extend(e)
    e = np.array(errors)
    assert len(e) >= 0.8 * n_ref  # most phones found, in order, with the right mouth shape
    assert np.median(e) <= 0.015
    assert np.mean(e <= 0.030) >= 0.85
    assert np.percentile(e, 95) <= 0.050


def test_silence_around_speech_becomes_pauses_that_close_the_mouth(aligner):
    sp, pcm = _speech("look at the sky")
    pad = np.zeros(SAMPLE_RATE // 2, np.float32)  # 0.5 s of silence either side
    a = aligner.align(np.concatenate([pad, pcm, pad]), "look at the sky")
    spoken = [p for p in a.phonemes if p.name != PAUSE]
    assert spoken[0].start_s >= 0.45
    assert spoken[-1].end_s <= 0.5 + len(pcm) / SAMPLE_RATE + 0.05
    assert a.phonemes[0] == Phoneme(PAUSE, 0.0, spoken[0].start_s)
    assert a.phonemes[-1].name == PAUSE
    assert a.phonemes[-1].end_s == pytest.approx(1 + len(pcm) / SAMPLE_RATE)
    assert all(b.start_s >= a_.end_s - 1e-9 for a_, b in zip(a.phonemes, a.phonemes[1:]))
    k = features.num_frames(len(pcm) + 2 * len(pad))
    jaw = ground_truth(a.phonemes, k, "neutral", 1.0)[:, INDEX["jawOpen"]]
    assert jaw[:10].max() < 0.01 and jaw[-10:].max() < 0.01  # at rest in the silences
    assert jaw[20:-20].max() > 0.3  # open while speaking
    mask = spoken_mask(a.phonemes, k, 30.0)
    assert not mask[:13].any() and not mask[-13:].any()
    assert mask[20:-20].mean() > 0.7


def test_unknown_word_falls_back_to_phone_recognition_and_names_it(aligner, caplog):
    sp, pcm = _speech("look at the sky")
    a = aligner.align(pcm, "look at the skyzzq")
    assert a.method == "phones"
    assert a.unknown_words == ("skyzzq",)
    assert "skyzzq" in caplog.text
    assert sum(p.name != PAUSE for p in a.phonemes) >= 4  # the phone recogniser hears speech


def test_hyphenated_words_missing_from_the_dictionary_are_aligned_as_their_parts(aligner):
    sp, pcm = _speech("please re-enter your password")
    a = aligner.align(pcm, "please re-enter your password")
    assert a.method == "forced"
    assert [w for w, _, _ in a.words] == ["please", "re", "enter", "your", "password"]


def test_transcripts_are_normalised_to_dictionary_words():
    assert normalise_text("Press 1, or # [beep].") == ["press", "one", "or", "pound"]
    assert normalise_text("Please leave your message (simple tone sound plays)") == [
        "please", "leave", "your", "message"]
    assert normalise_text("Don't call *.") == ["don't", "call", "star"]
