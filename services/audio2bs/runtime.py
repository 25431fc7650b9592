"""Inference: whole utterances and streams, from one loaded checkpoint.

`Audio2BS.utterance(pcm, rate, ...)` decodes a clip block by block (bounded memory for long
audio); `Audio2BS.stream(...)` returns a `Stream` that takes PCM chunks and returns the frames that
became final. Both run the same model (any `model.Audio2BSModel`, through its public stages) over
windows that cover its receptive field, so with an emotion label the streamed frames equal the
whole-clip frames; with `auto` the stream's emotion is the running mean of what it has heard so
far (the clip uses the whole clip's mean).

Checkpoints that carry an emotion recogniser (recognise.py) recognise `auto` from prosody
relative to the speaker: each `speaker` name (the service uses the robot's id: the person it
listens to) keeps a `SpeakerBaseline` of the utterances heard from it, and the decoder is driven
by the label embeddings weighted by the recogniser's posterior.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.audio2bs import features
from shared.blendshapes import NUM_BLENDSHAPES
from shared.emotions import AUTO, EMOTION_INDEX, EMOTIONS
from shared.speech import FPS, SAMPLE_RATE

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
    """A loaded audio2bs model (thread-safe: one forward at a time). `net` is a
    model.Audio2BSModel; `mean`/`std` normalise its input features."""

    def __init__(self, net, mean: np.ndarray, std: np.ndarray, *, max_seconds: float = 3600.0,
                 block_frames: int = 512, threads: int = 1, device: str = "cpu",
                 recogniser=None):
        import torch

        from shared.device import resolve_device

        torch.set_num_threads(threads)
        self.threads = threads
        self._tls = threading.local()
        self.device = resolve_device(device)
        self.net = net.to(self.device).eval()
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        self.max_seconds = max_seconds
        self.block = block_frames
        self.lock = threading.Lock()
        self.recogniser = recogniser  # recognise.EmotionRecogniser, or None (older checkpoints)
        self._baselines: dict = {}
        self._baselines_lock = threading.Lock()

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
        from services.audio2bs.model import load_checkpoint, model_from_checkpoint
        from services.audio2bs.recognise import EmotionRecogniser

        ck = load_checkpoint(Path(path))
        state = ck.get("emotion_recogniser")
        rec = EmotionRecogniser.from_state(state) if state is not None else None
        return cls(model_from_checkpoint(ck), np.asarray(ck["norm_mean"]),
                   np.asarray(ck["norm_std"]), recogniser=rec, **kw)

    def baseline(self, speaker: str):
        """The SpeakerBaseline of `speaker` (made on first use); None without a recogniser."""
        if self.recogniser is None:
            return None
        with self._baselines_lock:
            if speaker not in self._baselines:
                self._baselines[speaker] = self.recogniser.new_baseline()
            return self._baselines[speaker]

    def set_baseline(self, speaker: str, baseline) -> None:
        """Judge `speaker` against `baseline` from now on (e.g. one saved from a session)."""
        with self._baselines_lock:
            self._baselines[speaker] = baseline

    def recognise(self, pcm16k: np.ndarray, speaker: str | None = None, baseline=None,
                  remember: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(posterior (7,), prosody vector) of one utterance, judged against `baseline` (or
        `speaker`'s, to which the utterance is then added when `remember`)."""
        from services.audio2bs.prosody import prosody_features

        vec = prosody_features(pcm16k)
        base = baseline if baseline is not None else (
            self.baseline(speaker) if speaker is not None else None)
        probs = self.recogniser.probabilities(vec, base)
        if remember and baseline is None and base is not None:
            with self._baselines_lock:
                base.add(vec)
        return probs, vec

    def posterior_z(self, probs: np.ndarray):
        """The emotion vector (1, d_emotion) the decoder gets for a posterior: the label
        embeddings weighted by it (an unsure recognition blends the expressions)."""
        import torch

        labels = torch.arange(len(EMOTIONS), device=self.device)
        p = torch.as_tensor(probs, dtype=torch.float32, device=self.device)
        with torch.no_grad():
            return (p[:, None] * self.net.label_emotion(labels)).sum(0, keepdim=True)

    @property
    def n_styles(self) -> int:
        return self.net.n_styles

    # -- shared pieces ---------------------------------------------------------------------
    def normalise(self, feats: np.ndarray) -> np.ndarray:
        """Features as the model was trained on them (float32)."""
        return ((feats - self.mean) / self.std).astype(np.float32)

    def prepare(self, pcm: np.ndarray, rate: int) -> tuple[np.ndarray, list[str]]:
        """Any mono PCM at any rate -> float 16 kHz, with warnings; raises AudioError if unusable."""
        x = features.to_float(pcm)
        if not isinstance(rate, (int, np.integer)) or rate <= 0:
            raise features.AudioError(f"sample rate must be a positive integer, got {rate!r}")
        warnings = features.check_audio(x, int(rate), self.max_seconds)
        return features.resample(x, int(rate)), warnings

    def label_z(self, emotion: str):
        """The emotion vector of a label (1, d_emotion)."""
        import torch

        return self.net.label_emotion(torch.tensor([EMOTION_INDEX[emotion]], device=self.device))

    def controls(self, intensity: float, style: int):
        """The intensity and style tensors the decoder takes, style folded onto the model's."""
        import torch

        return (torch.tensor([float(intensity)], device=self.device),
                torch.tensor([int(style) % self.n_styles], device=self.device))

    # -- whole utterances ------------------------------------------------------------------
    def utterance(self, pcm: np.ndarray, rate: int, emotion: str = AUTO, intensity: float = 1.0,
                  style: int = 0, speaker: str | None = None, baseline=None) -> Result:
        """Decode a clip. With `auto` and a recogniser, the emotion is recognised relative to
        `baseline` (a prosody.SpeakerBaseline) or to `speaker`'s (which then remembers this
        utterance); with neither, against the training population."""
        import torch

        _check_controls(emotion, intensity, style)
        x, warnings = self.prepare(pcm, rate)
        feats = self.normalise(features.clip_features(x))  # (K, 256)
        K = len(feats)
        net = self.net
        self.ensure_threads()
        with self.lock, torch.no_grad():
            xt = torch.from_numpy(feats)[None].to(self.device)
            content = net.encode_content(xt)  # (1, K, d)
            z_audio = net.pool_emotion(net.encode_emotion(xt, content=content))
            probs = torch.softmax(net.classify_emotion(z_audio), -1)[0].cpu().numpy()
            z = z_audio if emotion == AUTO else self.label_z(emotion)
            if self.recogniser is not None and emotion == AUTO:
                probs, _ = self.recognise(x, speaker, baseline)
                z = self.posterior_z(probs)
            inten, sty = self.controls(intensity, style)
            out = np.empty((K, NUM_BLENDSHAPES), np.float32)
            for s in range(0, K, self.block):
                e = min(s + self.block, K)
                lo, hi = max(0, s - net.decode_past), min(K, e + net.decode_future)
                y = net.decode_window(content[:, lo:hi], z, inten, sty)[0]
                out[s:e] = y[s - lo:e - lo].cpu().numpy()
        label = EMOTIONS[int(probs.argmax())] if emotion == AUTO else emotion
        return Result(out, label, probs, warnings)

    def stream(self, emotion: str = AUTO, intensity: float = 1.0, style: int = 0,
               rate: int = SAMPLE_RATE, speaker: str | None = None) -> "Stream":
        _check_controls(emotion, intensity, style)
        return Stream(self, emotion, float(intensity), int(style), int(rate), speaker)


