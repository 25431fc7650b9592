"""The model contract: the shipped checkpoints still load and give the outputs recorded before
the model moved behind `services.audio2bs.model`, and the runtime, checkpoints and training loss
work with any registered model class (a second one is defined here, in the test, and nothing
outside model.py knows it).

`shipped_outputs.npz` was recorded with `record()` below (first at commit 59ec698, before the model
contract refactor; again for the checkpoints of issue 12: new corpus, landmark loss, 1-frame
look-ahead, prosody recogniser):
    .venv/bin/python -m tests.audio2bs.test_model_contract
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from services.audio2bs import features
from services.audio2bs import model as audio2bs_model
from services.audio2bs.features import FEAT_DIM
from services.audio2bs.model import Audio2BSModel, LossWeights
from shared.blendshapes import NUM_BLENDSHAPES
from shared.emotions import EMOTIONS
from shared.speech import FPS, SAMPLE_RATE

MODELS = Path(__file__).resolve().parents[2] / "models" / "audio2bs"
SHIPPED = ("audio2bs.pt", "audio2bs_no_dtw.pt", "audio2bs_one_encoder.pt")
RECORDED = Path(__file__).parent / "data" / "shipped_outputs.npz"


def fixed_input() -> np.ndarray:
    """2.5 s of a voiced-like signal: a gliding harmonic tone with syllable-rate loudness and
    breath noise (no espeak, so the input does not move with the synthesizer's version)."""
    t = np.arange(int(2.5 * SAMPLE_RATE)) / SAMPLE_RATE
    f0 = 140 + 40 * np.sin(2 * np.pi * 0.7 * t)
    phase = 2 * np.pi * np.cumsum(f0) / SAMPLE_RATE
    voiced = sum(np.sin(h * phase) / h for h in range(1, 12))
    envelope = np.clip(np.sin(2 * np.pi * 3.1 * t), 0, None) ** 2
    noise = np.random.default_rng(7).normal(0, 0.02, len(t))
    return (0.3 * envelope * voiced + noise).astype(np.float32)


def outputs(model) -> dict[str, np.ndarray]:
    """What a caller sees: whole-clip frames (auto and a label) and probabilities, and the
    frames of an auto stream fed 100 ms chunks."""
    x = fixed_input()
    auto = model.utterance(x, SAMPLE_RATE)
    happy = model.utterance(x, SAMPLE_RATE, emotion="happy", intensity=0.6, style=2)
    st = model.stream()
    chunk = SAMPLE_RATE // 10
    streamed = [st.push(x[i:i + chunk]) for i in range(0, len(x), chunk)] + [st.finish()]
    return {"auto": auto.frames, "probabilities": auto.probabilities, "happy": happy.frames,
            "stream_auto": np.concatenate(streamed)}


def record() -> None:
    from services.audio2bs.runtime import Audio2BS

    arrays = {}
    for name in SHIPPED:
        for key, value in outputs(Audio2BS.load(MODELS / name)).items():
            arrays[f"{name}:{key}"] = value
    RECORDED.parent.mkdir(exist_ok=True)
    np.savez_compressed(RECORDED, **arrays)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoint_gives_the_outputs_recorded_before_the_refactor(name):
    from services.audio2bs.runtime import Audio2BS

    recorded = np.load(RECORDED)
    got = outputs(Audio2BS.load(MODELS / name))
    for key, value in got.items():
        np.testing.assert_allclose(value, recorded[f"{name}:{key}"], atol=1e-5, err_msg=key)



def test_a_checkpoint_without_an_architecture_loads_as_the_shipped_one_and_resaves_with_it(
        tmp_path):
    """Checkpoints written before the registry carry no `architecture` (the first shipped
    files did): they load as the emotion-guided transformer, and saving one adds the key."""
    from services.audio2bs.runtime import Audio2BS

    original = Audio2BS.load(MODELS / SHIPPED[0])
    legacy = audio2bs_model.load_checkpoint(MODELS / SHIPPED[0])
    legacy.pop("architecture")
    torch.save(legacy, tmp_path / "legacy.pt")
    old = Audio2BS.load(tmp_path / "legacy.pt")
    np.testing.assert_array_equal(outputs(old)["happy"], outputs(original)["happy"])
    audio2bs_model.save_checkpoint(tmp_path / "copy.pt", old.net, old.mean, old.std, step=0)
    ck = audio2bs_model.load_checkpoint(tmp_path / "copy.pt")
    assert ck["architecture"] == "emotion-guided-transformer" and ck["model_config"]["d_model"] == 96
    copy = Audio2BS.load(tmp_path / "copy.pt")
    np.testing.assert_array_equal(outputs(copy)["happy"], outputs(original)["happy"])


# -- a second model, known only to this test ---------------------------------------------------

@dataclass(frozen=True)
class SmoothingConfig:
    feat_dim: int = FEAT_DIM
    d_emotion: int = 8
    n_styles: int = 3
    width: int = 16
    past: int = 3  # decode: a moving average over content rows t - past .. t + future
    future: int = 2


class SmoothingModel(Audio2BSModel):
    """Per-frame content through a 3-tap conv (1 frame of look-ahead), a causal per-frame
    emotion, and a decoder that averages content over an asymmetric window: receptive fields
    unlike the shipped model's, so a runtime that used the shipped model's numbers would fail."""

    architecture = "test-smoothing"
    config_class = SmoothingConfig

    def __init__(self, cfg: SmoothingConfig):
        super().__init__(cfg)
        self.conv = nn.Conv1d(cfg.feat_dim, cfg.width, 3)
        self.emo = nn.Linear(cfg.feat_dim, cfg.d_emotion)
        self.head_emotion = nn.Linear(cfg.d_emotion, len(EMOTIONS))
        self.labels = nn.Embedding(len(EMOTIONS), cfg.d_emotion)
        self.styles = nn.Embedding(cfg.n_styles, cfg.width)
        self.z_in = nn.Linear(cfg.d_emotion + 1, cfg.width)
        self.out = nn.Linear(cfg.width, NUM_BLENDSHAPES)
        self.content_past = self.content_future = 1
        self.emotion_past = 0
        self.decode_past, self.decode_future = cfg.past, cfg.future

    @staticmethod
    def _masked(x, mask):
        return x if mask is None else x * mask[..., None]

    def encode_content(self, feats, mask=None):
        x = nn.functional.pad(self._masked(feats, mask).transpose(1, 2), (1, 1))
        return self.conv(x).transpose(1, 2)

    def encode_emotion(self, feats, mask=None, content=None):
        return torch.tanh(self.emo(feats))

    def classify_emotion(self, z):
        return self.head_emotion(z)

    def label_emotion(self, labels):
        return self.labels(labels)

    def decode(self, content, mask, z, intensity, style):
        c = self._masked(content, mask).transpose(1, 2)
        k = self.cfg.past + self.cfg.future + 1
        smooth = nn.functional.avg_pool1d(nn.functional.pad(c, (self.cfg.past, self.cfg.future)),
                                          k, stride=1).transpose(1, 2)
        cond = self.z_in(torch.cat([z, intensity.to(z.dtype)[:, None]], -1)) + self.styles(style)
        return torch.sigmoid(self.out(smooth + cond[:, None]))


@pytest.fixture
def smoothing_registered():
    audio2bs_model.register(SmoothingModel)
    yield
    del audio2bs_model.ARCHITECTURES[SmoothingModel.architecture]


def _saved_smoothing_model(path: Path) -> Path:
    torch.manual_seed(3)
    net = audio2bs_model.build_model(SmoothingConfig())
    assert isinstance(net, SmoothingModel)
    audio2bs_model.save_checkpoint(path, net, np.full(FEAT_DIM, -8.0), np.full(FEAT_DIM, 4.0))
    return path


@pytest.mark.parametrize("chunk", [160, 1234])
def test_the_runtime_streams_a_registered_second_model_like_its_whole_clip(
        smoothing_registered, tmp_path, chunk):
    from services.audio2bs.runtime import Audio2BS

    m = Audio2BS.load(_saved_smoothing_model(tmp_path / "smooth.pt"))
    assert isinstance(m.net, SmoothingModel)
    x = fixed_input()
    whole = m.utterance(x, SAMPLE_RATE, emotion="sad", intensity=0.4, style=2).frames
    st = m.stream(emotion="sad", intensity=0.4, style=2)
    parts = [st.push(x[i:i + chunk]) for i in range(0, len(x), chunk)] + [st.finish()]
    np.testing.assert_allclose(np.concatenate(parts), whole, atol=1e-5)
    assert whole.std() > 1e-3  # the frames vary over the clip: the comparison means something
    # the look-ahead follows this model's receptive field (1 + 2 frames), not the shipped one's
    assert (m.net.receptive_past, m.net.receptive_future) == (4, 3)
    feature_lookahead_s = (features.LOOKAHEAD_SAMPLES + features.HOP / 2) / SAMPLE_RATE
    assert st.lookahead_s == pytest.approx(3 / FPS + feature_lookahead_s)
    auto = m.stream()
    got = [auto.push(x[i:i + chunk]) for i in range(0, len(x), chunk)] + [auto.finish()]
    assert len(np.concatenate(got)) == len(whole) and auto.recognised in EMOTIONS


def test_a_checkpoint_of_an_unregistered_architecture_is_refused_with_the_fix(
        smoothing_registered, tmp_path):
    path = _saved_smoothing_model(tmp_path / "smooth.pt")
    del audio2bs_model.ARCHITECTURES[SmoothingModel.architecture]
    try:
        with pytest.raises(ValueError, match="'test-smoothing'.*morpheus train audio2bs"):
            audio2bs_model.load_model(path)
    finally:
        audio2bs_model.register(SmoothingModel)


def test_the_training_loss_trains_a_registered_second_model(smoothing_registered):
    """Cross- and self-reconstruction on a fixed batch of two pairs: a few optimiser steps on
    the second model lower every reconstruction term."""
    rng = np.random.default_rng(5)
    n, T = 4, 40
    batch = {"feat": rng.normal(size=(n, T, FEAT_DIM)).astype(np.float32),
             "own": rng.uniform(size=(n, T, NUM_BLENDSHAPES)).astype(np.float32),
             "other": rng.uniform(size=(n, T, NUM_BLENDSHAPES)).astype(np.float32),
             "mask": np.ones((n, T), np.float32), "emotion": np.array([0, 3, 1, 4]),
             "intensity": np.full(n, 0.8, np.float32), "style": np.array([0, 1, 2, 0]),
             "label_ctl": np.array([False, True, False, False])}
    torch.manual_seed(0)
    net = audio2bs_model.build_model(SmoothingConfig())
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    first = None
    for _ in range(30):
        terms = audio2bs_model.reconstruction_losses(net, batch, LossWeights())
        first = first or {k: float(v.detach()) for k, v in terms.items()}
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
    for key in ("self", "cross", "total"):
        assert float(terms[key].detach()) < first[key], key


if __name__ == "__main__":
    record()
