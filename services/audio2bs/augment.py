"""Domain randomisation of training speech: the synthesizer's clean audio made to sound like a
person in a room, picked up by some microphone over some channel.

A model trained on one synthesizer's studio-clean output learns that synthesizer; these effects
randomise what it should not rely on (vocal-tract length, pitch, room, noise, channel, level,
microphone) while keeping what the labels depend on: the timing. Every effect returns exactly as
many samples as it gets, and none delays the signal: filters are zero-phase (forward-backward or
applied as a real gain in the frequency domain), resampling is polyphase or FFT-based (no
delay), the pitch shift reads each segment within 7 ms of its place, and each room impulse
response has its direct path at sample 0 with the largest amplitude. `tests/audio2bs/test_augment.py` checks this on speech with known phoneme times.

All on 16 kHz float audio. Each effect has a probability and its ranges in one frozen dataclass;
`AugmentConfig` gathers them with the order of the chain (speaker -> room -> noise -> microphone ->
level -> channel, the order a real recording goes through).

Cost, CPU per second of corpus audio (2-core development machine, beside a training): the
default chain 6.0 ms (vocal tract 2.8-7.4, pitch 7.4-8.2, room 0.9, noise 0.3-0.8, microphone 0.8,
channel 0.1-1.1 when on), against 8.5 ms for synthesis, resampling and log-mel; on 70 % of the
4.1 h of training audio about 60 s of CPU, some 30 s of a corpus build that took 2:40.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from shared.speech import SAMPLE_RATE

SPEED_OF_SOUND = 343.0  # m/s


def _check_p(p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"probability {p} outside [0, 1]")


def _check_range(name: str, r: tuple[float, float], lo: float, hi: float) -> None:
    if not lo <= r[0] <= r[1] <= hi:
        raise ValueError(f"{name}={r} must satisfy {lo} <= low <= high <= {hi}")


def _uniform(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1]))


# -- speaker: vocal-tract length and pitch -----------------------------------------------------

@dataclass(frozen=True)
class VocalTract:
    """Warp of the spectral envelope's frequency axis (a shorter tract has higher formants)."""
    p: float = 0.5
    factor: tuple[float, float] = (0.85, 1.2)  # > 1 moves formants up (shorter tract)
    n_fft: int = 512  # 32 ms: resolves harmonics of voices above ~60 Hz
    lifter: int = 30  # cepstral coefficients kept as "envelope" (below the pitch quefrency)

    def __post_init__(self):
        _check_p(self.p)
        _check_range("factor", self.factor, 0.5, 2.0)


