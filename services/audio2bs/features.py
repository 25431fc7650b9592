"""Audio features: log-mel at 16 kHz, 100 frames/s, stacked to the 30 fps blendshape frames.

Frames are placed at absolute sample positions (mel frame j is centred on sample 160 j), so the
features of a clip computed at once and those computed chunk by chunk while streaming are the
same numbers. Blendshape frame k (time k/30 s) sees the 4 mel frames centred at
round(10 k / 3) - 2 ... + 1, i.e. the audio from ~37 ms before to ~28 ms after its time.
"""
from __future__ import annotations

from functools import lru_cache
from math import gcd

import numpy as np

from shared.speech import FPS, SAMPLE_RATE

HOP = 160  # 10 ms
WIN = 400  # 25 ms
N_FFT = 512
N_MELS = 64
STACK = 4  # mel frames per blendshape frame
STACK_OFFSET = -2  # first stacked mel frame relative to round(10 k / 3)
FEAT_DIM = N_MELS * STACK
# Samples after a blendshape frame's time that its features need (the feature look-ahead).
LOOKAHEAD_SAMPLES = (STACK + STACK_OFFSET - 1) * HOP + WIN // 2 + 1


class AudioError(ValueError):
    """Audio that cannot be turned into features, with what to do about it."""


@lru_cache(maxsize=1)
def _mel_basis() -> np.ndarray:
    import librosa

    return librosa.filters.mel(sr=SAMPLE_RATE, n_fft=N_FFT, n_mels=N_MELS, fmin=50.0,
                               fmax=SAMPLE_RATE / 2).astype(np.float32)  # (64, 257)


@lru_cache(maxsize=1)
def _window() -> np.ndarray:
    return np.hanning(WIN + 2)[1:-1].astype(np.float32)


