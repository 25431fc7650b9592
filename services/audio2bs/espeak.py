"""libespeak-ng through ctypes (the `espeakng-loader` wheel ships the library and its data).

`synthesize(text, prosody)` returns the speech as float32 PCM at the synthesizer's rate (22050 Hz)
and the timed phoneme events the synthesizer emits while speaking (name, start in seconds), which are
exact by construction: they come from the same synthesis that produced the samples.

`synthesize(text, prosody, words)` speaks each word with its own `WordTiming` (rate relative to the
prosody's, emphasis, pauses before and after) through espeak-ng's SSML input; the phoneme events
come through unchanged, so the ground truth stays exact.

libespeak-ng keeps global state, so one process talks to it under one lock; corpus generation uses
several processes for parallelism.
"""
from __future__ import annotations

import ctypes
import threading
from dataclasses import dataclass

import numpy as np

# Constants from espeak-ng's speak_lib.h.
_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INITIALIZE_PHONEME_EVENTS = 0x0001
_INITIALIZE_DONT_EXIT = 0x8000
_CHARS_UTF8 = 1
_SSML = 0x10
_ENDPAUSE = 0x1000
_EVENT_LIST_TERMINATED, _EVENT_WORD, _EVENT_END, _EVENT_PHONEME = 0, 1, 5, 7
_RATE, _VOLUME, _PITCH, _RANGE, _WORDGAP = 1, 2, 3, 4, 7
_POS_CHARACTER = 1


class SpeechSynthesisError(RuntimeError):
    pass


class _EventId(ctypes.Union):
    _fields_ = [("number", ctypes.c_int), ("name", ctypes.c_char_p),
                ("string", ctypes.c_char * 8)]


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint),
                ("text_position", ctypes.c_int), ("length", ctypes.c_int),
                ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", _EventId)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int,
                             ctypes.POINTER(_Event))


@dataclass(frozen=True)
class Prosody:
    """espeak-ng parameters for one rendering (units as espeak-ng's)."""
    voice: str = "en-us"  # voice and variant, e.g. "en-us+f3"
    rate: int = 175  # words per minute (80..450)
    pitch: int = 50  # base pitch (0..100)
    pitch_range: int = 50  # pitch range (0..100); 0 is monotone
    volume: int = 100  # amplitude (0..200)
    word_gap: int = 0  # extra pause between words, in units of 10 ms

    def __post_init__(self):
        for name, lo, hi in (("rate", 80, 450), ("pitch", 0, 100), ("pitch_range", 0, 100),
                             ("volume", 0, 200), ("word_gap", 0, 100)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"prosody {name}={v} outside espeak-ng's range [{lo}, {hi}]")


@dataclass(frozen=True)
class WordTiming:
    """How one word of an utterance is spoken, on top of the utterance's `Prosody`."""
    rate: float = 1.0  # speaking rate relative to the prosody's (SSML <prosody rate="N%">)
    emphasis: bool = False  # SSML <emphasis>: stressed, a little louder and longer
    pause_before_ms: int = 0  # SSML <break time="Nms"/> before the word
    pause_after_ms: int = 0

    def __post_init__(self):
        if not 0.3 <= self.rate <= 3.0:
            raise ValueError(f"word rate {self.rate} outside [0.3, 3.0] of the utterance's")
        for name in ("pause_before_ms", "pause_after_ms"):
            if not 0 <= getattr(self, name) <= 3000:
                raise ValueError(f"{name}={getattr(self, name)} outside [0, 3000] ms")


def ssml(words: list[str], timings: list[WordTiming]) -> str:
    """The SSML document that speaks `words` with their timings."""
    from xml.sax.saxutils import escape

    if len(words) != len(timings):
        raise ValueError(f"{len(words)} words but {len(timings)} word timings")
    parts = []
    for w, t in zip(words, timings):
        if t.pause_before_ms:
            parts.append(f'<break time="{t.pause_before_ms}ms"/>')
        inner = f"<emphasis>{escape(w)}</emphasis>" if t.emphasis else escape(w)
        parts.append(f'<prosody rate="{round(100 * t.rate)}%">{inner}</prosody>')
        if t.pause_after_ms:
            parts.append(f'<break time="{t.pause_after_ms}ms"/>')
    return "<speak>" + " ".join(parts) + "</speak>"


