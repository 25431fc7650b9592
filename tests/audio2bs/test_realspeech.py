"""Real recordings: transcripts, the split by name, the cache, and the eval without them.

The Asterisk packages are not fetched here (apt is a one-time step); a cache is built the way
`fetch` lays it out, with a synthesized sentence stored as an 8 kHz WAV like the prompts."""
from __future__ import annotations

import json
import wave
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from services.audio2bs import features, realspeech
from services.audio2bs.espeak import synthesize
from services.audio2bs.evaluate import REAL_KEYS, evaluate_real, real_speech_report
from services.audio2bs.realspeech import (
    RealSpeechMissing,
    Recording,
    exclusion_reason,
    parse_transcript,
    split_of,
)

TRANSCRIPT = """; Core Asterisk Sounds in English

auth-thankyou: Thank you.
beep: [this is a simple beep tone]
silence/1: (1 second of silence)
demo-instruct: dial 1234 now
vm-next: Press 6 to play the next message.
"""


def test_transcript_lines_become_names_and_texts():
    t = parse_transcript(TRANSCRIPT)
    assert t["auth-thankyou"] == "Thank you."
    assert t["silence/1"] == "(1 second of silence)"
    assert len(t) == 5


def test_prompts_without_speech_or_with_ambiguous_numbers_are_excluded_with_a_reason():
    t = parse_transcript(TRANSCRIPT)
    assert exclusion_reason(t["beep"]).startswith("no speech")
    assert exclusion_reason(t["silence/1"]).startswith("no speech")
    assert "number" in exclusion_reason(t["demo-instruct"])
    assert exclusion_reason(t["vm-next"]) is None  # a single digit has one spoken form


def test_split_depends_on_the_name_alone_and_holds_out_about_the_fraction():
    names = [f"prompt-{i}" for i in range(2000)]
    first = [split_of(n, 0.2) for n in names]
    assert first == [split_of(n, 0.2) for n in names]
    assert 0.17 < first.count("eval") / len(names) < 0.23
    assert split_of("vm-intro", 0.2) == split_of("vm-intro", 0.2)


def test_missing_recordings_say_how_to_fetch_them(tmp_path):
    with pytest.raises(RealSpeechMissing, match="python -m services.audio2bs.realspeech"):
        realspeech.load_manifest(tmp_path)


def test_eval_without_recordings_reports_how_to_fetch_and_no_figures(tmp_path):
    out = real_speech_report(model=None, cache=tmp_path)  # the model is not reached
    assert set(out) == {"missing"}
    assert "apt-get download" in out["missing"]


def _write_cache(cache: Path, recs: list[tuple[str, str, str]]) -> None:
    """A cache as `fetch` leaves it: root/<path>.wav (8 kHz int16) and manifest.json."""
    rows = []
    for name, text, split in recs:
        sp = synthesize(text)
        pcm8k = features.resample(sp.pcm, sp.sample_rate, 8000)
        path = f"sounds/{name}.wav"
        (cache / "root" / "sounds").mkdir(parents=True, exist_ok=True)
        with wave.open(str(cache / "root" / path), "wb") as w:
            w.setnchannels(1)
            w.setsampwidth(2)
            w.setframerate(8000)
            w.writeframes((np.clip(pcm8k, -1, 1) * 32767).astype(np.int16).tobytes())
        rows.append(asdict(Recording(name, "test", path, text, split, len(pcm8k) / 8000)))
    (cache / "manifest.json").write_text(json.dumps({"recordings": rows, "excluded": []}))


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    c = tmp_path_factory.mktemp("realspeech")
    _write_cache(c, [("train-1", "please close the door behind you", "train"),
                     ("eval-1", "we are going to the beach tomorrow", "eval"),
                     ("eval-2", "nobody answered the phone", "eval")])
    return c


def test_recordings_load_as_16k_audio_at_full_scale(cache):
    rec = [r for r in realspeech.load_manifest(cache) if r.name == "eval-1"][0]
    pcm = realspeech.load_pcm(cache, rec)
    assert pcm.dtype == np.float32
    assert len(pcm) == pytest.approx(rec.duration_s * 16000, abs=2)
    assert 0.1 < np.abs(pcm).max() <= 1.0  # int16 scaled to [-1, 1], not left at +-32767


def test_training_utterances_are_the_aligned_train_recordings_only(cache):
    utts = realspeech.training_utterances(cache)
    assert [u[0] for u in utts] == ["train-1"]
    name, pcm, phonemes = utts[0]
    assert pcm.dtype == np.float32
    spoken = [p.name for p in phonemes if p.name != "_"]
    assert spoken[:3] == ["p", "l", "i:"]  # "please"
    assert (cache / "alignments.json").exists()  # aligned once, then read back


def test_real_speech_eval_scores_the_shipped_model_on_the_eval_recordings(cache, model):
    out = evaluate_real(model, realspeech.aligned(cache, "eval"))
    assert out["n_recordings"] == 2 and out["recordings"] == ["eval-1", "eval-2"]
    assert set(REAL_KEYS) <= set(out)
    assert -1 <= out["real_corr_gt"] <= 1 and -1 <= out["real_corr_envelope"] <= 1
    assert out["real_corr_gt"] > 0.3  # on espeak-ng speech it has learned the mouth
    assert out["gt_open_speech"] > out["gt_open_silence"]
    assert 0 <= out["real_open_silence"] < out["real_open_speech"] <= 1
