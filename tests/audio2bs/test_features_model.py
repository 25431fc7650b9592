"""Features, alignment and the network's bounded receptive field (what streaming relies on)."""
import numpy as np
import pytest
import torch

from services.audio2bs import features
from services.audio2bs.model import EmotionGuidedTransformer, ModelConfig
from services.audio2bs.pairs import dtw_path, linear_path, warp
from shared.speech import FPS, SAMPLE_RATE


def test_chunked_mel_equals_whole_clip_mel():
    x = np.random.default_rng(0).normal(0, 0.1, 16000).astype(np.float32)
    whole = features.logmel(x)
    got = np.concatenate([features.mel_frames(x, j, 7) for j in range(0, 70, 7)])
    np.testing.assert_allclose(got, whole[:70], atol=1e-5)
    # a buffer that no longer holds the first 4321 samples gives the same frames
    np.testing.assert_allclose(features.mel_frames_from(x[4321:], 4321, 40, 10), whole[40:50], atol=1e-5)


def test_frame_count_follows_the_30fps_timeline():
    assert features.num_frames(16000) == 30
    assert features.num_frames(16001) == 31
    assert features.clip_features(np.zeros(16000 * 2, np.float32)).shape == (60, features.FEAT_DIM)


def test_bad_audio_is_refused_with_what_to_do():
    with pytest.raises(features.AudioError, match="empty"):
        features.check_audio(np.zeros(0, np.float32), 16000, 60)
    with pytest.raises(features.AudioError, match="limit"):
        features.check_audio(np.zeros(16000 * 61, np.float32), 16000, 60)
    assert "silent" in features.check_audio(np.zeros(16000, np.float32), 16000, 60)[0]
    loud = np.clip(np.sin(np.arange(16000) * 0.1) * 4, -1, 1).astype(np.float32)
    assert "clipped" in features.check_audio(loud, 16000, 60)[0]
    with pytest.raises(features.AudioError, match="NaN"):
        features.to_float(np.array([0.0, np.nan], np.float32))
    with pytest.raises(features.AudioError):
        features.resample(np.zeros(100, np.float32), 100)


def test_dtw_recovers_a_known_time_warp():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(40, 6))
    idx = np.repeat(np.arange(40), np.where(np.arange(40) < 20, 3, 1))  # b: first half slowed 3x
    b = a[idx] + rng.normal(0, 0.01, (len(idx), 6))
    path = dtw_path(a, b)
    assert path[0].tolist() == [0, 0] and path[-1].tolist() == [39, len(idx) - 1]
    back = warp(idx[:, None].astype(np.float64), path, 40)[:, 0]
    np.testing.assert_allclose(back, np.arange(40), atol=0.01)
    lin = warp(idx[:, None].astype(np.float64), linear_path(40, len(idx)), 40)[:, 0]
    assert np.abs(lin - np.arange(40)).max() > 5.0  # a uniform stretch gets it wrong


def test_output_depends_only_on_the_bounded_window():
    torch.manual_seed(0)
    cfg = ModelConfig()
    net = EmotionGuidedTransformer(cfg).eval()
    x = torch.randn(1, 120, cfg.feat_dim)
    mask = torch.ones(1, 120)
    z = torch.randn(1, cfg.d_emotion)
    args = (torch.ones(1), torch.zeros(1, dtype=torch.long))
    t = 60
    with torch.no_grad():
        base = net.decode(net.encode_content(x, mask), mask, z, *args)
        late = x.clone()
        late[:, t + net.receptive_future + 1:] += 5.0
        early = x.clone()
        early[:, : t - net.receptive_past] += 5.0
        near = x.clone()
        near[:, t + net.receptive_future] += 5.0
        for changed, same in ((late, True), (early, True), (near, False)):
            y = net.decode(net.encode_content(changed, mask), mask, z, *args)
            assert torch.equal(y[0, t], base[0, t]) == same
    assert net.receptive_future / FPS + features.LOOKAHEAD_SAMPLES / SAMPLE_RATE < 0.2  # issue: <= 200 ms


