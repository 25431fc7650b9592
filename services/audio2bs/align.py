"""Forced alignment of a recording to its transcript: 16 kHz speech + text -> timed phonemes.

The phonemes come out as `espeak.Phoneme`s named with the espeak-ng mnemonics that
`groundtruth.phoneme_visemes` understands, so `groundtruth.ground_truth` builds the same kind of
target from a real voice as from the synthesizer. The aligner is pocketsphinx 5 (its wheel ships
the en-us acoustic model, the CMU dictionary and a phone language model, so nothing is fetched):
a first pass finds the words (with optional silences between them), a second pass the phones
inside them. Every gap between the spoken phones, and before and after them, becomes a pause
phoneme "_", as espeak-ng emits "_:" for its pauses: `ground_truth`'s silence viseme then closes
the mouth there, where a bare gap would leave it to the neighbouring phones' dominance tails.

A transcript with a word the dictionary lacks cannot be force-aligned; the aligner then falls back
to phone recognition (no transcript: what the phone language model hears), warns, and marks the
result `method="phones"`, so a caller can keep or drop it.
"""
from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass, field

import numpy as np

from services.audio2bs.espeak import Phoneme
from shared.speech import SAMPLE_RATE

log = logging.getLogger("morpheus.audio2bs.align")

# pocketsphinx's frame rate (its default -frate): alignment times come in these frames.
_FRAMES_PER_S = 100.0
# Frame k is the 25.6 ms window starting at 10 k ms (centre 10 k + 12.8 ms); a phone whose first
# frame is k begins between the centres of frames k - 1 and k, at 10 k + 7.8 ms. Without it the
# onsets came out 11 ms early (median, against espeak-ng's exact timings).
_ONSET_OFFSET_S = 0.0078

# ARPAbet (the CMU dictionary's phones) -> espeak-ng mnemonics. The dictionary has no stress
# marks, so vowels come out unstressed; AH is mapped to the schwa because it is the commoner
# reading in running speech (the stressed /V/ of "but" opens the jaw more: the target
# under-opens those).
ARPABET_TO_ESPEAK: dict[str, str] = {
    "AA": "A:", "AE": "a", "AH": "@", "AO": "O:", "AW": "aU", "AY": "aI", "EH": "E", "ER": "3:",
    "EY": "eI", "IH": "I", "IY": "i:", "OW": "oU", "OY": "OI", "UH": "U", "UW": "u:",
    "B": "b", "CH": "tS", "D": "d", "DH": "D", "F": "f", "G": "g", "HH": "h", "JH": "dZ",
    "K": "k", "L": "l", "M": "m", "N": "n", "NG": "N", "P": "p", "R": "r", "S": "s", "SH": "S",
    "T": "t", "TH": "T", "V": "v", "W": "w", "Y": "j", "Z": "z", "ZH": "Z",
}