def _stft(x: np.ndarray, n_fft: int) -> np.ndarray:
    import librosa

    return librosa.stft(x, n_fft=n_fft, hop_length=n_fft // 4)


def _istft(spec: np.ndarray, n_fft: int, n: int) -> np.ndarray:
    import librosa

    return librosa.istft(spec, hop_length=n_fft // 4, length=n).astype(np.float32)


def _envelope(logmag: np.ndarray, lifter: int) -> np.ndarray:
    """Smooth spectral envelope per frame: the log magnitude's first `lifter` cepstral terms."""
    from scipy.fft import dct, idct

    cep = dct(logmag, type=2, norm="ortho", axis=0)
    cep[lifter:] = 0
    return idct(cep, type=2, norm="ortho", axis=0)


def _along_frequency(values: np.ndarray, factor: float) -> np.ndarray:
    """values (bins, frames) resampled so that bin f gets the value at bin f / factor."""
    n = values.shape[0]
    src = np.clip(np.arange(n, dtype=np.float64) / factor, 0, n - 1)
    lo = np.floor(src).astype(np.int64)
    hi = np.minimum(lo + 1, n - 1)
    w = (src - lo)[:, None]
    return (1 - w) * values[lo] + w * values[hi]


def warp_vocal_tract(x: np.ndarray, factor: float, cfg: VocalTract = VocalTract()) -> np.ndarray:
    """Scale the formant frequencies by `factor` and keep pitch, phase and timing.

    Per STFT frame the log magnitude is split into a smooth envelope (low cepstrum) and the fine
    harmonic structure; only the envelope is resampled along frequency, applied as a real
    per-bin gain, so each frame is filtered with zero phase and nothing moves in time.
    """
    spec = _stft(x, cfg.n_fft)
    env = _envelope(np.log(np.abs(spec) + 1e-6), cfg.lifter)
    # bounded to +-20 dB: where a formant moves onto a deep valley of the envelope (or onto the
    # empty band above a low-pass) the raw ratio would boost noise by 40 dB and more
    gain = np.exp(np.clip(_along_frequency(env, factor) - env, -2.3, 2.3))
    return _istft(spec * gain, cfg.n_fft, len(x))


@dataclass(frozen=True)
class Pitch:
    """Pitch shift in semitones; duration, formants' timing and every onset kept (WSOLA)."""
    p: float = 0.4
    semitones: tuple[float, float] = (-3.0, 3.0)
    frame_ms: float = 10.0  # WSOLA hop; its windows are twice as long
    # how far a segment may be read from its nominal place to continue the waveform: half the
    # longest pitch period (70 Hz); 5 ms broke a 76 Hz voice. It bounds the timing error.
    tolerance_ms: float = 7.0

    def __post_init__(self):
        _check_p(self.p)
        _check_range("semitones", self.semitones, -12.0, 12.0)
        if not 2.0 <= self.frame_ms <= 40.0 or not 0.0 <= self.tolerance_ms <= self.frame_ms:
            raise ValueError("frame_ms must be in [2, 40] and tolerance_ms in [0, frame_ms]")


def shift_pitch(x: np.ndarray, semitones: float, cfg: Pitch = Pitch()) -> np.ndarray:
    """Resample by 2^(semitones/12) (pitch and formants move, duration shrinks or grows), then
    stretch back to the original length with WSOLA, which copies waveform segments, each read
    within `tolerance_ms` of where it belongs, so no part of the utterance moves by more.

    Frame-domain alternatives smeared onsets over their window: librosa's pitch_shift (phase
    vocoder, then resampling) by up to 12 ms, a shift of the harmonics inside each STFT frame by
    up to 17 ms. WSOLA reads the nominal place wherever the signal is silent, so a word after
    a pause starts on time.
    """
    from scipy.signal import resample

    n = len(x)
    r = 2.0 ** (semitones / 12.0)
    z = resample(x.astype(np.float64), max(int(round(n / r)), 2))  # FFT: no delay
    hop = max(int(cfg.frame_ms * SAMPLE_RATE / 1000), 1)
    tol = int(cfg.tolerance_ms * SAMPLE_RATE / 1000)
    size = 2 * hop
    window = np.hanning(size + 1)[:size]  # periodic Hann: windows a hop apart sum to 1
    pad = tol + size
    zp = np.pad(z, (pad, pad + size))
    scale = len(z) / n
    y = np.zeros(n + 2 * size)
    prev = None
    for k in range(n // hop + 2):
        nominal = int(round(k * hop * scale)) - hop  # the window is centred on k * hop
        p = nominal
        if prev is not None:
            target = zp[pad + prev + hop:pad + prev + hop + size]  # what would continue it
            energy = float(np.dot(target, target))
            if energy > 1e-10:
                lo = nominal - tol
                seg = zp[pad + lo:pad + lo + size + 2 * tol]
                c = np.correlate(seg, target, "valid")
                c /= np.sqrt(np.convolve(seg ** 2, np.ones(size), "valid") * energy + 1e-20)
                # a small pull towards the nominal place: of near-equal matches (one pitch
                # period apart) the nearest wins, so the reading place does not drift
                c -= 0.2 * np.abs(np.arange(len(c)) - tol) / max(tol, 1)
                p = lo + int(np.argmax(c))
        y[k * hop:k * hop + size] += window * zp[pad + p:pad + p + size]
        prev = p
    return y[hop:hop + n].astype(np.float32)


# -- room: image-source shoebox impulse responses ---------------------------------------------

@dataclass(frozen=True)
class Room:
    """A random shoebox room: image sources up to `order` plus an exponential diffuse tail."""
    p: float = 0.4
    size_m: tuple[tuple[float, float], tuple[float, float], tuple[float, float]] = (
        (3.0, 10.0), (2.5, 8.0), (2.4, 4.0))  # length, width, height ranges
    absorption: tuple[float, float] = (0.15, 0.7)  # mean wall absorption coefficient (energy)
    distance_m: tuple[float, float] = (0.3, 2.5)  # source to microphone
    order: int = 3  # reflections per axis; later ones are covered by the diffuse tail
    wall_margin_m: float = 0.3  # source and microphone stay this far from walls

    def __post_init__(self):
        _check_p(self.p)
        for r in self.size_m:
            _check_range("size_m", r, 1.5, 50.0)
        _check_range("absorption", self.absorption, 0.01, 1.0)
        _check_range("distance_m", self.distance_m, 0.05, 20.0)
        if not 0 <= self.order <= 8:
            raise ValueError(f"order {self.order} outside [0, 8] (cost grows as order^3)")


def shoebox_rir(rng: np.random.Generator, cfg: Room = Room(),
                sr: int = SAMPLE_RATE) -> np.ndarray:
    """A room impulse response whose direct path is sample 0 with amplitude 1."""
    dims = np.array([_uniform(rng, r) for r in cfg.size_m])
    alpha = _uniform(rng, cfg.absorption)
    m = cfg.wall_margin_m
    mic = rng.uniform(m, dims - m)
    # the source at a random direction and distance from the microphone, kept inside the room
    for _ in range(50):
        d = rng.normal(size=3)
        src = mic + d / np.linalg.norm(d) * _uniform(rng, cfg.distance_m)
        if np.all(src > m) and np.all(src < dims - m):
            break
    else:
        src = np.clip(src, m, dims - m)
    # per-wall reflection coefficients (pressure), around the mean absorption
    walls_alpha = np.clip(alpha * rng.uniform(0.6, 1.4, (3, 2)), 0.01, 0.99)
    beta = np.sqrt(1.0 - walls_alpha)  # [axis, 0 = wall at 0 / 1 = wall at L]

    n = np.arange(-cfg.order, cfg.order + 1)
    coords, gains = [], []
    for axis in range(3):  # per axis: image coordinates and their wall-reflection gains
        c_ax, g_ax = [], []
        for q in (0, 1):  # q = 1 mirrors the source in the wall at 0
            pos = (1 - 2 * q) * src[axis] + 2 * n * dims[axis]
            # reflections off the wall at 0: |n - q|, off the wall at L: |n|
            g = beta[axis, 0] ** np.abs(n - q) * beta[axis, 1] ** np.abs(n)
            c_ax.append(pos)
            g_ax.append(g)
        coords.append(np.concatenate(c_ax))
        gains.append(np.concatenate(g_ax))
    X, Y, Z = np.meshgrid(*coords, indexing="ij")
    G = gains[0][:, None, None] * gains[1][None, :, None] * gains[2][None, None, :]
    dist = np.sqrt((X - mic[0]) ** 2 + (Y - mic[1]) ** 2 + (Z - mic[2]) ** 2).ravel()
    G = G.ravel()
    d0 = float(np.linalg.norm(src - mic))
    delay = (dist - d0) / SPEED_OF_SOUND * sr  # relative to the direct path: no delay
    amp = G * d0 / dist  # 1/r spreading, relative to the direct path

    volume = float(np.prod(dims))
    surface = 2 * (dims[0] * dims[1] + dims[0] * dims[2] + dims[1] * dims[2])
    rt60 = float(np.clip(0.161 * volume / (surface * alpha), 0.1, 1.5))  # Sabine
    n_taps = int(rt60 * sr) + 1
    keep = delay < n_taps
    h = np.zeros(n_taps)
    i0 = np.floor(delay[keep]).astype(np.int64)
    frac = delay[keep] - i0
    np.add.at(h, i0, amp[keep] * (1 - frac))  # linear split of fractional delays
    np.add.at(h, np.minimum(i0 + 1, n_taps - 1), amp[keep] * frac)
    # diffuse tail: after the image sources thin out, exponential decay at the room's RT60, its
    # level continuing the image-source response's energy at that time
    t_mix = min(int(np.percentile(delay, 50)), n_taps - 1)  # a short RT60 in a big room
    t = np.arange(n_taps)
    decay = np.exp(-6.9 * t / (rt60 * sr))  # -60 dB in rt60 (amplitude: ln(1000))
    win = slice(max(t_mix - sr // 100, 1), max(t_mix, 2))
    level = np.sqrt(np.mean(h[win] ** 2) + 1e-12) / decay[t_mix]
    tail = rng.normal(0, 1, n_taps) * decay * level
    tail *= np.clip((t - t_mix) / (0.005 * sr), 0, 1)  # fade in over 5 ms
    h = h + tail
    h[0] = 1.0  # the direct path: the largest tap, at 0
    h[1:] = np.clip(h[1:], -0.95, 0.95)
    return h.astype(np.float32)


def reverberate(x: np.ndarray, rir: np.ndarray) -> np.ndarray:
    from scipy.signal import fftconvolve

    return fftconvolve(x, rir)[: len(x)].astype(np.float32)


# -- background noise -------------------------------------------------------------------------

NOISE_COLOURS = ("white", "pink", "brown", "babble")


@dataclass(frozen=True)
class Noise:
    """Additive noise of a random colour at a random SNR (over the speech's mean power)."""
    p: float = 0.6
    snr_db: tuple[float, float] = (5.0, 40.0)
    colours: tuple[str, ...] = NOISE_COLOURS
    babble_talkers: tuple[int, int] = (3, 6)

    def __post_init__(self):
        _check_p(self.p)
        _check_range("snr_db", self.snr_db, -10.0, 80.0)
        bad = set(self.colours) - set(NOISE_COLOURS)
        if bad or not self.colours:
            raise ValueError(f"unknown noise colours {sorted(bad)}; choose from {NOISE_COLOURS}")
        _check_range("babble_talkers", self.babble_talkers, 1, 20)


def coloured_noise(n: int, exponent: float, rng: np.random.Generator) -> np.ndarray:
    """Noise with power spectrum ~ 1/f^exponent (0 white, 1 pink, 2 brown), unit variance."""
    from scipy import fft

    m = fft.next_fast_len(n, real=True)  # an awkward length costs several times more
    spec = fft.rfft(rng.normal(0, 1, m))
    f = fft.rfftfreq(m, 1 / SAMPLE_RATE)
    f[0] = f[1] if m > 1 else 1.0
    spec *= f ** (-exponent / 2)
    spec[0] = 0  # no DC: it would count as noise power but is inaudible
    y = fft.irfft(spec, m)[:n]
    return y / (np.std(y) + 1e-12)


def babble(speech: np.ndarray, talkers: int, rng: np.random.Generator) -> np.ndarray:
    """Babble from `speech` itself: several copies, reversed or not, at random circular offsets.

    Circular shifts of a few seconds put other phonemes under every frame, so the mixture is
    speech-shaped noise that carries none of this utterance's timing.
    """
    out = np.zeros(len(speech))
    for _ in range(talkers):
        s = speech[::-1] if rng.random() < 0.5 else speech
        out += np.roll(s, int(rng.integers(len(speech) // 4, 3 * len(speech) // 4 + 1)))
    out -= out.mean()
    return out / (np.std(out) + 1e-12)


def add_noise(x: np.ndarray, colour: str, snr_db: float, rng: np.random.Generator,
              talkers: int = 4) -> np.ndarray:
    if colour == "babble":
        noise = babble(x, talkers, rng)
    else:
        noise = coloured_noise(len(x), {"white": 0.0, "pink": 1.0, "brown": 2.0}[colour], rng)
    power = float(np.mean(x.astype(np.float64) ** 2)) + 1e-12
    return (x + noise * np.sqrt(power / 10 ** (snr_db / 10))).astype(np.float32)


# -- microphone colouring ---------------------------------------------------------------------

@dataclass(frozen=True)
class Microphone:
    """A smooth random EQ curve over log frequency plus a few peaking resonances."""
    p: float = 0.5
    tilt_db: float = 6.0  # the smooth curve stays within +-tilt_db
    knots: int = 6  # control points of the smooth curve, log-spaced 50 Hz..8 kHz
    peaks: tuple[int, int] = (0, 3)
    peak_gain_db: tuple[float, float] = (-9.0, 9.0)
    # Broad peaks only, above 300 Hz: a zero-phase filter rings symmetrically, for about
    # Q / (pi f) before an onset too (Q 6 at 150 Hz moved a /t/ onset 17 ms early)
    peak_q: tuple[float, float] = (0.7, 3.0)
    peak_hz: tuple[float, float] = (300.0, 6500.0)

    def __post_init__(self):
        _check_p(self.p)
        if not 0 <= self.tilt_db <= 24 or self.knots < 2:
            raise ValueError("tilt_db must be in [0, 24] and knots >= 2")
        _check_range("peaks", self.peaks, 0, 10)
        _check_range("peak_gain_db", self.peak_gain_db, -24.0, 24.0)
        _check_range("peak_q", self.peak_q, 0.3, 30.0)
        _check_range("peak_hz", self.peak_hz, 20.0, SAMPLE_RATE / 2)


def microphone_curve(freqs: np.ndarray, rng: np.random.Generator,
                     cfg: Microphone = Microphone()) -> np.ndarray:
    """Gain in dB at `freqs` (Hz)."""
    lf = np.log2(np.maximum(freqs, 20.0))
    kx = np.linspace(np.log2(50.0), np.log2(SAMPLE_RATE / 2), cfg.knots)
    db = np.interp(lf, kx, rng.uniform(-cfg.tilt_db, cfg.tilt_db, cfg.knots))
    for _ in range(int(rng.integers(cfg.peaks[0], cfg.peaks[1] + 1))):
        fc = np.exp(rng.uniform(np.log(cfg.peak_hz[0]), np.log(cfg.peak_hz[1])))
        bw_oct = 1.0 / _uniform(rng, cfg.peak_q)  # Q ~ 1 / bandwidth in octaves
        db += _uniform(rng, cfg.peak_gain_db) * np.exp(-0.5 * ((lf - np.log2(fc)) / bw_oct) ** 2)
    return db


def apply_gain_curve(x: np.ndarray, db: np.ndarray | None = None, rng=None,
                     cfg: Microphone = Microphone()) -> np.ndarray:
    """Filter by a real (zero-phase) frequency response; zero padding keeps the wrap-around out."""
    from scipy import fft

    n = fft.next_fast_len(len(x) + 2048, real=True)
    spec = fft.rfft(x, n)
    if db is None:
        db = microphone_curve(fft.rfftfreq(n, 1 / SAMPLE_RATE), rng, cfg)
    return fft.irfft(spec * 10 ** (db / 20), n)[: len(x)].astype(np.float32)


# -- level ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Level:
    """Gain in dB; sometimes driven into clipping as by an overloaded input."""
    p: float = 0.8
    gain_db: tuple[float, float] = (-20.0, 6.0)
    p_clip: float = 0.1
    clip_at: tuple[float, float] = (0.2, 0.6)  # of the peak: where the clipping starts

    def __post_init__(self):
        _check_p(self.p)
        _check_p(self.p_clip)
        _check_range("gain_db", self.gain_db, -60.0, 30.0)
        _check_range("clip_at", self.clip_at, 0.01, 1.0)


def change_level(x: np.ndarray, gain_db: float, clip_at: float | None = None) -> np.ndarray:
    y = x * np.float32(10 ** (gain_db / 20))
    if clip_at is not None:
        c = clip_at * float(np.max(np.abs(y)) + 1e-12)
        y = np.clip(y, -c, c)
    return np.clip(y, -1.0, 1.0).astype(np.float32)  # the converter's full scale clips anyway


# -- channel: band limits and codecs ----------------------------------------------------------

CODECS = ("telephone", "resample8k", "mulaw", "lowpass")


@dataclass(frozen=True)
class Channel:
    """One band limit or codec: telephone band, 8 kHz resampling, 8-bit mu-law, MP3-like low-pass."""
    p: float = 0.35
    codecs: tuple[str, ...] = CODECS
    telephone_hz: tuple[float, float] = (300.0, 3400.0)
    lowpass_hz: tuple[float, float] = (3500.0, 7000.0)  # low-bitrate MP3 cuts the top band

    def __post_init__(self):
        _check_p(self.p)
        bad = set(self.codecs) - set(CODECS)
        if bad or not self.codecs:
            raise ValueError(f"unknown codecs {sorted(bad)}; choose from {CODECS}")
        _check_range("telephone_hz", self.telephone_hz, 20.0, SAMPLE_RATE / 2 - 1)
        _check_range("lowpass_hz", self.lowpass_hz, 500.0, SAMPLE_RATE / 2 - 1)


def _zero_phase(x: np.ndarray, sos: np.ndarray) -> np.ndarray:
    from scipy.signal import sosfiltfilt

    return sosfiltfilt(sos, x).astype(np.float32)


def telephone(x: np.ndarray, band: tuple[float, float] = (300.0, 3400.0)) -> np.ndarray:
    from scipy.signal import butter

    return _zero_phase(x, butter(4, band, "bandpass", fs=SAMPLE_RATE, output="sos"))


def resample_8k(x: np.ndarray) -> np.ndarray:
    """Down to 8 kHz and back; resample_poly's linear-phase filter is centred (no delay)."""
    from scipy.signal import resample_poly

    return _fit_length(resample_poly(resample_poly(x, 1, 2), 2, 1), len(x))


def mulaw(x: np.ndarray, bits: int = 8) -> np.ndarray:
    """G.711-style mu-law companding quantised to `bits` bits."""
    mu = 255.0
    y = np.sign(x) * np.log1p(mu * np.minimum(np.abs(x), 1.0)) / np.log1p(mu)
    levels = 2 ** (bits - 1)
    y = np.round(y * levels) / levels
    return (np.sign(y) * np.expm1(np.abs(y) * np.log1p(mu)) / mu).astype(np.float32)


def lowpass(x: np.ndarray, cutoff_hz: float) -> np.ndarray:
    from scipy.signal import butter

    return _zero_phase(x, butter(8, cutoff_hz, "low", fs=SAMPLE_RATE, output="sos"))


def apply_codec(x: np.ndarray, codec: str, rng: np.random.Generator,
                cfg: Channel = Channel()) -> np.ndarray:
    if codec == "telephone":
        return telephone(x, cfg.telephone_hz)
    if codec == "resample8k":
        return resample_8k(x)
    if codec == "mulaw":
        return mulaw(x)
    if codec == "lowpass":
        return lowpass(x, _uniform(rng, cfg.lowpass_hz))
    raise ValueError(f"unknown codec {codec!r}; one of {CODECS}")


# -- the chain --------------------------------------------------------------------------------

@dataclass(frozen=True)
class AugmentConfig:
    """The whole chain; each stage draws its own on/off with its probability."""
    vocal_tract: VocalTract = field(default_factory=VocalTract)
    pitch: Pitch = field(default_factory=Pitch)
    room: Room = field(default_factory=Room)
    noise: Noise = field(default_factory=Noise)
    microphone: Microphone = field(default_factory=Microphone)
    level: Level = field(default_factory=Level)
    channel: Channel = field(default_factory=Channel)


def augment(pcm: np.ndarray, rng: np.random.Generator,
            cfg: AugmentConfig = AugmentConfig()) -> np.ndarray:
    """Randomised speaker, room, noise, microphone, level and channel; same length, no delay."""
    x = np.asarray(pcm, np.float32)
    if len(x) < 2048:  # too short to filter meaningfully (and below the STFT's size)
        return x.copy()
    c = cfg
    if rng.random() < c.vocal_tract.p:
        x = warp_vocal_tract(x, _uniform(rng, c.vocal_tract.factor), c.vocal_tract)
    if rng.random() < c.pitch.p:
        x = shift_pitch(x, _uniform(rng, c.pitch.semitones), c.pitch)
    if rng.random() < c.room.p:
        x = reverberate(x, shoebox_rir(rng, c.room))
    if rng.random() < c.noise.p:
        colour = c.noise.colours[int(rng.integers(len(c.noise.colours)))]
        talkers = int(rng.integers(c.noise.babble_talkers[0], c.noise.babble_talkers[1] + 1))
        x = add_noise(x, colour, _uniform(rng, c.noise.snr_db), rng, talkers)
    if rng.random() < c.microphone.p:
        x = apply_gain_curve(x, rng=rng, cfg=c.microphone)
    if rng.random() < c.level.p:
        clip = _uniform(rng, c.level.clip_at) if rng.random() < c.level.p_clip else None
        x = change_level(x, _uniform(rng, c.level.gain_db), clip)
    if rng.random() < c.channel.p:
        x = apply_codec(x, c.channel.codecs[int(rng.integers(len(c.channel.codecs)))], rng,
                        c.channel)
    return np.clip(x, -1.0, 1.0).astype(np.float32)


def _fit_length(y: np.ndarray, n: int) -> np.ndarray:
    y = np.asarray(y, np.float32)
    return y[:n] if len(y) >= n else np.pad(y, (0, n - len(y)))