def test_outputs_are_33_coefficients_in_unit_range():
    net = EmotionGuidedTransformer(ModelConfig()).eval()
    with torch.no_grad():
        y, logits = net(torch.randn(2, 50, features.FEAT_DIM), torch.ones(2, 50), torch.ones(2),
                        torch.zeros(2, dtype=torch.long), torch.tensor([-1, 3]))
    assert y.shape == (2, 50, 33) and logits.shape == (2, 7)
    assert float(y.min()) >= 0 and float(y.max()) <= 1


def _random_runtime():
    from services.audio2bs.runtime import Audio2BS

    torch.manual_seed(1)
    return Audio2BS(EmotionGuidedTransformer(ModelConfig()), np.full(features.FEAT_DIM, -8.0), np.full(features.FEAT_DIM, 4.0))


@pytest.mark.parametrize("chunk", [160, 1600, 4321])
def test_stream_output_equals_whole_clip_output_for_any_chunking(chunk):
    """An architectural property (bounded receptive field), so an untrained network shows it."""
    m = _random_runtime()
    x = np.random.default_rng(2).normal(0, 0.2, 16000 * 3).astype(np.float32)
    whole = m.utterance(x, 16000, emotion="sad", intensity=0.7, style=3).frames
    st = m.stream(emotion="sad", intensity=0.7, style=3)
    parts = [st.push(x[i:i + chunk]) for i in range(0, len(x), chunk)] + [st.finish()]
    np.testing.assert_allclose(np.concatenate(parts), whole, atol=2e-5)


def test_long_clips_decode_in_blocks_identical_to_one_pass():
    m = _random_runtime()
    x = np.random.default_rng(3).normal(0, 0.2, 16000 * 40).astype(np.float32)
    blocked = m.utterance(x, 16000, emotion="happy").frames  # 1200 frames, blocks of 512
    feats = torch.from_numpy(m.normalise(features.clip_features(x)))[None]
    with torch.no_grad():
        one, _ = m.net(feats, torch.ones(1, feats.shape[1]), torch.ones(1),
                       torch.zeros(1, dtype=torch.long), torch.tensor([1]))
    np.testing.assert_allclose(blocked, one[0].numpy(), atol=2e-5)


def test_service_config_refuses_bad_settings_with_the_fix(tmp_path):
    from services.audio2bs.config import Audio2BSConfig

    ck = tmp_path / "a.pt"
    ck.write_bytes(b"x")
    assert Audio2BSConfig(checkpoint=str(ck)).threads == 1
    with pytest.raises(ValueError, match="morpheus train audio2bs"):
        Audio2BSConfig(checkpoint=str(tmp_path / "missing.pt"))
    with pytest.raises(ValueError, match="max_seconds"):
        Audio2BSConfig(checkpoint=str(ck), max_seconds=0)


def test_long_files_are_inferred_in_blocks_like_the_whole_clip(tmp_path, monkeypatch):
    import argparse

    import soundfile as sf

    from services.audio2bs.cli import infer_in_blocks

    m = _random_runtime()
    x = np.random.default_rng(4).normal(0, 0.2, 16000 * 50).astype(np.float32)
    sf.write(tmp_path / "long.wav", x, 16000, subtype="FLOAT")
    args = argparse.Namespace(wav=tmp_path / "long.wav", emotion="fear", intensity=1.0, style=0,
                              max_seconds=3600.0)
    frames, emotion = infer_in_blocks(m, args, block_s=7.0)
    whole = m.utterance(x, 16000, emotion="fear").frames
    assert emotion == "fear"
    np.testing.assert_allclose(frames, whole, atol=2e-5)


def test_multichannel_integer_audio_is_scaled_before_it_is_mixed_down():
    stereo = np.stack([np.full(160, 16384, np.int16), np.full(160, -16384, np.int16) // 2], 1)
    mono = features.to_float(stereo)
    assert mono.shape == (160,) and mono.dtype == np.float32
    assert np.allclose(mono, (0.5 - 0.25) / 2)
