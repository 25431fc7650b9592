"""The shipped checkpoint: held-out accuracy, emotion control, streaming, bad audio."""
import numpy as np
import pytest

from services.audio2bs import features
from services.audio2bs.corpus import prosody_for
from services.audio2bs.espeak import synthesize
from services.audio2bs.evaluate import EnergyBaseline, frame_energy, lve_eve
from shared.blendshapes import INDEX, UPPER_FACE
from shared.emotions import EMOTIONS

UPPER = [INDEX[n] for n in UPPER_FACE]
CORNERS = [INDEX[n] for n in ("mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
                              "mouthFrownRight")]

# Measured with the shipped model: 2.05 mm on these 28 clips with the emotion recognised cold
# (1.54 mm on the whole held-out split against each speaker's other clips, `morpheus eval
# audio2bs`); an energy->jaw baseline fitted on these very clips gets 2.71 mm.
LVE_THRESHOLD_MM = 2.5
# Emotion against the speaker's other clips: 24 of these 28 measured (0.881 on the whole split).
RECOGNISED_MIN = 20 / 28


def _speech(text="we are going to the beach tomorrow", emotion="neutral", voice="en-us+m7"):
    s = synthesize(text, prosody_for(voice, 9, emotion, 1.0))
    return features.resample(s.pcm, s.sample_rate)


def test_lve_on_held_out_voices_and_sentences_is_below_threshold(model, heldout):
    lves, base = [], []
    energy = np.concatenate([frame_energy(r["mel"], len(r["bs"])) for _, r in heldout])
    jaw = np.concatenate([r["bs"][:, INDEX["jawOpen"]] for _, r in heldout]).astype(np.float64)
    baseline = EnergyBaseline(*np.polyfit(energy, jaw, 1))  # fitted on the test clips: a tough rival
    for it, r in heldout:
        gt = r["bs"].astype(np.float32)
        lves.append(lve_eve(model.utterance(r["pcm"], 16000, intensity=it.intensity).frames, gt)[0])
        base.append(lve_eve(baseline.predict_pcm(r["pcm"].astype(np.float32) / 32768), gt)[0])
    lve, lve_base = float(np.concatenate(lves).mean()), float(np.concatenate(base).mean())
    assert lve < LVE_THRESHOLD_MM, f"held-out LVE {lve:.2f} mm"
    assert lve < 0.9 * lve_base, f"LVE {lve:.2f} mm vs energy baseline {lve_base:.2f} mm"


def test_emotion_of_a_speaker_never_heard_is_recognised_above_chance(model, heldout):
    """Without the speaker's baseline prosody says little (measured: 8 of these 28; 0.43 on the
    whole held-out split), but it is above chance (1/7)."""
    hits = [EMOTIONS[int(np.argmax(model.utterance(r["pcm"], 16000).probabilities))] == it.emotion
            for it, r in heldout]
    assert np.mean(hits) >= 6 / 28


def test_emotion_is_recognised_against_the_speakers_other_utterances(model, heldout):
    """How the service judges a speaker it has heard for a while: each held-out clip against
    the same voice's other clips (unlabelled)."""
    from services.audio2bs.prosody import prosody_features

    assert model.recogniser is not None, "the shipped checkpoint carries its emotion recogniser"
    vecs = [prosody_features(r["pcm"].astype(np.float32) / 32768) for _, r in heldout]
    hits = []
    for i, (it, r) in enumerate(heldout):
        base = model.recogniser.new_baseline()
        for j, (other, _) in enumerate(heldout):
            if j != i and other.voice == it.voice:
                base.add(vecs[j])
        got = model.utterance(r["pcm"], 16000, intensity=it.intensity, baseline=base)
        hits.append(got.emotion == it.emotion)
    assert np.mean(hits) >= RECOGNISED_MIN


