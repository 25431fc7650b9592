"""Domain randomisation: every effect changes the audio but neither its length nor its timing.

Timing is checked on real espeak-ng speech with known phoneme times: the energy onsets of the words
that follow a pause stay within 10 ms of the clean audio's, and the cross-correlation of the
energy envelopes (10 ms frames) peaks at lag 0 +- 1 frame.
"""
import numpy as np
import pytest

from services.audio2bs import augment as A
from services.audio2bs import features
from services.audio2bs.espeak import Prosody, synthesize
from shared.speech import SAMPLE_RATE


@pytest.fixture(scope="module")
def speech():
    """16 kHz speech with pauses between words, and the phoneme times that start after a pause.

    Words that start with a voiceless plosive and a vowel: their energy rises by tens of dB
    within a few ms, so the onset is sharp whatever the spectral colouring (a nasal rises
    gradually; a voiced plosive's pre-voicing lies below 300 Hz, so in the telephone band its
    energy rose 20 ms later, at the burst: the sound changed there, not its timing)."""
    s = synthesize("pick. top. cut. keep. ten. pack. tip. cap. kit", Prosody("en-us+m1", word_gap=25))
    x = features.resample(s.pcm, s.sample_rate).astype(np.float32)
    after_pause = [b.start_s for a, b in zip(s.phonemes, s.phonemes[1:])
                   if a.name.startswith("_") and a.end_s - a.start_s >= 0.15
                   and not b.name.startswith("_")]
    assert len(after_pause) >= 3
    return x, after_pause