class _Rows:
    """Rows first..first+len-1 of a growing sequence, forgetting the oldest on request."""

    def __init__(self):
        self.data = None
        self.first = 0

    @property
    def end(self) -> int:
        return self.first + (0 if self.data is None else self.data.shape[0])

    def append(self, rows) -> None:
        import torch

        self.data = rows if self.data is None else torch.cat([self.data, rows])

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

    Each stage (features, the content encoder, each of the model's decode stages) keeps its
    outputs and computes only the rows that became final, over the window its receptive field
    needs, so a 100 ms chunk costs a few new rows per stage rather than a re-run over the
    context. With `auto`, the emotion vector is the running mean of the emotion features heard so
    far, taken when a row is computed.
    """

    # With a recogniser, `auto` is re-recognised from the last RECOGNISE_WINDOW_S of audio every
    # RECOGNISE_EVERY_S (prosody needs whole phrases; 84 ms of compute per 10 s of audio here;
    # held-out stream LVE 1.756 mm re-recognising every 1 s, 1.733 every 0.5 s, 1.721 every 0.3 s;
    # a 20 s window made every fifth 100 ms chunk cost ~116 ms in `morpheus bench audio2bs`
    # (p95), 6 s keeps it at 36 ms).
    RECOGNISE_EVERY_S = 0.5
    RECOGNISE_WINDOW_S = 6.0

    def __init__(self, model: Audio2BS, emotion: str, intensity: float, style: int, rate: int,
                 speaker: str | None = None):
        import torch

        if not 4000 <= rate <= 192000:
            raise features.AudioError(f"stream sample rate {rate} Hz is not speech audio "
                                      f"(4-192 kHz)")
        self.m, self.emotion, self.intensity, self.style, self.rate = (model, emotion, intensity,
                                                                       style, rate)
        self.pcm = np.zeros(0, np.float32)  # 16 kHz audio from absolute sample pcm_first on
        self.pcm_first = 0
        self.mel = np.zeros((0, features.N_MELS), np.float32)  # mel frames from mel_first on
        self.mel_first = 0
        self.n_mel = 0
        self.feat = _Rows()  # normalised features per 30 fps frame
        self.content = _Rows()
        self.decoded: list[_Rows] = []  # one per decode stage, made on the first advance
        self.emo_sum = torch.zeros(model.net.d_emotion, device=model.device)
        self.emo_done = 0
        self.emitted = 0
        self.finished = False
        self.samples_in = 0
        self.probabilities = np.full(len(EMOTIONS), 1.0 / len(EMOTIONS), np.float32)
        self._controls = model.controls(intensity, style)
        self._z_label = None if emotion == AUTO else model.label_z(emotion)
        self.speaker = speaker
        self._recognising = emotion == AUTO and model.recogniser is not None
        self._heard = np.zeros(0, np.float32)  # recent 16 kHz audio for the recogniser
        self._heard_new = 0
        self._z_recognised = model.posterior_z(self.probabilities) if self._recognising else None

    @property
    def lookahead_s(self) -> float:
        """Audio needed past a frame's time before it is final (algorithmic look-ahead)."""
        return (self.m.net.receptive_future / FPS
                + (features.LOOKAHEAD_SAMPLES + features.HOP / 2) / SAMPLE_RATE)

    @property
    def recognised(self) -> str:
        return self.emotion if self.emotion != AUTO else EMOTIONS[int(self.probabilities.argmax())]

    def push(self, chunk: np.ndarray) -> np.ndarray:
        """Add audio (int16 or float, at the stream's rate); returns (n, 33) newly final frames."""
        if self.finished:
            raise ValueError("this stream has finished; start a new one")
        x = features.to_float(chunk)
        if self.rate != SAMPLE_RATE:
            x = features.resample(x, self.rate)  # per chunk: edge effects < 1 ms at chunk joins
        self.samples_in += len(x)
        if self.samples_in / SAMPLE_RATE > self.m.max_seconds:
            raise features.AudioError(f"the stream passed {self.m.max_seconds:.0f} s; end it with "
                                      f"a final chunk and start a new one")
        self.pcm = np.concatenate([self.pcm, x])
        if self._recognising:
            keep = int(self.RECOGNISE_WINDOW_S * SAMPLE_RATE)
            self._heard = np.concatenate([self._heard, x])[-keep:]
            self._heard_new += len(x)
            if self._heard_new >= self.RECOGNISE_EVERY_S * SAMPLE_RATE:
                self._recognise(remember=False)
        return self._advance(final=False)

    def _recognise(self, remember: bool) -> None:
        """Re-recognise the emotion from the recent audio (the speaker's baseline remembers the
        stream once, when it ends)."""
        probs, _ = self.m.recognise(self._heard, self.speaker, remember=remember)
        self.probabilities = probs
        self._z_recognised = self.m.posterior_z(probs)
        self._heard_new = 0

    def finish(self) -> np.ndarray:
        """End of stream: the remaining frames (the audio ends with silence)."""
        if self.finished:
            return np.zeros((0, NUM_BLENDSHAPES), np.float32)
        if self._recognising and len(self._heard):
            self._recognise(remember=True)
        out = self._advance(final=True)
        self.finished = True
        return out

    # -- stages ----------------------------------------------------------------------------
    def _new_features(self, final: bool) -> None:
        n_abs = self.pcm_first + len(self.pcm)
        if final:
            k_avail = features.num_frames(n_abs)
            mel_avail = int(features.stack_indices(np.array([max(k_avail - 1, 0)]))[0, -1]) + 1
        else:  # mel frame j is complete when its window (centre 160 j, +-200) has arrived
            mel_avail = max(0, (n_abs - features.WIN // 2) // features.HOP + 1)
            last_mel = features.stack_indices(np.arange(self.feat.end, self.feat.end + 64))[:, -1]
            k_avail = self.feat.end + int(np.sum(last_mel < mel_avail))
        if mel_avail > self.n_mel:
            new = features.mel_frames_from(self.pcm, self.pcm_first, self.n_mel,
                                           mel_avail - self.n_mel)
            self.mel = np.concatenate([self.mel, new])
            self.n_mel = mel_avail
        if k_avail > self.feat.end:
            import torch

            stacked = features.stack(self.mel, np.arange(self.feat.end, k_avail), self.mel_first)
            self.feat.append(torch.from_numpy(self.m.normalise(stacked)).to(self.m.device))

    @staticmethod
    def _stage(src: _Rows, dst: _Rows, past: int, future: int, final: bool, run) -> None:
        """Compute dst's newly final rows from src over the window they depend on."""
        ready = src.end if final else src.end - future
        if ready <= dst.end:
            return
        w0 = max(0, dst.end - past)
        w1 = src.end if final else min(src.end, ready + future)
        dst.append(run(src.window(w0, w1), dst.end - w0, ready - w0))

    def _emotion(self):
        """The emotion vector now: the label's, or the running mean of the emotion features of
        every frame heard so far (the emotion encoder is causal: each frame is final at once)."""
        import torch

        net = self.m.net
        if self.feat.end > self.emo_done:
            if self.emotion == AUTO and not self._recognising:
                w0 = max(0, self.emo_done - net.emotion_past)
                frames = net.encode_emotion(self.feat.window(w0, self.feat.end)[None])
                self.emo_sum = self.emo_sum + frames[0, self.emo_done - w0:].sum(0)
            self.emo_done = self.feat.end
        if self.emotion != AUTO:
            return self._z_label
        if self._recognising:
            return self._z_recognised
        z = (self.emo_sum / max(self.emo_done, 1))[None]
        self.probabilities = torch.softmax(net.classify_emotion(z), -1)[0].cpu().numpy()
        return z

    def _advance(self, final: bool) -> np.ndarray:
        import torch

        net = self.m.net
        self._new_features(final)
        self.m.ensure_threads()
        with self.m.lock, torch.no_grad():
            z = self._emotion()

            def content(window, a, b):
                return net.encode_content(window[None])[0, a:b]

            self._stage(self.feat, self.content, net.content_past, net.content_future, final,
                        content)
            stages = net.decode_stages(z, *self._controls)
            if not self.decoded:
                self.decoded = [_Rows() for _ in stages]
            src = self.content
            for stage, dst in zip(stages, self.decoded):
                self._stage(src, dst, stage.past, stage.future, final, stage.run)
                src = dst
            top = self.decoded[-1]
            if top.end > self.emitted:
                out = top.window(self.emitted, top.end).cpu().numpy().astype(np.float32)
            else:
                out = np.zeros((0, NUM_BLENDSHAPES), np.float32)
            self.emitted = top.end
            self._trim(stages)
        return out

    def _trim(self, stages) -> None:
        """Forget what no future row needs (two rows of margin)."""
        chain = [self.content, *self.decoded]
        keep = [(self.feat, min(self.content.end - self.m.net.content_past,
                                self.emo_done - self.m.net.emotion_past))]
        keep += [(src, dst.end - stage.past)
                 for src, dst, stage in zip(chain, chain[1:], stages)]
        keep.append((chain[-1], self.emitted))
        for rows, keep_from in keep:
            if rows.end:
                rows.trim(max(0, keep_from - 2))
        keep_mel = max(0, int(features.stack_indices(np.array([self.feat.end]))[0, 0]) - 1)
        if keep_mel > self.mel_first:
            self.mel = self.mel[keep_mel - self.mel_first:]
            self.mel_first = keep_mel
        # the next mel window starts after this sample
        keep_sample = max(0, self.n_mel * features.HOP - features.WIN)
        if keep_sample > self.pcm_first:
            self.pcm = self.pcm[keep_sample - self.pcm_first:]
            self.pcm_first = keep_sample