def test_emotion_labels_change_upper_face_and_mouth_corners_and_intensity_scales_them(model):
    x = _speech()
    out = {e: model.utterance(x, 16000, emotion=e, intensity=1.0).frames for e in EMOTIONS}
    neutral = out["neutral"]
    for e in EMOTIONS[1:]:
        upper = np.abs(out[e][:, UPPER + CORNERS] - neutral[:, UPPER + CORNERS]).mean(0).max()
        assert upper > 0.1, f"{e} barely differs from neutral ({upper:.3f})"
    assert out["happy"][:, INDEX["mouthSmileLeft"]].mean() > \
        out["sad"][:, INDEX["mouthSmileLeft"]].mean() + 0.2
    assert out["surprise"][:, INDEX["browOuterUpLeft"]].mean() > \
        out["angry"][:, INDEX["browOuterUpLeft"]].mean() + 0.2
    assert out["angry"][:, INDEX["browDownLeft"]].mean() > \
        out["happy"][:, INDEX["browDownLeft"]].mean() + 0.2
    weak = model.utterance(x, 16000, emotion="surprise", intensity=0.3).frames
    d_weak = np.abs(weak[:, UPPER] - neutral[:, UPPER]).mean()
    d_full = np.abs(out["surprise"][:, UPPER] - neutral[:, UPPER]).mean()
    assert d_full > 1.5 * d_weak


def test_stream_reproduces_the_utterance_with_bounded_look_ahead(model):
    x = _speech("I think something moved over there")
    whole = model.utterance(x, 16000, emotion="happy").frames
    st = model.stream(emotion="happy")
    parts, lag, got = [], 0.0, 0
    for i in range(0, len(x), 1600):  # 100 ms chunks
        y = st.push(x[i:i + 1600])
        got += len(y)
        parts.append(y)
        if got:
            lag = max(lag, min(len(x), i + 1600) / 16000 - (got - 1) / 30)
    parts.append(st.finish())
    streamed = np.concatenate(parts)
    assert streamed.shape == whole.shape
    np.testing.assert_allclose(streamed, whole, atol=1e-4)
    assert st.lookahead_s <= 0.1  # issue 12: at most 100 ms (61 ms: one frame + the features)
    assert lag <= st.lookahead_s + 0.1 + 1e-9  # look-ahead plus one chunk


def test_auto_stream_recognises_like_the_clip_without_jumps_at_chunk_boundaries(model):
    x = _speech("how could you do this to me", "angry")
    whole = model.utterance(x, 16000)
    st = model.stream()
    parts = [st.push(x[i:i + 1600]) for i in range(0, len(x), 1600)] + [st.finish()]
    y = np.concatenate(parts)
    assert len(y) == len(whole.frames) and st.recognised == whole.emotion == "angry"
    cuts = np.cumsum([len(p) for p in parts])[:-1]
    cuts = cuts[(cuts > 0) & (cuts < len(y))]
    step = np.abs(np.diff(y, axis=0)).max(1)  # largest coefficient change frame to frame
    at_cut = np.zeros(len(step), bool)
    at_cut[cuts - 1] = True
    assert step[at_cut].mean() < 1.6 * step[~at_cut].mean()


def test_bad_audio_gets_a_clear_error_or_is_handled(model):
    with pytest.raises(features.AudioError, match="empty"):
        model.utterance(np.zeros(0, np.int16), 16000)
    silent = model.utterance(np.zeros(16000, np.int16), 16000)
    assert any("silent" in w for w in silent.warnings)
    assert silent.frames[:, INDEX["jawOpen"]].max() < 0.15  # the face rests
    x = _speech("thank you for waiting")
    r8 = model.utterance(features.resample(x, 16000, 8000), 8000)  # another sample rate is resampled
    assert abs(len(r8.frames) - features.num_frames(len(x))) <= 1
    loud = model.utterance(np.clip(x * 20, -1, 1), 16000)
    assert any("clipped" in w for w in loud.warnings)
    stereo = model.utterance(np.stack([x, x], 1), 16000)
    assert len(stereo.frames) == features.num_frames(len(x))
    with pytest.raises(features.AudioError, match="limit"):
        model.utterance(np.zeros(16000 * 121, np.int16), 16000)
    with pytest.raises(ValueError, match="emotion"):
        model.utterance(x, 16000, emotion="bored")