@dataclass(frozen=True)
class Phoneme:
    name: str  # espeak-ng phoneme mnemonic ("h", "@", "aI", ...)
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Speech:
    pcm: np.ndarray  # (N,) float32 in [-1, 1]
    sample_rate: int
    phonemes: tuple[Phoneme, ...]
    word_starts_s: tuple[float, ...]

    @property
    def duration_s(self) -> float:
        return len(self.pcm) / self.sample_rate


class _Engine:
    def __init__(self):
        import espeakng_loader

        try:
            self.lib = ctypes.CDLL(espeakng_loader.get_library_path())
        except OSError as e:
            raise SpeechSynthesisError(
                f"cannot load libespeak-ng ({e}); reinstall it: pip install espeakng-loader") from e
        data = espeakng_loader.get_data_path().encode()
        lib = self.lib
        lib.espeak_Initialize.restype = ctypes.c_int
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_Synth.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int,
                                     ctypes.c_uint, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
        lib.espeak_SetSynthCallback.argtypes = [_CALLBACK]
        self.rate = lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, data,
                                          _INITIALIZE_PHONEME_EVENTS | _INITIALIZE_DONT_EXIT)
        if self.rate <= 0:
            raise SpeechSynthesisError(f"espeak_Initialize failed ({self.rate}); is the data at "
                                       f"{data.decode()} complete?")
        self._chunks: list[np.ndarray] = []
        self._events: list[tuple[int, str, int]] = []
        self._cb = _CALLBACK(self._on_audio)  # keep a reference: ctypes must not free it
        lib.espeak_SetSynthCallback(self._cb)
        self.lock = threading.Lock()

    def _on_audio(self, wav, n, events) -> int:
        if n > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        i = 0
        while events[i].type != _EVENT_LIST_TERMINATED:
            ev = events[i]
            if ev.type == _EVENT_PHONEME:
                self._events.append((_EVENT_PHONEME, ev.id.string.decode("ascii", "replace"),
                                     ev.audio_position))
            elif ev.type == _EVENT_WORD:
                self._events.append((_EVENT_WORD, "", ev.audio_position))
            i += 1
        return 0

    def synthesize(self, text: str, p: Prosody, markup: bool = False) -> Speech:
        with self.lock:
            lib = self.lib
            if lib.espeak_SetVoiceByName(p.voice.encode()) != 0:
                raise SpeechSynthesisError(f"espeak-ng has no voice {p.voice!r}; try 'en-us', "
                                           f"'en-us+f3' or 'en+m2'")
            for param, value in ((_RATE, p.rate), (_VOLUME, p.volume), (_PITCH, p.pitch),
                                 (_RANGE, p.pitch_range), (_WORDGAP, p.word_gap)):
                lib.espeak_SetParameter(param, int(value), 0)
            self._chunks, self._events = [], []
            buf = text.encode("utf-8") + b"\0"
            flags = _CHARS_UTF8 | _ENDPAUSE | (_SSML if markup else 0)
            err = lib.espeak_Synth(buf, len(buf), 0, _POS_CHARACTER, 0, flags, None, None)
            if err != 0:
                raise SpeechSynthesisError(f"espeak_Synth failed with code {err}")
            chunks, events = self._chunks, self._events
        pcm = (np.concatenate(chunks) if chunks else np.zeros(0, np.int16)).astype(np.float32)
        pcm /= 32768.0
        dur = len(pcm) / self.rate
        ph = [(name, pos / 1000.0) for kind, name, pos in events if kind == _EVENT_PHONEME]
        phonemes = tuple(Phoneme(name, start, min(ph[i + 1][1] if i + 1 < len(ph) else dur, dur))
                         for i, (name, start) in enumerate(ph))
        words = tuple(pos / 1000.0 for kind, _, pos in events if kind == _EVENT_WORD)
        return Speech(pcm, self.rate, phonemes, words)


_engine: _Engine | None = None
_engine_lock = threading.Lock()


def engine() -> _Engine:
    global _engine
    with _engine_lock:
        if _engine is None:
            _engine = _Engine()
        return _engine


def synthesize(text: str, prosody: Prosody = Prosody(),
               words: list[WordTiming] | None = None) -> Speech:
    """Speak `text` with `prosody`; audio at espeak-ng's native rate and timed phonemes.

    With `words` (one per whitespace-separated word of `text`) each word gets its own rate,
    emphasis and pauses."""
    if not text.strip():
        raise ValueError("nothing to say: the text is empty")
    if words is None:
        return engine().synthesize(text, prosody)
    return engine().synthesize(ssml(text.split(), list(words)), prosody, markup=True)
