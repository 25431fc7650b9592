"""Inference: whole utterances and streams, from one loaded checkpoint.

`Audio2BS.utterance(pcm, rate, ...)` decodes a clip block by block (bounded memory for long
audio); `Audio2BS.stream(...)` returns a `Stream` that takes PCM chunks and returns the frames that
became final. Both run the same network over windows that cover its receptive field, so with an
emotion label the streamed frames equal the whole-clip frames; with `auto` the stream's emotion is
the running mean of what it has heard so far (the clip uses the whole clip's mean).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.audio2bs import features as F
from shared.blendshapes import NUM_BLENDSHAPES
from shared.emotions import AUTO, EMOTION_INDEX, EMOTIONS

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "models" / "audio2bs" / "audio2bs.pt"


@dataclass
class Result:
    frames: np.ndarray  # (K, 33) float32 in [0, 1], frame k at k / 30 s
    emotion: str  # the label used, or the recognised one for `auto`
    probabilities: np.ndarray  # (7,) emotion posterior from the audio
    warnings: list[str] = field(default_factory=list)


def _check_controls(emotion: str, intensity: float, style: int) -> None:
    if emotion != AUTO and emotion not in EMOTION_INDEX:
        raise ValueError(f"emotion {emotion!r} is not one of {EMOTIONS + (AUTO,)}")
    if not 0.0 <= float(intensity) <= 1.0:
        raise ValueError(f"intensity {intensity} must be in [0, 1]")
    if int(style) < 0:
        raise ValueError(f"style {style} must be >= 0 (0 = any speaker)")


class Audio2BS:
    """A loaded audio2bs model (thread-safe: one forward at a time)."""

    def __init__(self, net, mean: np.ndarray, std: np.ndarray, *, max_seconds: float = 3600.0,
                 block_frames: int = 512, threads: int = 1):
        import torch

        torch.set_num_threads(threads)
        self.threads = threads
        self._tls = threading.local()
        self.net = net.eval()
        self.cfg = net.cfg
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.max_seconds = max_seconds
        self.block = block_frames
        self.lock = threading.Lock()
        # decoder context: each layer looks attn_past back and attn_future ahead
        self.dec_past = self.cfg.n_layers * self.cfg.attn_past
        self.dec_future = self.cfg.n_layers * self.cfg.attn_future

    def ensure_threads(self) -> None:
        """torch's intra-op thread count is per calling thread: the service's worker threads
        would otherwise run at the default (measured in the inverse service: 24 ms against
        0.04 ms per solve)."""
        if not getattr(self._tls, "set", False):
            import torch

            torch.set_num_threads(self.threads)
            self._tls.set = True

    @classmethod
    def load(cls, path: Path | str = DEFAULT_CHECKPOINT, **kw) -> "Audio2BS":
        from services.audio2bs.train import build_net, load_checkpoint

        ck = load_checkpoint(Path(path))
        return cls(build_net(ck), np.asarray(ck["norm_mean"]), np.asarray(ck["norm_std"]), **kw)

    @property
    def n_styles(self) -> int:
        return self.cfg.n_styles

    # -- shared pieces ---------------------------------------------------------------------
    def _norm(self, feats: np.ndarray) -> np.ndarray:
        return (feats - self.mean) / self.std

    def prepare(self, pcm: np.ndarray, rate: int) -> tuple[np.ndarray, list[str]]:
        """Any mono PCM at any rate -> float 16 kHz, with warnings; raises AudioError if unusable."""
        x = F.to_float(pcm)
        if not isinstance(rate, (int, np.integer)) or rate <= 0:
            raise F.AudioError(f"sample rate must be a positive integer, got {rate!r}")
        warnings = F.check_audio(x, int(rate), self.max_seconds)
        return F.resample(x, int(rate)), warnings

    def _z(self, emotion: str, z_audio):
        import torch

        if emotion == AUTO:
            return z_audio
        return self.net.label_emb(torch.tensor([EMOTION_INDEX[emotion]]))

    def _decode_window(self, content, z, intensity: float, style: int):
        import torch

        T = content.shape[1]
        mask = torch.ones(1, T)
        return self.net.decode(content, mask, z, torch.tensor([float(intensity)]),
                               torch.tensor([int(style) % self.n_styles]))[0]

    # -- whole utterances ------------------------------------------------------------------
    def utterance(self, pcm: np.ndarray, rate: int, emotion: str = AUTO, intensity: float = 1.0,
                  style: int = 0) -> Result:
        import torch

        _check_controls(emotion, intensity, style)
        x, warnings = self.prepare(pcm, rate)
        feats = self._norm(F.clip_features(x)).astype(np.float32)  # (K, 256)
        K = len(feats)
        self.ensure_threads()
        with self.lock, torch.no_grad():
            xt = torch.from_numpy(feats)[None]
            mask = torch.ones(1, K)
            content = self.net.encode_content(xt, mask)  # (1, K, d)
            z_audio = self.net.pool(self.net.emotion_frames(xt, mask, content), mask)
            probs = torch.softmax(self.net.classify(z_audio), -1)[0].numpy()
            z = self._z(emotion, z_audio)
            out = np.empty((K, NUM_BLENDSHAPES), np.float32)
            for s in range(0, K, self.block):
                e = min(s + self.block, K)
                lo, hi = max(0, s - self.dec_past), min(K, e + self.dec_future)
                y = self._decode_window(content[:, lo:hi], z, intensity, style)
                out[s:e] = y[s - lo:e - lo].numpy()
        label = EMOTIONS[int(probs.argmax())] if emotion == AUTO else emotion
        return Result(out, label, probs, warnings)

    def stream(self, emotion: str = AUTO, intensity: float = 1.0, style: int = 0,
               rate: int = F.SAMPLE_RATE) -> "Stream":
        _check_controls(emotion, intensity, style)
        return Stream(self, emotion, float(intensity), int(style), int(rate))


class _Rows:
    """Rows first..first+len-1 of a growing sequence, forgetting the oldest on request."""

    def __init__(self, width: int):
        import torch

        self.data = torch.zeros(0, width)
        self.first = 0

    @property
    def end(self) -> int:
        return self.first + self.data.shape[0]

    def append(self, rows) -> None:
        import torch

        self.data = torch.cat([self.data, rows]) if self.data.shape[0] else rows

    def window(self, a: int, b: int):
        if a < self.first:
            raise RuntimeError(f"stream cache trimmed past row {a} (holds {self.first}..)")
        return self.data[a - self.first:b - self.first]

    def trim(self, keep_from: int) -> None:
        if keep_from > self.first:
            self.data = self.data[keep_from - self.first:]
            self.first = keep_from


class Stream:
    """Chunked inference with bounded look-ahead. `push(chunk)` returns the frames that became
    final (never revised later); `finish()` returns the rest. Frame k is final once the audio up
    to k/30 s + `lookahead_s` has arrived.

    Each stage (features, content encoder, each decoder layer) keeps its outputs and computes only
    the rows that became final, over the window its receptive field needs, so a 100 ms chunk costs
    a few new rows per stage rather than a re-run over the context. With `auto`, the emotion
    vector is the running mean of the emotion features heard so far, taken when a row is computed.
    """

    def __init__(self, model: Audio2BS, emotion: str, intensity: float, style: int, rate: int):
        import torch

        if not 4000 <= rate <= 192000:
            raise F.AudioError(f"stream sample rate {rate} Hz is not speech audio (4-192 kHz)")
        self.m, self.emotion, self.intensity, self.style, self.rate = (model, emotion, intensity,
                                                                       style, rate)
        cfg = model.cfg
        self.enc_past = sum(cfg.conv_kernel - 1 - f for f in cfg.enc_future)
        self.enc_future = sum(cfg.enc_future)
        self.emo_past = cfg.enc_layers * (cfg.conv_kernel - 1)
        self.pcm = np.zeros(0, np.float32)  # 16 kHz audio from absolute sample pcm_first on
        self.pcm_first = 0
        self.mel = np.zeros((0, F.N_MELS), np.float32)  # mel frames from mel_first on
        self.mel_first = 0
        self.n_mel = 0
        self.feat = _Rows(cfg.feat_dim)  # normalised features per 30 fps frame
        self.content = _Rows(cfg.d_model)
        self.hidden = [_Rows(cfg.d_model) for _ in range(cfg.n_layers + 1)]  # decoder in + layers
        self.emo_sum = torch.zeros(cfg.d_emotion)
        self.emo_done = 0
        self.emitted = 0
        self.finished = False
        self.samples_in = 0
        self.probabilities = np.full(len(EMOTIONS), 1.0 / len(EMOTIONS), np.float32)
        self._tensors = (torch.tensor([float(intensity)]),
                         torch.tensor([int(style) % model.n_styles]))

    @property
    def lookahead_s(self) -> float:
        """Audio needed past a frame's time before it is final (algorithmic look-ahead)."""
        cfg = self.m.cfg
        return cfg.receptive_future / F.FPS + (F.LOOKAHEAD_SAMPLES + F.HOP / 2) / F.SAMPLE_RATE

    @property
    def recognised(self) -> str:
        return self.emotion if self.emotion != AUTO else EMOTIONS[int(self.probabilities.argmax())]

    def push(self, chunk: np.ndarray) -> np.ndarray:
        """Add audio (int16 or float, at the stream's rate); returns (n, 33) newly final frames."""
        if self.finished:
            raise ValueError("this stream has finished; start a new one")
        x = F.to_float(chunk)
        if self.rate != F.SAMPLE_RATE:
            x = F.resample(x, self.rate)  # per chunk: edge effects < 1 ms at chunk joins
        self.samples_in += len(x)
        if self.samples_in / F.SAMPLE_RATE > self.m.max_seconds:
            raise F.AudioError(f"the stream passed {self.m.max_seconds:.0f} s; end it with a "
                               f"final chunk and start a new one")
        self.pcm = np.concatenate([self.pcm, x])
        return self._advance(final=False)

    def finish(self) -> np.ndarray:
        """End of stream: the remaining frames (the audio ends with silence)."""
        if self.finished:
            return np.zeros((0, NUM_BLENDSHAPES), np.float32)
        out = self._advance(final=True)
        self.finished = True
        return out

    # -- stages ----------------------------------------------------------------------------
    def _new_features(self, final: bool) -> None:
        n_abs = self.pcm_first + len(self.pcm)
        if final:
            k_avail = F.num_frames(n_abs)
            mel_avail = int(F.stack_indices(np.array([max(k_avail - 1, 0)]))[0, -1]) + 1
        else:  # mel frame j is complete when its window (centre 160 j, +-200) has arrived
            mel_avail = max(0, (n_abs - F.WIN // 2) // F.HOP + 1)
            k_avail = 0
            last_mel = F.stack_indices(np.arange(self.feat.end, self.feat.end + 64))[:, -1]
            k_avail = self.feat.end + int(np.sum(last_mel < mel_avail))
        if mel_avail > self.n_mel:
            new = F.mel_frames_from(self.pcm, self.pcm_first, self.n_mel, mel_avail - self.n_mel)
            self.mel = np.concatenate([self.mel, new])
            self.n_mel = mel_avail
        if k_avail > self.feat.end:
            import torch

            f = self.m._norm(F.stack(self.mel, np.arange(self.feat.end, k_avail),
                                     self.mel_first)).astype(np.float32)
            self.feat.append(torch.from_numpy(f))

    def _stage(self, src: _Rows, dst: _Rows, past: int, future: int, final: bool, fn) -> None:
        """Compute dst's newly final rows from src over the window they depend on."""
        ready = src.end if final else src.end - future
        if ready <= dst.end:
            return
        w0 = max(0, dst.end - past)
        w1 = src.end if final else min(src.end, ready + future)
        dst.append(fn(src.window(w0, w1), dst.end - w0, ready - w0))

    def _advance(self, final: bool) -> np.ndarray:
        import torch

        net, cfg = self.m.net, self.m.cfg
        self._new_features(final)
        inten, style = self._tensors
        self.m.ensure_threads()
        with self.m.lock, torch.no_grad():
            if self.feat.end > self.emo_done:  # emotion: causal, every available frame
                w0 = max(0, self.emo_done - self.emo_past)
                x = self.feat.window(w0, self.feat.end)[None]
                if self.emotion == AUTO:
                    mask = torch.ones(1, x.shape[1])
                    content = None
                    if net.emotion is None:  # one-encoder ablation: pooled from content
                        content = net.encode_content(x, mask)
                    ef = net.emotion_frames(x, mask, content)[0, self.emo_done - w0:]
                    self.emo_sum = self.emo_sum + ef.sum(0)
                self.emo_done = self.feat.end
            if self.emotion == AUTO:
                z = (self.emo_sum / max(self.emo_done, 1))[None]
                self.probabilities = torch.softmax(net.classify(z), -1)[0].numpy()
            else:
                z = self.m._z(self.emotion, None)
            guide = net.guide(z, inten, style)

            def conv(x, a, b):
                return net.encode_content(x[None], torch.ones(1, x.shape[0]))[0, a:b]

            self._stage(self.feat, self.content, self.enc_past, self.enc_future, final, conv)
            self._stage(self.content, self.hidden[0], 0, 0, final,
                        lambda x, a, b: net.decoder_input(x[None, a:b], z, inten)[0])
            for li, layer in enumerate(net.layers):
                def run(x, a, b, layer=layer):
                    return layer(x[None], torch.ones(1, x.shape[0]), guide, a, b)[0]

                self._stage(self.hidden[li], self.hidden[li + 1], cfg.attn_past,
                            cfg.attn_future, final, run)
            top = self.hidden[-1]
            out = net.output(top.window(self.emitted, top.end)[None])[0].numpy()
        self.emitted = top.end
        self._trim()
        return out.astype(np.float32)

    def _trim(self) -> None:
        """Forget what no future row needs."""
        cfg = self.m.cfg
        keep = {id(self.feat): min(self.content.end - self.enc_past, self.emo_done - self.emo_past),
                id(self.content): self.hidden[0].end}
        for li in range(cfg.n_layers):
            keep[id(self.hidden[li])] = self.hidden[li + 1].end - cfg.attn_past
        keep[id(self.hidden[-1])] = self.emitted
        for rows in (self.feat, self.content, *self.hidden):
            rows.trim(max(0, keep[id(rows)] - 2))
        keep_mel = max(0, int(F.stack_indices(np.array([self.feat.end]))[0, 0]) - 1)
        if keep_mel > self.mel_first:
            self.mel = self.mel[keep_mel - self.mel_first:]
            self.mel_first = keep_mel
        keep_sample = max(0, self.n_mel * F.HOP - F.WIN)  # next mel window starts after this
        if keep_sample > self.pcm_first:
            self.pcm = self.pcm[keep_sample - self.pcm_first:]
            self.pcm_first = keep_sample