_DIGITS = ("zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
_SYMBOLS = {"*": "star", "#": "pound", "&": "and", "%": "percent", "@": "at", "+": "plus"}


class AlignmentError(RuntimeError):
    """A recording that cannot be aligned, with what to do about it."""


@dataclass(frozen=True)
class AlignConfig:
    # Language weight of the phone-recognition fallback: at pocketsphinx's default (6.5 for
    # word LMs) the phone LM swallows most of an utterance as silence; 2 recovered all but a
    # few phones of a synthetic test sentence.
    phone_lw: float = 2.0
    # Beams of the alignment search. At pocketsphinx's defaults (1e-48 / 7e-29 / 1e-48) the one
    # path through "we lost the game by one point" (espeak-ng en-us) was pruned and alignment
    # failed; the search has a single word sequence, so wide beams cost little.
    beam: float = 1e-80
    wbeam: float = 1e-60
    pbeam: float = 1e-80
    # Words that are gaps (silence, noise), not speech.
    silence_words: tuple[str, ...] = ("<sil>", "<s>", "</s>", "[noise]", "sil")

    def __post_init__(self):
        if not 0.1 <= self.phone_lw <= 20:
            raise ValueError(f"phone_lw={self.phone_lw} outside [0.1, 20]; 2 works")


@dataclass(frozen=True)
class Alignment:
    phonemes: tuple[Phoneme, ...]  # spoken phones and "_" pauses, covering the whole clip
    words: tuple[tuple[str, float, float], ...]  # (word, start s, end s), silences left out
    method: str  # "forced" (to the transcript) or "phones" (phone recognition fallback)
    unknown_words: tuple[str, ...] = field(default=())


def normalise_text(text: str) -> list[str]:
    """A transcript as dictionary words: lower case, digits spelled, bracketed notes and
    punctuation dropped ("Press 1 or #." -> ["press", "one", "or", "pound"])."""
    text = re.sub(r"\[[^\]]*\]|\([^)]*\)|<[^>]*>", " ", text)  # notes about sounds, not speech
    words = []
    for raw in text.lower().split():
        tok = raw.strip(".,;:!?\"()")
        if not tok:
            continue
        if tok in _SYMBOLS:
            words.append(_SYMBOLS[tok])
        elif tok.isdigit() and len(tok) == 1:
            words.append(_DIGITS[int(tok)])
        else:
            words.append(tok.strip("'-"))
    return [w for w in words if w]


def _to_int16_bytes(pcm16k: np.ndarray) -> bytes:
    return (np.clip(np.asarray(pcm16k, np.float32), -1, 1) * 32767).astype(np.int16).tobytes()


class Aligner:
    """One pocketsphinx decoder pair (words + phones), reused across recordings (building one
    loads the acoustic model: ~0.3 s). Thread-safe: one alignment at a time."""

    def __init__(self, config: AlignConfig = AlignConfig()):
        try:
            from pocketsphinx import Decoder, get_model_path
        except ImportError as e:
            raise AlignmentError("pocketsphinx is missing; install the audio2bs extras: "
                                 "pip install -e '.[audio2bs]'") from e
        self.config = config
        # bestpath off: the alignment search must keep the path it found, not a lattice rescoring
        self._words = Decoder(samprate=SAMPLE_RATE, bestpath=False, loglevel="FATAL",
                              beam=config.beam, wbeam=config.wbeam, pbeam=config.pbeam)
        self._phones = Decoder(samprate=SAMPLE_RATE, bestpath=False, loglevel="FATAL", lm=None,
                               allphone=get_model_path("en-us/en-us-phone.lm.bin"),
                               lw=config.phone_lw)
        self._lock = threading.Lock()
        self._duration = 0.0  # of the clip being aligned (under the lock)

    def unknown(self, words: list[str]) -> list[str]:
        """The words the pronunciation dictionary does not have."""
        return [w for w in words if self._words.lookup_word(w) is None]

    def _split_compounds(self, words: list[str]) -> list[str]:
        """A hyphenated word the dictionary lacks as its parts, when it has them all
        ("re-enter", "call-forward": the prompts' transcripts have many)."""
        out = []
        for w in words:
            parts = [x for x in w.split("-") if x]
            if "-" in w and self.unknown([w]) and len(parts) > 1 and not self.unknown(parts):
                out += parts
            else:
                out.append(w)
        return out

    def align(self, pcm16k: np.ndarray, text: str) -> Alignment:
        """Time the phones of `text` in `pcm16k` (float mono at 16 kHz)."""
        if len(pcm16k) < SAMPLE_RATE // 10:
            raise AlignmentError(f"{len(pcm16k)} samples is under 0.1 s: nothing to align")
        words = self._split_compounds(normalise_text(text))
        missing = self.unknown(words)
        buf = _to_int16_bytes(pcm16k)
        with self._lock:
            self._duration = len(pcm16k) / SAMPLE_RATE
            if words and not missing:
                out = self._forced(buf, words)
                if out is not None:
                    return out
                log.warning("forced alignment of %r found no path; using phone recognition", text)
            elif missing:
                log.warning("not in the dictionary: %s; using phone recognition for %r",
                            ", ".join(missing), text)
            return self._recognise(buf, tuple(missing))

    def _forced(self, buf: bytes, words: list[str]) -> Alignment | None:
        d = self._words
        d.set_align_text(" ".join(words))
        d.start_utt()
        d.process_raw(buf, full_utt=True)
        d.end_utt()
        if d.hyp() is None:  # the audio could not be fitted to the words
            return None
        d.set_alignment()  # second pass: phone and state durations inside the words found
        d.start_utt()
        d.process_raw(buf, full_utt=True)
        d.end_utt()
        phones, spans = [], []
        for w in d.get_alignment():
            name = re.sub(r"\(\d+\)$", "", w.name)  # "to(3)": the third pronunciation
            if name.lower() in self.config.silence_words:
                continue
            spans.append((name, w.start / _FRAMES_PER_S + _ONSET_OFFSET_S,
                          (w.start + w.duration) / _FRAMES_PER_S + _ONSET_OFFSET_S))
            for p in w:
                phones.append(self._phoneme(p.name, p.start, p.duration))
        return Alignment(_with_pauses(phones, self._duration), tuple(spans), "forced")

    def _recognise(self, buf: bytes, missing: tuple[str, ...]) -> Alignment:
        d = self._phones
        d.start_utt()
        d.process_raw(buf, full_utt=True)
        d.end_utt()
        phones = [self._phoneme(s.word, s.start_frame, s.end_frame - s.start_frame + 1)
                  for s in d.seg()]
        return Alignment(_with_pauses(phones, self._duration), (), "phones", missing)

    @staticmethod
    def _phoneme(arpabet: str, start: int, duration: int) -> Phoneme | None:
        name = ARPABET_TO_ESPEAK.get(arpabet.upper())
        if name is None:  # SIL, +NSN+, +SPN+ ...: silence or noise, left as a gap
            return None
        return Phoneme(name, start / _FRAMES_PER_S + _ONSET_OFFSET_S,
                       (start + duration) / _FRAMES_PER_S + _ONSET_OFFSET_S)


PAUSE = "_"
_MIN_PAUSE_S = 0.005  # shorter gaps are rounding between adjacent phones, not pauses


def _with_pauses(phones: list[Phoneme | None], duration_s: float) -> tuple[Phoneme, ...]:
    """The spoken phones in order, with a PAUSE phoneme over every gap from 0 to duration_s."""
    out: list[Phoneme] = []
    t = 0.0
    for p in sorted((p for p in phones if p is not None), key=lambda p: p.start_s):
        if p.start_s - t > _MIN_PAUSE_S:
            out.append(Phoneme(PAUSE, t, p.start_s))
        out.append(p)
        t = max(t, p.end_s)
    if duration_s - t > _MIN_PAUSE_S:
        out.append(Phoneme(PAUSE, t, duration_s))
    return tuple(out)


def spoken_mask(phonemes: tuple[Phoneme, ...], n_frames: int, fps: float) -> np.ndarray:
    """(n_frames,) bool: frames whose time k/fps falls inside a spoken (non-pause) phoneme."""
    from services.audio2bs.groundtruth import phoneme_visemes

    t = np.arange(n_frames) / fps
    mask = np.zeros(n_frames, bool)
    for p in phonemes:
        if phoneme_visemes(p.name) != ("sil",):
            mask |= (t >= p.start_s) & (t < p.end_s)
    return mask


def onset_errors(reference: tuple[Phoneme, ...], aligned: tuple[Phoneme, ...]) -> np.ndarray:
    """|aligned - reference| onset times (s) of the phones the two sequences share.

    The sequences are matched by viseme class (difflib's longest matching blocks), because an
    espeak-ng diphthong may be two CMU phones, or the aligner may pick another pronunciation:
    only phones that both name the same mouth shape, in the same order, are compared. Onsets,
    not ends: espeak-ng ends some phones at a zero-width marker (";") that is not a boundary in
    the audio."""
    from difflib import SequenceMatcher

    from services.audio2bs.groundtruth import phoneme_visemes

    ref = [p for p in reference if phoneme_visemes(p.name) != ("sil",)]
    ali = [p for p in aligned if phoneme_visemes(p.name) != ("sil",)]
    a = [phoneme_visemes(p.name)[0] for p in ref]
    b = [phoneme_visemes(p.name)[0] for p in ali]
    errs = []
    for block in SequenceMatcher(None, a, b, autojunk=False).get_matching_blocks():
        for k in range(block.size):
            errs.append(abs(ali[block.b + k].start_s - ref[block.a + k].start_s))
    return np.array(errs)
