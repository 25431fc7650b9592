"""Utterance prosody: the features emotion is recognised from, and the speaker's own baseline.

What a listener hears as emotion is mostly prosody relative to the speaker: a high, wide pitch is
happy or afraid for one voice and ordinary for another. Measured on the corpus's held-out voices
(two voices never trained on), utterance statistics alone recognised 55 % of the 7 emotions; the
same statistics taken relative to the speaker's other utterances (unlabelled) recognised 85-94 %.
So recognition here is two parts: `prosody_features` (one vector per utterance: pitch level,
range and movement, voicing and pause rhythm, loudness, spectral tilt, and the mel spectrum's
mean, spread and movement over voiced frames) and `SpeakerBaseline` (robust statistics of the
vectors a speaker has produced so far, shrunk towards the training population's until enough
have been heard), whose `normalise` is what the classifier sees.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.audio2bs import features
from shared.speech import SAMPLE_RATE

F0_MIN, F0_MAX = 60.0, 500.0  # Hz: the range of adult and child voices
_F0_FRAME = 1024  # 64 ms: two periods of the lowest pitch
_SILENCE_DB = 30.0  # frames this far below the utterance's loudest are silence (pauses)
_SCALARS = ("f0_mean", "f0_std", "f0_p5", "f0_p95", "f0_motion", "voiced_rate",
            "pause_fraction", "pause_rate", "speech_s", "energy_mean", "energy_std",
            "energy_range", "centroid", "tilt", "centroid_over_f0")
PROSODY_DIM = len(_SCALARS) + 3 * features.N_MELS


def _frame_tracks(pcm16k: np.ndarray) -> dict[str, np.ndarray]:
    """Per 10 ms frame: log2 F0 (nan where unvoiced), log energy, spectral centroid and tilt."""
    import librosa

    x = np.asarray(pcm16k, np.float32)
    if len(x) < _F0_FRAME:
        x = np.pad(x, (0, _F0_FRAME - len(x)))
    f0 = librosa.yin(x, fmin=F0_MIN, fmax=F0_MAX, sr=SAMPLE_RATE, frame_length=_F0_FRAME,
                     hop_length=features.HOP, center=True)
    spec = np.abs(librosa.stft(x, n_fft=512, hop_length=features.HOP, win_length=features.WIN,
                               center=True)) ** 2  # (257, J)
    n = min(len(f0), spec.shape[1])
    f0, spec = f0[:n], spec[:, :n]
    energy = 10 * np.log10(spec.sum(0) + 1e-10)
    freqs = np.linspace(0, SAMPLE_RATE / 2, spec.shape[0])
    centroid = (freqs[:, None] * spec).sum(0) / (spec.sum(0) + 1e-12)
    lo, hi = spec[8:48].sum(0), spec[96:192].sum(0)  # 250-1500 Hz against 3-6 kHz
    tilt = 10 * np.log10(lo + 1e-10) - 10 * np.log10(hi + 1e-10)
    speech = energy > energy.max() - _SILENCE_DB
    # yin reports a pitch everywhere; keep it where the frame is loud and the pitch in range
    voiced = speech & (f0 > F0_MIN * 1.05) & (f0 < F0_MAX * 0.95) & (tilt > 0)
    return {"logf0": np.where(voiced, np.log2(np.maximum(f0, 1.0)), np.nan), "energy": energy,
            "speech": speech, "voiced": voiced, "centroid": centroid, "tilt": tilt}


def _runs(mask: np.ndarray) -> int:
    """Number of runs of True in a boolean track."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    return int(np.sum(np.diff(m) == 1))


def prosody_features(pcm16k: np.ndarray) -> np.ndarray:
    """One utterance's prosody vector (PROSODY_DIM,), float32; finite for any audio (silence
    included: its statistics are zeros)."""
    t = _frame_tracks(pcm16k)
    speech, voiced = t["speech"], t["voiced"]
    idx = np.flatnonzero(speech)
    if len(idx) < 3 or voiced.sum() < 3:
        return np.zeros(PROSODY_DIM, np.float32)
    span = slice(idx[0], idx[-1] + 1)
    span_s = (idx[-1] - idx[0] + 1) * features.HOP / SAMPLE_RATE
    lf = t["logf0"][voiced]
    motion = np.abs(np.diff(t["logf0"]))
    motion = motion[np.isfinite(motion)]
    inside = speech[span]
    e = t["energy"][speech]
    scal = [lf.mean(), lf.std(), np.percentile(lf, 5), np.percentile(lf, 95),
            motion.mean() if len(motion) else 0.0,
            _runs(voiced) / span_s, 1.0 - inside.mean(), _runs(~inside) / span_s, span_s,
            e.mean() - t["energy"].max(), e.std(), np.percentile(e, 95) - np.percentile(e, 10),
            np.log2(t["centroid"][voiced].mean() + 1.0), t["tilt"][voiced].mean(),
            np.log2(t["centroid"][voiced].mean() + 1.0) - lf.mean()]
    mel = features.logmel(np.asarray(pcm16k, np.float32))
    n = min(len(mel), len(voiced))
    mv = mel[:n][voiced[:n]] if voiced[:n].sum() >= 3 else mel[:n]
    moving = np.abs(np.diff(mel[:n], axis=0))
    delta = moving[speech[1:n]] if speech[1:n].sum() else moving
    out = np.concatenate([np.asarray(scal, np.float64), mv.mean(0), mv.std(0), delta.mean(0)])
    return np.nan_to_num(out).astype(np.float32)


@dataclass
class SpeakerBaseline:
    """What one speaker sounds like on average: robust centre and spread of their utterances'
    prosody vectors, shrunk towards the training population's (`prior_*`) with the weight of
    `prior_utterances` utterances, so a speaker heard once is judged mostly against everyone
    and one heard for a while against themselves. Keeps the last `window` utterances (a speaker
    who changes mood for a long time moves their own baseline: that is what a listener does too)."""

    prior_mean: np.ndarray
    prior_std: np.ndarray
    prior_utterances: float = 3.0
    window: int = 60
    seen: list[np.ndarray] = field(default_factory=list)

    def add(self, vec: np.ndarray) -> None:
        self.seen.append(np.asarray(vec, np.float32))
        del self.seen[:-self.window]

    def centre_spread(self) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.seen)
        if n == 0:
            return self.prior_mean, self.prior_std
        v = np.stack(self.seen)
        w = n / (n + self.prior_utterances)
        centre = w * np.median(v, 0) + (1 - w) * self.prior_mean
        spread = v.std(0) if n > 1 else self.prior_std
        spread = np.sqrt(w * spread ** 2 + (1 - w) * self.prior_std ** 2)
        return centre, np.maximum(spread, 1e-3 * self.prior_std + 1e-6)

    def normalise(self, vec: np.ndarray) -> np.ndarray:
        centre, spread = self.centre_spread()
        return ((np.asarray(vec, np.float32) - centre) / spread).astype(np.float32)