def envelope(x: np.ndarray, hop: int, win: int = SAMPLE_RATE // 50) -> np.ndarray:
    """dB energy in 20 ms windows every `hop` samples, floored 30 dB below its peak.

    20 ms windows average over the glottal pulses of voices down to 50 Hz (shorter ones saw the
    pulses, whose spacing a pitch shift changes, and read unchanged onsets as moved); the floor
    keeps a raised noise floor or the silence's -90 dB from weighing more than the speech."""
    power = np.convolve(x.astype(np.float64) ** 2, np.ones(win) / win, "same")[::hop]
    e = 10 * np.log10(power + 1e-9)
    return np.maximum(e, e.max() - 30.0)


def rise(x: np.ndarray, hop: int) -> np.ndarray:
    """Onset strength: how much the dB energy rises per frame. A room's tail adds energy after
    each word (it shifted the plain envelope's correlation by 2-3 frames) but no rise."""
    e = envelope(x, hop)
    r = np.maximum(np.diff(e, prepend=e[0]), 0)
    # over 10 ms: frame to frame the rise comes in spikes (glottal pulses, the window's steps),
    # and spikes one frame apart do not correlate
    k = max(SAMPLE_RATE // 100 // hop, 1)
    return np.convolve(r, np.ones(k) / k, "same")


def _lag(a: np.ndarray, b: np.ndarray, max_lag: int) -> int:
    """Frames L by which b runs later than a: a[i] best matches b[i + L] (normalised
    cross-correlation over the overlap)."""
    scores = []
    for lag in range(-max_lag, max_lag + 1):
        i0, i1 = max(0, -lag), min(len(a), len(b) - lag)
        v, w = a[i0:i1] - a[i0:i1].mean(), b[i0 + lag:i1 + lag] - b[i0 + lag:i1 + lag].mean()
        scores.append(np.dot(v, w) / (np.linalg.norm(v) * np.linalg.norm(w) + 1e-12))
    return int(np.argmax(scores)) - max_lag


def local_lag(x: np.ndarray, y: np.ndarray, t: float) -> float:
    """How much later (s) y's energy rises than x's at the onset near phoneme time t (2.5 ms
    steps): the lag of their onset strengths' cross-correlation from t - 50 ms to t + 100 ms,
    within +-30 ms. Onset strength, not the envelope: reverberation fills in the envelope's rise
    over 10-30 ms (the direct sound still starts on time), which read as 20-30 ms late; the
    short window keeps the voiced stretch after the onset from outweighing it."""
    hop = SAMPLE_RATE // 400
    a, b = int((t - 0.05) * 400), int((t + 0.1) * 400)
    return _lag(rise(x, hop)[a:b], rise(y, hop)[a:b], 12) / 400


def envelope_lag(x: np.ndarray, y: np.ndarray) -> int:
    """Lag (10 ms frames) of y's onset strength against x's at the cross-correlation peak."""
    return _lag(rise(x, SAMPLE_RATE // 100), rise(y, SAMPLE_RATE // 100), 10)


def relative_difference(x, y) -> float:
    return float(np.sqrt(np.mean((y - x) ** 2) / np.mean(x ** 2)))


def _rng(seed=0):
    return np.random.default_rng(seed)


# (name, effect, least relative RMS difference it must make)
EFFECTS = [
    ("vocal tract 0.85", lambda x: A.warp_vocal_tract(x, 0.85), 0.1),
    ("vocal tract 1.2", lambda x: A.warp_vocal_tract(x, 1.2), 0.1),
    ("pitch -3", lambda x: A.shift_pitch(x, -3.0), 0.1),
    ("pitch +3", lambda x: A.shift_pitch(x, 3.0), 0.1),
    ("room", lambda x: A.reverberate(x, A.shoebox_rir(_rng(1))), 0.1),
    *[(f"noise {c}", (lambda x, c=c: A.add_noise(x, c, 10.0, _rng(2))), 0.2)
      for c in A.NOISE_COLOURS],
    ("microphone", lambda x: A.apply_gain_curve(x, rng=_rng(3)), 0.05),
    ("level -20 dB", lambda x: A.change_level(x, -20.0), 0.5),
    ("level +6 dB clipped", lambda x: A.change_level(x, 6.0, clip_at=0.3), 0.2),
    ("telephone", A.telephone, 0.1),
    ("8 kHz", A.resample_8k, 0.03),
    ("mu-law 8 bit", A.mulaw, 0.005),  # quantisation noise ~ -40 dB: small, but there
    ("mp3-like low-pass", lambda x: A.lowpass(x, 3500.0), 0.02),
]


@pytest.mark.parametrize("name,effect,least", EFFECTS, ids=[e[0] for e in EFFECTS])
def test_each_effect_changes_the_audio_but_not_its_length_or_timing(speech, name, effect, least):
    x, starts = speech
    y = effect(x.copy())
    assert y.shape == x.shape and y.dtype == np.float32
    assert relative_difference(x, y) > least
    assert abs(envelope_lag(x, y)) <= 1
    for t in starts:
        assert abs(local_lag(x, y, t)) <= 0.010, f"the onset near {t:.2f} s moved"


ALWAYS = A.AugmentConfig(  # every stage on, so each seed runs the whole chain with new draws
    vocal_tract=A.VocalTract(p=1), pitch=A.Pitch(p=1), room=A.Room(p=1),
    noise=A.Noise(p=1, snr_db=(10, 40)), microphone=A.Microphone(p=1),
    level=A.Level(p=1), channel=A.Channel(p=1))


def test_the_full_chain_keeps_length_and_timing(speech):
    """With all seven stages stacked the local measure sometimes loses an onset in the degraded
    audio (it then reads up to its 30 ms bound; looked at, the energy rose on time there, but a
    band limit had removed the burst or noise had buried it); the onsets as a whole stay put:
    measured 95-96 % within 10 ms, the median 2.5-5 ms (the pitch shift's WSOLA reads each segment
    within 7 ms of its place), and every utterance's onset envelope at lag 0 +- 1 frame."""
    x, starts = speech
    moved = []
    for seed in range(12):
        y = A.augment(x, _rng(seed), ALWAYS)
        assert y.shape == x.shape
        assert relative_difference(x, y) > 0.1
        assert abs(envelope_lag(x, y)) <= 1
        moved += [local_lag(x, y, t) for t in starts]
    moved = np.abs(moved)
    assert np.mean(moved <= 0.010) >= 0.88 and np.median(moved) <= 0.005, moved


def test_the_timing_measures_see_a_delay_of_20_ms(speech):
    """The positive control: the same measures do read a real 20 ms delay."""
    x, starts = speech
    y = np.concatenate([np.zeros(320, np.float32), x[:-320]])
    assert envelope_lag(x, y) == 2
    assert all(abs(local_lag(x, y, t) - 0.020) <= 0.0025 for t in starts)


def test_the_default_chain_costs_little_and_leaves_some_utterances_clean(speech):
    import time

    x, _ = speech
    A.augment(x, _rng(0))  # warm-up: librosa's first call
    t0 = time.perf_counter()
    outs = [A.augment(x, _rng(seed)) for seed in range(20)]
    per_second = (time.perf_counter() - t0) / (20 * len(x) / SAMPLE_RATE)
    assert per_second < 0.05  # measured 5 ms CPU (8-11 ms wall beside a training) per s
    assert all(o.shape == x.shape for o in outs)
    assert len({float(np.round(relative_difference(x, o), 4)) for o in outs}) > 15  # all differ


def test_room_impulse_response_starts_with_its_direct_path_and_decays():
    for seed in range(5):
        h = A.shoebox_rir(_rng(seed))
        assert h[0] == 1.0 and np.argmax(np.abs(h)) == 0  # no delay: the labels keep their time
        q = len(h) // 4
        assert np.sum(h[1:q] ** 2) > 10 * np.sum(h[-q:] ** 2)  # an exponential tail
        assert np.count_nonzero(np.abs(h[1:q]) > 0.05) > 5  # discrete early reflections
    # and no room at the ends of the ranges breaks that (a short RT60 in a big room once did)
    for cfg in (A.Room(absorption=(0.9, 1.0), size_m=((20, 50), (20, 50), (3, 10))),
                A.Room(absorption=(0.01, 0.05), size_m=((1.5, 2), (1.5, 2), (1.5, 2)),
                       distance_m=(0.05, 0.3))):
        for seed in range(30):
            h = A.shoebox_rir(_rng(seed), cfg)
            assert h[0] == 1.0 and np.argmax(np.abs(h)) == 0 and np.all(np.isfinite(h))


def test_noise_colours_have_their_spectral_slopes():
    n = 1 << 16
    f = np.fft.rfftfreq(n, 1 / SAMPLE_RATE)
    low, high = (f > 100) & (f < 200), (f > 3200) & (f < 6400)
    for exponent, slope_db in ((0.0, 0.0), (1.0, -3.0), (2.0, -6.0)):
        p = np.abs(np.fft.rfft(A.coloured_noise(n, exponent, _rng(4)))) ** 2
        octaves = np.log2(4800 / 150)
        measured = 10 * np.log10(p[high].mean() / p[low].mean()) / octaves
        assert measured == pytest.approx(slope_db, abs=1.0)  # dB per octave


def test_noise_is_added_at_the_requested_snr(speech):
    x, _ = speech
    for colour in A.NOISE_COLOURS:
        y = A.add_noise(x, colour, 10.0, _rng(5))
        snr = 10 * np.log10(np.mean(x.astype(np.float64) ** 2) / np.mean((y - x) ** 2.0))
        assert snr == pytest.approx(10.0, abs=0.3)


def test_telephone_band_removes_low_and_high_frequencies():
    n = SAMPLE_RATE
    t = np.arange(n) / SAMPLE_RATE
    tones = {f: np.sin(2 * np.pi * f * t).astype(np.float32) for f in (100, 1000, 6000)}
    kept = {f: np.std(A.telephone(x)[1000:-1000]) / np.std(x) for f, x in tones.items()}
    assert kept[1000] > 0.9 and kept[100] < 0.1 and kept[6000] < 0.01


def test_configs_reject_ranges_outside_their_limits():
    with pytest.raises(ValueError):
        A.VocalTract(factor=(1.2, 0.9))
    with pytest.raises(ValueError):
        A.Noise(colours=("purple",))
    with pytest.raises(ValueError):
        A.Level(p=1.5)
    with pytest.raises(ValueError):
        A.Channel(codecs=("opus",))


@pytest.fixture(scope="module")
def voiced():
    s = synthesize("we are going to the beach tomorrow", Prosody("en-us+f2"))
    return features.resample(s.pcm, s.sample_rate).astype(np.float32)


def test_pitch_shift_moves_the_pitch_by_the_requested_interval(voiced):
    import librosa

    def f0(x):
        f, _, _ = librosa.pyin(x, fmin=60, fmax=500, sr=SAMPLE_RATE, frame_length=1024)
        return np.nanmedian(f)

    base = f0(voiced)
    for st in (-3.0, 3.0):
        assert f0(A.shift_pitch(voiced, st)) == pytest.approx(base * 2 ** (st / 12), rel=0.02)


def test_vocal_tract_warp_moves_the_spectral_envelope_not_the_pitch(voiced):
    import librosa

    f = librosa.fft_frequencies(sr=SAMPLE_RATE, n_fft=1024)
    band = (f > 200) & (f < 5000)

    def spectrum(x):  # long-term average log spectrum of the speech frames
        p = np.abs(librosa.stft(x, n_fft=1024)) ** 2
        e = p.sum(0)
        return np.log(p[:, e > 0.01 * e.max()].mean(1) + 1e-10)

    def warp_factor(x, y):  # the frequency scaling that best maps x's spectrum onto y's
        sx, sy = spectrum(x), spectrum(y)
        return max(np.arange(0.7, 1.4, 0.01), key=lambda a: np.corrcoef(
            np.interp(f[band] / a, f, sx), sy[band])[0, 1])

    def f0(x):
        return np.nanmedian(librosa.pyin(x, fmin=60, fmax=500, sr=SAMPLE_RATE,
                                         frame_length=1024)[0])

    for factor in (0.85, 1.2):
        y = A.warp_vocal_tract(voiced, factor)
        assert warp_factor(voiced, y) == pytest.approx(factor, abs=0.05)  # measured 0.88, 1.20
        assert f0(y) == pytest.approx(f0(voiced), rel=0.02)