def resample(pcm: np.ndarray, rate: int, target: int = SAMPLE_RATE) -> np.ndarray:
    """Polyphase resampling (exact ratio) of float audio."""
    from scipy.signal import resample_poly

    if rate == target:
        return np.asarray(pcm, np.float32)
    if not 4000 <= rate <= 192000:
        raise AudioError(f"sample rate {rate} Hz is not audio speech; expected 4-192 kHz")
    g = gcd(int(rate), int(target))
    return resample_poly(np.asarray(pcm, np.float32), target // g, rate // g).astype(np.float32)


def mel_frames(pcm: np.ndarray, first: int, count: int) -> np.ndarray:
    """Log-mel frames first .. first+count-1 of 16 kHz audio `pcm` (zeros outside it), (count, 64).

    Frame j is the 25 ms Hann window centred on sample 160 j."""
    if count <= 0:
        return np.zeros((0, N_MELS), np.float32)
    start = first * HOP - WIN // 2
    stop = (first + count - 1) * HOP - WIN // 2 + WIN
    lo, hi = max(start, 0), min(stop, len(pcm))
    seg = np.zeros(stop - start, np.float32)
    if hi > lo:
        seg[lo - start:hi - start] = pcm[lo:hi]
    frames = np.lib.stride_tricks.sliding_window_view(seg, WIN)[::HOP]  # (count, 400)
    spec = np.abs(np.fft.rfft(frames * _window(), n=N_FFT, axis=1)) ** 2  # (count, 257)
    mel = spec.astype(np.float32) @ _mel_basis().T
    return np.log(mel + 1e-6).astype(np.float32)


def num_frames(n_samples: int) -> int:
    """Blendshape frames (30 fps) of a clip of n_samples at 16 kHz: frame k at k/30 s < end."""
    return int(np.ceil(n_samples * FPS / SAMPLE_RATE))


def num_mel_frames(n_samples: int) -> int:
    return int(np.ceil(n_samples / HOP)) + STACK


def logmel(pcm: np.ndarray) -> np.ndarray:
    """All mel frames a clip's blendshape frames need, (J, 64)."""
    return mel_frames(pcm, 0, num_mel_frames(len(pcm)))


def stack_indices(frames: np.ndarray) -> np.ndarray:
    """(K,) blendshape frame indices -> (K, 4) mel frame indices (may be < 0 near the start)."""
    centre = np.floor(np.asarray(frames) * (100.0 / FPS) + 0.5).astype(np.int64)
    return centre[:, None] + STACK_OFFSET + np.arange(STACK)[None, :]


def stack(mel: np.ndarray, frames: np.ndarray, mel_first: int = 0) -> np.ndarray:
    """Model input for blendshape frames `frames`: (K, 4*64). `mel` holds frames from mel_first;
    indices before the clip use the silence frame (log of the floor)."""
    idx = stack_indices(frames) - mel_first
    silence = np.full((1, N_MELS), np.log(1e-6), np.float32)
    padded = np.concatenate([silence, mel], 0)
    idx = np.where(idx < 0, -1, idx) + 1
    if idx.max(initial=0) >= len(padded):
        raise ValueError("not enough mel frames for the requested blendshape frames")
    return padded[idx].reshape(len(frames), FEAT_DIM)


def clip_features(pcm16k: np.ndarray) -> np.ndarray:
    """(K, 256) features of a whole clip, K = num_frames(len(pcm16k))."""
    k = num_frames(len(pcm16k))
    return stack(logmel(pcm16k), np.arange(k))


def to_float(pcm: np.ndarray) -> np.ndarray:
    """int16 or float audio -> float32 in [-1, 1]; refuses what is not mono audio."""
    a = np.asarray(pcm)
    if a.ndim not in (1, 2):
        raise AudioError(f"audio must be mono samples, got an array of shape {a.shape}")
    # scale integers first: mixing channels down makes floats, which would then pass as
    # already-scaled audio at +-32767
    if a.dtype == np.int16:
        a = a.astype(np.float32) / 32768.0
    elif a.dtype.kind == "i":
        a = (a / float(np.iinfo(a.dtype).max)).astype(np.float32)
    if a.ndim == 2:  # (N, channels): mix down
        a = a.mean(axis=1) if a.shape[1] <= 8 else a.mean(axis=0)
    a = a.astype(np.float32)
    if not np.all(np.isfinite(a)):
        raise AudioError("audio contains NaN or infinity; check the decoder that produced it")
    return a


def check_audio(pcm: np.ndarray, rate: int, max_seconds: float) -> list[str]:
    """Raise AudioError for unusable audio; return warnings for usable-but-odd audio."""
    warnings = []
    if len(pcm) == 0:
        raise AudioError("the audio is empty (0 samples); pass a clip with speech in it")
    dur = len(pcm) / rate
    if dur > max_seconds:
        raise AudioError(f"the audio is {dur:.0f} s long, over the {max_seconds:.0f} s limit; "
                         f"split it, stream it on speech/pcm, or raise max_seconds")
    peak = float(np.max(np.abs(pcm)))
    if peak < 1e-4:
        warnings.append("the audio is silent: the face will stay at rest")
    clipped = float(np.mean(np.abs(pcm) >= 0.999))
    if clipped > 0.01:
        warnings.append(f"{clipped:.1%} of the samples are clipped: lower the input gain")
    return warnings


def mel_frames_from(pcm: np.ndarray, pcm_first: int, first: int, count: int) -> np.ndarray:
    """Like `mel_frames` for a stream's buffer that holds the audio from absolute sample
    `pcm_first` on (the samples before it are no longer needed)."""
    start = first * HOP - WIN // 2  # absolute first sample of the first window
    if 0 <= start < pcm_first:
        raise ValueError("the stream buffer was trimmed past a window that is still needed")
    lead = pcm_first % HOP  # left-pad so that the buffer starts on the hop grid
    base = (pcm_first - lead) // HOP
    buf = np.concatenate([np.zeros(lead, np.float32), pcm]) if lead else pcm
    return mel_frames(buf, first - base, count)
