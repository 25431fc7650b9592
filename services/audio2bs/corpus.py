"""The training corpus, synthesized here: sentences x emotions x voices, with exact ground truth.

Each utterance is rendered by espeak-ng with the emotion's prosody (pitch level and range, rate,
loudness, pauses between words) blended with neutral by the utterance's intensity and shifted by a
per-speaker style, and with the emotion's timing word by word (`word_timings`: which words it
lengthens or shortens, which it stresses, where it pauses; random per utterance), so that two
emotional renderings of a sentence differ in timing as people's do, not by a uniform stretch. Its
phoneme events give the ground-truth blendshapes (`groundtruth`). Audio is resampled to 16 kHz;
training utterances are domain-randomised (`augment`: vocal tract, pitch, room, noise,
microphone, level, channel), the test split stays clean. All renderings of one sentence by one
voice form a group: the same content in different emotions, the pseudo-pairs of training.
Held-out voices and held-out sentences make the test split.

Splits are stored as one .npz each (variable-length sequences concatenated with offsets), built by
`build_corpus` in parallel processes (fresh interpreters: `spawn`).
"""
from __future__ import annotations

import json
import logging
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from services.audio2bs import features, jit_cache
from services.audio2bs.augment import AugmentConfig, augment
from services.audio2bs.corpus_real import REAL_VOICE, real_training_part
from services.audio2bs.espeak import Phoneme, Prosody, WordTiming, synthesize
from services.audio2bs.groundtruth import (
    FaceStyle,
    definition_hash,
    ground_truth,
    template_table,
)
from services.audio2bs.prosody import prosody_features
from shared.emotions import EMOTION_INDEX, EMOTIONS
from shared.speech import FPS, SAMPLE_RATE

log = logging.getLogger("morpheus.audio2bs.corpus")

# Prosody of each emotion at intensity 1: (rate wpm, pitch, pitch range, volume, word gap x10 ms).
EMOTION_PROSODY: dict[str, tuple[float, float, float, float, float]] = {
    "neutral": (170, 50, 45, 100, 0),
    "happy": (190, 68, 85, 120, 0),
    "angry": (180, 40, 70, 165, 2),
    "sad": (125, 32, 10, 70, 4),
    "fear": (220, 75, 25, 90, 3),
    "disgust": (135, 38, 55, 105, 6),
    "surprise": (165, 88, 100, 130, 1),
}
assert set(EMOTION_PROSODY) == set(EMOTIONS)

TRAIN_VOICES = ("en-us+m1", "en-us+f2", "en+m3", "en+f1", "en-gb-x-rp+m4", "en-us-nyc+f4",
                "en-029+m6", "en-gb-scotland+f5")
TEST_VOICES = ("en-us+m7", "en-gb-x-rp+f3")

_SUBJECTS = ("the old man", "my sister", "a small dog", "the teacher", "our neighbour",
             "the pilot", "a young girl", "the doctor", "my brother", "the farmer", "nobody",
             "the children", "a strange bird", "the captain", "your friend", "the baker",
             "everyone", "the mayor", "a tired student", "the robot")
_VERBS = ("found", "painted", "carried", "watched", "opened", "forgot", "cleaned", "bought",
          "dropped", "fixed", "threw", "pushed", "touched", "brought", "hid", "measured",
          "chose", "borrowed", "followed", "wanted")
_OBJECTS = ("a red balloon", "the heavy box", "my blue jacket", "the broken window",
            "a bag of apples", "the map of the city", "a golden ring", "the wooden boat",
            "three bottles of milk", "the big yellow bus", "a photo of the beach",
            "the kitchen door", "a cup of hot coffee", "the piano", "some fresh bread",
            "the lost keys", "a pair of shoes", "the mountain bike", "a jar of honey",
            "the evening paper")
_TAILS = ("", "", "yesterday", "this morning", "at the station", "in the garden",
          "before lunch", "after the storm", "for the party", "near the bridge", "again",
          "very quickly", "without a word", "on Friday", "by the river")
_FIXED = ("look at the sky", "I cannot believe what you just told me",
          "we are going to the beach tomorrow", "please close the door behind you",
          "where did you put my glasses", "that was the best meal of my life",
          "the train leaves at seven", "nobody answered the phone",
          "you should have seen his face", "it is raining again",
          "what a wonderful surprise", "leave me alone", "the lights went out",
          "I think something moved over there", "thank you for waiting",
          "how could you do this to me", "the music is far too loud",
          "she smiled and waved goodbye", "we lost the game by one point",
          "there is a spider on the wall")


def sentences(n: int, seed: int, exclude: set[str] = frozenset()) -> list[str]:
    """n distinct sentences from a small grammar (plus fixed ones), none in `exclude`."""
    rng = np.random.default_rng(seed)
    pool = [s for s in _FIXED if s not in exclude]
    rng.shuffle(pool)
    out: list[str] = []
    for s in pool[: n // 5]:
        out.append(s)
    seen = set(out) | set(exclude)
    while len(out) < n:
        parts = [_SUBJECTS[rng.integers(len(_SUBJECTS))], _VERBS[rng.integers(len(_VERBS))],
                 _OBJECTS[rng.integers(len(_OBJECTS))], _TAILS[rng.integers(len(_TAILS))]]
        s = " ".join(p for p in parts if p)
        if s not in seen:
            seen.add(s)
            out.append(s)
    return out


@dataclass(frozen=True)
class CorpusConfig:
    # 80 sentences x 8 voices x 7 emotions = 4480 utterances (~4 h of speech with the emotional
    # timing): enough for the small model to generalise to unseen voices; built in 2:07 on the
    # 2 cores with augmentation (measured while a training ran beside it).
    train_sentences: int = 80
    test_sentences: int = 12  # held-out sentences, spoken by the held-out voices
    train_voices: tuple[str, ...] = TRAIN_VOICES
    test_voices: tuple[str, ...] = TEST_VOICES
    emotions: tuple[str, ...] = EMOTIONS
    intensity_range: tuple[float, float] = (0.35, 1.0)  # per utterance, uniform
    augment: float = 0.7  # probability that a training utterance is domain-randomised at all
    augmentation: AugmentConfig = field(default_factory=AugmentConfig)  # what that does
    emotional_timing: bool = True  # word-by-word timing per emotion (False: the first corpus's)
    # The emotions' expression templates in the ground truth (groundtruth.TEMPLATE_TABLES):
    # "shipped" (what the shipped models learned) or "facs" (the FACS prototypes, an experiment:
    # docs/expressions.md). Recorded in corpus.json, so a corpus is rebuilt with its own table.
    templates: str = "shipped"
    # Silence before and after each TRAINING rendering, drawn per clip, uniform in ms (the same
    # range for every emotion, so the edges carry no emotion cue). espeak-ng starts speaking
    # ~60 ms into a clip and stops at its end, where people start and stop when they do: with
    # the edges, two renderings of a pair start at different times, which DTW aligns and a
    # uniform stretch cannot (held-out LVE, 2000 steps, seed 0, no-DTW over DTW: 3.7 % without
    # the edges, 14.5 % with them). The held-out split keeps its clips as they were, so its
    # figures stay comparable with earlier models'. They did not lower the model's jawOpen in
    # real silences (0.080, as before), nor on these edges themselves (models/audio2bs/README.md).
    edge_silence_ms: tuple[int, int] = (100, 800)
    # the real recordings' TRAIN split (corpus_real.py; fetched once with
    # `python -m services.audio2bs.realspeech`); the corpus is built without them, with a
    # warning, where they are not fetched
    real_speech: bool = True
    real_speech_cache: str = ""  # where they were fetched ("": realspeech.DEFAULT_CACHE)
    seed: int = 0
    workers: int = 2  # processes (the machine has 2 cores); 0: in this process (debugging)
    # Utterances per worker process. libespeak-ng's output depends on what the process
    # synthesized before (the waveform shifts by a few samples, phoneme times by up to 1 ms; not
    # reset by espeak_Terminate/Initialize), so each chunk gets a fresh process: a build is then
    # bit-identical to any other with the same config, whatever `workers` is, except for voice
    # variants that vary between processes: the held-out `en-gb-x-rp+f3` (found 23 Dec: two
    # builds agreed on none of its 84 clips; one sentence in fresh processes gave 2-3 different
    # waveforms of one length; not libc's rand(), whose seeding changed nothing, nor address
    # randomisation, with which off it still varied).
    chunk: int = 64

    def __post_init__(self):
        if self.train_sentences < 1 or self.test_sentences < 1:
            raise ValueError("corpus needs at least one train and one test sentence")
        if set(self.train_voices) & set(self.test_voices):
            raise ValueError("test voices must be held out: remove them from train_voices")
        bad = [e for e in self.emotions if e not in EMOTION_INDEX]
        if bad:
            raise ValueError(f"unknown emotions {bad}; choose from {EMOTIONS}")
        template_table(self.templates)  # an unknown table name fails here, saying the known
        lo, hi = self.intensity_range
        if not 0 <= lo <= hi <= 1:
            raise ValueError(f"intensity_range {self.intensity_range} must satisfy 0<=lo<=hi<=1")
        if not 0 <= self.augment <= 1:
            raise ValueError(f"augment {self.augment} is a probability: in [0, 1]")
        lo_ms, hi_ms = self.edge_silence_ms
        if not 0 <= lo_ms <= hi_ms <= 5000:
            raise ValueError(f"edge_silence_ms {self.edge_silence_ms} must satisfy "
                             f"0 <= low <= high <= 5000")
        if self.workers < 0 or self.chunk < 1:
            raise ValueError(f"workers {self.workers} must be >= 0 and chunk {self.chunk} >= 1")


@dataclass(frozen=True)
class Item:
    """One utterance to render."""
    text: str
    sentence: int
    voice: str
    voice_index: int
    emotion: str
    intensity: float
    group: int  # sentence x voice: same content, different emotions
    seed: int
    augment: bool
    timing: bool = True  # word-by-word emotional timing (False: one rate for the utterance)
    templates: str = "shipped"  # the ground truth's expression table (CorpusConfig.templates)
    edge_silence_ms: tuple[int, int] = (0, 0)  # silence drawn for each end (CorpusConfig)


def speaker_prosody(voice_index: int) -> tuple[float, float, float]:
    """A voice's own style: (pitch offset, range offset, rate factor)."""
    r = np.random.default_rng(500 + voice_index)
    return float(r.uniform(-8, 8)), float(r.uniform(-10, 10)), float(r.uniform(0.92, 1.08))


def prosody_for(voice: str, voice_index: int, emotion: str, intensity: float,
                rng: np.random.Generator | None = None) -> Prosody:
    """The emotion's prosody blended with neutral by intensity, plus the speaker's style."""
    neu, emo = np.array(EMOTION_PROSODY["neutral"]), np.array(EMOTION_PROSODY[emotion])
    rate, pitch, prange, vol, gap = neu + intensity * (emo - neu)
    dp, dr, fr = speaker_prosody(voice_index)
    jit = rng.normal(0, 1, 3) if rng is not None else np.zeros(3)
    return Prosody(voice=voice, rate=int(np.clip(rate * fr * (1 + 0.03 * jit[0]), 80, 450)),
                   pitch=int(np.clip(pitch + dp + 2 * jit[1], 0, 100)),
                   pitch_range=int(np.clip(prange + dr + 3 * jit[2], 0, 100)),
                   volume=int(np.clip(vol, 0, 200)), word_gap=int(round(gap)))


# -- emotional timing, word by word ---------------------------------------------------------------
# Emotions change durations unevenly (sad speech lengthens content words and phrase ends and
# pauses more; angry speech stresses content words and rushes function words; fear is fast and
# irregular with hesitations; disgust drags its stressed words; surprise lingers on the key word).
# A uniform rate alone leaves DTW nothing to align: the pseudo-pairs' gain over a linear stretch
# was 0.6 %.

FUNCTION_WORDS = frozenset(
    "a an the this that these those my your his her its our their some any no i you he she it "
    "we they me him us them and or but so if then than as of at in on by for to from with "
    "without into over under near before after behind about is are was were be been am do did "
    "does have has had can could will would should shall may might must not just very too "
    "again what where when how who which there here".split())
_PREPOSITIONS = frozenset("at in on by for to from with without into over under near before "
                          "after behind about".split())


@dataclass(frozen=True)
class EmotionTiming:
    """An emotion's word-level timing at intensity 1 (rates relative to the utterance's)."""
    content_rate: float = 1.0  # content (stressed) words
    function_rate: float = 1.0  # function words (articles, prepositions, pronouns, auxiliaries)
    final_rate: float = 0.9  # extra factor on the phrase-final word (phrase-final lengthening)
    key_rate: float = 1.0  # extra factor on the last content word before the final one
    emphasis_p: float = 0.0  # chance that a content word is emphasised
    boundary_pause_p: float = 0.1  # chance of a pause at a phrase boundary
    boundary_pause_ms: tuple[int, int] = (40, 120)
    key_pause_p: float = 0.0  # chance of a pause before the key (last content) word
    key_pause_ms: tuple[int, int] = (100, 250)
    hesitation_p: float = 0.0  # chance of a pause between any two words
    hesitation_ms: tuple[int, int] = (60, 200)
    stress_pause_p: float = 0.0  # chance of a pause after an emphasised word (staccato)
    stress_pause_ms: tuple[int, int] = (40, 120)
    jitter: float = 0.04  # sd of each word's log-rate: no two utterances are alike

    def __post_init__(self):
        for name in ("content_rate", "function_rate", "final_rate", "key_rate"):
            if not 0.4 <= getattr(self, name) <= 2.0:
                raise ValueError(f"{name}={getattr(self, name)} outside [0.4, 2.0]")
        for name in ("emphasis_p", "boundary_pause_p", "key_pause_p", "hesitation_p",
                     "stress_pause_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}={getattr(self, name)} is not a probability")
        for name in ("boundary_pause_ms", "key_pause_ms", "hesitation_ms", "stress_pause_ms"):
            lo, hi = getattr(self, name)
            if not 0 <= lo <= hi <= 1500:
                raise ValueError(f"{name}=({lo}, {hi}) must satisfy 0 <= low <= high <= 1500")
        if not 0.0 <= self.jitter <= 0.5:
            raise ValueError(f"jitter {self.jitter} outside [0, 0.5]")


EMOTION_TIMING: dict[str, EmotionTiming] = {
    "neutral": EmotionTiming(),
    "happy": EmotionTiming(content_rate=1.0, function_rate=1.12, final_rate=0.8,
                           emphasis_p=0.25, boundary_pause_p=0.1, jitter=0.08),
    "angry": EmotionTiming(content_rate=0.9, function_rate=1.45, final_rate=0.85,
                           emphasis_p=0.7, boundary_pause_p=0.3, boundary_pause_ms=(50, 150),
                           key_pause_p=0.25, key_pause_ms=(60, 150), stress_pause_p=0.3,
                           stress_pause_ms=(40, 120), jitter=0.08),
    "sad": EmotionTiming(content_rate=0.88, function_rate=1.15, final_rate=0.7, key_rate=0.9,
                         boundary_pause_p=0.5, boundary_pause_ms=(120, 350), hesitation_p=0.08,
                         hesitation_ms=(100, 250), jitter=0.08),
    "fear": EmotionTiming(content_rate=1.1, function_rate=1.3, final_rate=0.95,
                          emphasis_p=0.1, boundary_pause_p=0.25, boundary_pause_ms=(50, 150),
                          hesitation_p=0.3, hesitation_ms=(60, 250), jitter=0.25),
    "disgust": EmotionTiming(content_rate=0.8, function_rate=1.2, final_rate=0.75,
                             emphasis_p=0.6, boundary_pause_p=0.25, boundary_pause_ms=(80, 250),
                             key_pause_p=0.4, key_pause_ms=(120, 300), stress_pause_p=0.2,
                             stress_pause_ms=(60, 150), jitter=0.1),
    "surprise": EmotionTiming(content_rate=1.0, function_rate=1.25, final_rate=0.75,
                              key_rate=0.75, emphasis_p=0.6, key_pause_p=0.35,
                              key_pause_ms=(100, 250), boundary_pause_p=0.15, jitter=0.1),
}
assert set(EMOTION_TIMING) == set(EMOTIONS)


def is_content_word(word: str) -> bool:
    return word.lower().strip(".,!?;:'\"") not in FUNCTION_WORDS


def phrase_boundaries(words: list[str]) -> list[bool]:
    """Before word i is a phrase boundary: a preposition or a function word that follows a
    content word opens a new phrase ("the old man found | a red balloon | at the station")."""
    out = [False] * len(words)
    for i in range(1, len(words)):
        w = words[i].lower()
        if not is_content_word(words[i]) and (w in _PREPOSITIONS or is_content_word(words[i - 1])):
            out[i] = True
    return out


def word_timings(words: list[str], emotion: str, intensity: float,
                 rng: np.random.Generator) -> list[WordTiming]:
    """The emotion's word-by-word timing, blended with neutral's by intensity (in log-rate and
    in probability), randomised per utterance."""
    neu, emo = EMOTION_TIMING["neutral"], EMOTION_TIMING[emotion]

    def mix(name):  # rates blend geometrically, probabilities and ranges linearly
        a, b = getattr(neu, name), getattr(emo, name)
        if name.endswith("_rate"):
            return a ** (1 - intensity) * b ** intensity
        if isinstance(a, tuple):
            return tuple((1 - intensity) * x + intensity * y for x, y in zip(a, b))
        return (1 - intensity) * a + intensity * b

    def draw(name_p, name_ms):
        if rng.random() < mix(name_p):
            lo, hi = mix(name_ms)
            return int(rng.uniform(lo, hi))
        return 0

    content = [is_content_word(w) for w in words]
    key = max((i for i in range(len(words) - 1) if content[i]), default=-1)
    bound = phrase_boundaries(words)
    out = []
    for i in range(len(words)):
        rate = mix("content_rate") if content[i] else mix("function_rate")
        if i == len(words) - 1:
            rate *= mix("final_rate")
        if i == key:
            rate *= mix("key_rate")
        rate *= float(np.exp(rng.normal(0, mix("jitter"))))
        pause = draw("hesitation_p", "hesitation_ms") if i else 0
        if bound[i]:
            pause = max(pause, draw("boundary_pause_p", "boundary_pause_ms"))
        if i == key and i:
            pause = max(pause, draw("key_pause_p", "key_pause_ms"))
        emph = content[i] and rng.random() < mix("emphasis_p")
        after = draw("stress_pause_p", "stress_pause_ms") if emph and i < len(words) - 1 else 0
        out.append(WordTiming(rate=float(np.clip(rate, 0.3, 3.0)), emphasis=bool(emph),
                              pause_before_ms=pause, pause_after_ms=after))
    return out


def spoken(phonemes) -> list[Phoneme]:
    """The phonemes that are speech (no pauses), as the content two renderings share."""
    return [p for p in phonemes if not p.name.startswith("_")]


def phoneme_names(phonemes) -> list[str]:
    """Names without stress marks (emphasis moves stress, not the phoneme)."""
    return [p.name.lstrip("',%=") for p in spoken(phonemes)]


def shared_onsets(a, b) -> tuple[np.ndarray, np.ndarray]:
    """Onset times (s) of the spoken phonemes two renderings share, matched in order.

    Renderings of one sentence say the same phonemes except at some word junctions, where a
    pause or a word's own rate changes espeak-ng's linking ("pair of" with or without a linking
    /r/, "the" before a vowel); those few are left out."""
    from difflib import SequenceMatcher

    pa, pb = spoken(a), spoken(b)
    na, nb = phoneme_names(a), phoneme_names(b)
    ia, ib = [], []
    for block in SequenceMatcher(a=na, b=nb, autojunk=False).get_matching_blocks():
        ia += range(block.a, block.a + block.size)
        ib += range(block.b, block.b + block.size)
    return (np.array([pa[i].start_s for i in ia]), np.array([pb[i].start_s for i in ib]))


def uniform_stretch_residual_ms(a, b) -> float:
    """Mean |onset time in b - best linear map of the onset time in a| in ms, over the phonemes
    two renderings of the same sentence share: the timing a uniform stretch cannot explain."""
    ta, tb = shared_onsets(a, b)
    if len(ta) < 3:
        raise ValueError("the renderings share fewer than 3 phonemes: not the same sentence")
    k, c = np.polyfit(ta, tb, 1)
    return float(1000 * np.mean(np.abs(tb - (k * ta + c))))


def with_edge_silence(pcm: np.ndarray, phonemes, range_ms: tuple[int, int],
                      rng: np.random.Generator) -> tuple[np.ndarray, tuple[Phoneme, ...]]:
    """`pcm` (16 kHz) with digital silence of a drawn length before and after it, and the
    phonemes moved by the silence before (augmentation, applied after, puts its noise and
    reverberation over the silence as a room would)."""
    lead, trail = (int(round(rng.uniform(*range_ms) * SAMPLE_RATE / 1000)) for _ in range(2))
    shift = lead / SAMPLE_RATE
    moved = tuple(Phoneme(p.name, p.start_s + shift, p.end_s + shift) for p in phonemes)
    return np.concatenate([np.zeros(lead, np.float32), np.asarray(pcm, np.float32),
                           np.zeros(trail, np.float32)]), moved


def render(item: Item, keep_pcm: bool = False,
           augmentation: AugmentConfig | None = None) -> dict:
    """Synthesize one item -> features, ground truth and labels (`augmentation`: the
    domain randomisation for items marked `augment`, AugmentConfig() when None)."""
    rng = np.random.default_rng(item.seed)
    prosody = prosody_for(item.voice, item.voice_index, item.emotion, item.intensity, rng)
    words = None
    if item.timing:  # its own stream, so that the prosody and augmentation draws do not move
        words = word_timings(item.text.split(), item.emotion, item.intensity,
                             np.random.default_rng([item.seed, 1]))
    speech = synthesize(item.text, prosody, words)
    pcm = features.resample(speech.pcm, speech.sample_rate)
    phonemes = speech.phonemes
    if item.edge_silence_ms[1] > 0:  # its own stream too: the other draws stay as they were
        pcm, phonemes = with_edge_silence(pcm, phonemes, item.edge_silence_ms,
                                          np.random.default_rng([item.seed, 2]))
    if item.augment:
        pcm = augment(pcm, rng, augmentation or AugmentConfig())
    k = features.num_frames(len(pcm))
    bs = ground_truth(phonemes, k, item.emotion, item.intensity,
                      FaceStyle.from_seed(item.voice_index), templates=item.templates)
    out = {"mel": features.logmel(pcm).astype(np.float16), "bs": bs.astype(np.float16),
           "phonemes": [(p.name, p.start_s, p.end_s) for p in phonemes],
           "prosody": prosody_features(pcm)}  # what the emotion recogniser learns from
    if keep_pcm:
        out["pcm"] = np.round(np.clip(pcm, -1, 1) * 32767).astype(np.int16)
    return out


def plan(cfg: CorpusConfig) -> dict[str, list[Item]]:
    """Every utterance of both splits, deterministic in cfg.seed."""
    train_s = sentences(cfg.train_sentences, cfg.seed)
    test_s = sentences(cfg.test_sentences, cfg.seed + 1, exclude=set(train_s))
    rng = np.random.default_rng(cfg.seed)
    splits: dict[str, list[Item]] = {"train": [], "test": []}
    group = 0
    for split, sents, voices, vi0 in (("train", train_s, cfg.train_voices, 0),
                                      ("test", test_s, cfg.test_voices, len(cfg.train_voices))):
        for si, text in enumerate(sents):
            for vj, voice in enumerate(voices):
                for emo in cfg.emotions:
                    lo, hi = cfg.intensity_range
                    inten = 1.0 if emo == "neutral" else float(rng.uniform(lo, hi))
                    aug = split == "train" and rng.random() < cfg.augment
                    splits[split].append(Item(text, si, voice, vi0 + vj, emo, round(inten, 3),
                                              group, int(rng.integers(1 << 31)), aug,
                                              cfg.emotional_timing, cfg.templates,
                                              cfg.edge_silence_ms if split == "train"
                                              else (0, 0)))
                group += 1
    return splits


def _render_many(args: tuple[list[Item], bool, AugmentConfig]) -> list[dict]:
    items, keep, augmentation = args
    return [render(it, keep, augmentation) for it in items]


def pack(items: list[Item], rendered: list[dict]) -> dict[str, np.ndarray]:
    """Concatenate a split into flat arrays with offsets."""
    def offsets(key):
        return np.concatenate([[0], np.cumsum([len(r[key]) for r in rendered])]).astype(np.int64)

    out = {"mel": np.concatenate([r["mel"] for r in rendered]), "mel_off": offsets("mel"),
           "bs": np.concatenate([r["bs"] for r in rendered]), "bs_off": offsets("bs"),
           "emotion": np.array([EMOTION_INDEX[i.emotion] for i in items], np.int64),
           "intensity": np.array([i.intensity for i in items], np.float32),
           "voice": np.array([i.voice_index for i in items], np.int64),
           "sentence": np.array([i.sentence for i in items], np.int64),
           "group": np.array([i.group for i in items], np.int64),
           "text": np.array([i.text for i in items]),
           "phonemes": np.array([json.dumps(r["phonemes"]) for r in rendered]),
           "prosody": np.stack([r["prosody"] for r in rendered]).astype(np.float32),
           "real": np.array([i.voice == REAL_VOICE for i in items], bool)}
    if "pcm" in rendered[0]:
        out["pcm"] = np.concatenate([r["pcm"] for r in rendered])
        out["pcm_off"] = offsets("pcm")
    return out


def parallel_map(fn, args: list, workers: int, fresh: bool = False):
    """fn over args in `workers` spawned processes, results in order; `fresh`: each task in a
    process of its own (nothing left from an earlier task). A worker that dies (a crash in a
    native library) raises RuntimeError: an executor, not mp.Pool, because a Pool silently
    respawns a dead worker and waits for its lost task forever."""
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"),
                             max_tasks_per_child=1 if fresh else None) as pool:
        try:
            yield from pool.map(fn, args)
        except BrokenProcessPool as e:
            raise RuntimeError(
                "a corpus worker process died (a crash in espeak-ng, librosa or numba); build "
                "with CorpusConfig(workers=0) to see where, and if it is in librosa.yin delete "
                "the *.nbi/*.nbc files under site-packages/librosa and run "
                "`python -m services.audio2bs.jit_cache`") from e


def build_corpus(out_dir: Path, cfg: CorpusConfig = CorpusConfig(),
                 progress: bool = True) -> dict[str, Path]:
    """Render both splits into out_dir/{train,test}.npz (+ corpus.json); returns the paths."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for split, items in plan(cfg).items():
        keep = split == "test"
        chunks = [items[i:i + cfg.chunk] for i in range(0, len(items), cfg.chunk)]
        rendered: list[dict] = []
        bar = tqdm(total=len(items), desc=f"corpus {split}", disable=not progress, unit="utt")
        if cfg.workers:
            jit_cache.warm()  # compiled here once: workers compiling together corrupt the cache
            for res in parallel_map(_render_many, [(c, keep, cfg.augmentation) for c in chunks],
                                    min(cfg.workers, len(chunks)), fresh=True):
                rendered.extend(res)
                bar.update(len(res))
        else:  # in this process: what it synthesized before shifts the audio (see `chunk`)
            for c in chunks:
                rendered.extend(_render_many((c, keep, cfg.augmentation)))
                bar.update(len(c))
        bar.close()
        if split == "train" and cfg.real_speech:
            real = real_training_part(Path(cfg.real_speech_cache) if cfg.real_speech_cache
                                      else None, len(cfg.train_voices) + len(cfg.test_voices),
                                      max(it.group for it in items) + 1 + 10_000, cfg.seed,
                                      cfg.augmentation)
            items = items + [Item(**fields) for fields, _ in real]
            rendered = rendered + [r for _, r in real]
            log.info("corpus: %d real training clips", len(real))
        path = out_dir / f"{split}.npz"
        np.savez(path, **pack(items, rendered))
        paths[split] = path
    meta = {"config": asdict(cfg), "voices": list(cfg.train_voices) + list(cfg.test_voices),
            "emotions": list(cfg.emotions), "fps": FPS, "sample_rate": SAMPLE_RATE,
            "ground_truth": definition_hash(cfg.templates)}
    (out_dir / "corpus.json").write_text(json.dumps(meta, indent=1))
    return paths


# Per-utterance columns a split may hold beyond the core ones (older corpora lack them):
# prosody vectors (the emotion recogniser's input) and which clips are real recordings.
PER_UTTERANCE_EXTRA = ("prosody", "real")


@dataclass
class Split:
    """A loaded split: per-utterance sequences as views into the flat arrays."""
    mel: np.ndarray
    mel_off: np.ndarray
    bs: np.ndarray
    bs_off: np.ndarray
    emotion: np.ndarray
    intensity: np.ndarray
    voice: np.ndarray
    sentence: np.ndarray
    group: np.ndarray
    text: np.ndarray
    pcm: np.ndarray | None = None
    pcm_off: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.emotion)

    def mel_of(self, i: int) -> np.ndarray:
        return self.mel[self.mel_off[i]:self.mel_off[i + 1]]

    def bs_of(self, i: int) -> np.ndarray:
        return self.bs[self.bs_off[i]:self.bs_off[i + 1]]

    def pcm_of(self, i: int) -> np.ndarray:
        if self.pcm is None:
            raise ValueError("this split was stored without audio (only the test split has it)")
        return self.pcm[self.pcm_off[i]:self.pcm_off[i + 1]]

    def subset(self, idx) -> "Split":
        """The utterances `idx`, re-packed."""
        idx = list(idx)

        def cat(get):
            parts = [get(i) for i in idx]
            return np.concatenate(parts), np.concatenate(
                [[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)

        mel, mo = cat(self.mel_of)
        bs, bo = cat(self.bs_of)
        pcm = po = None
        if self.pcm is not None:
            pcm, po = cat(self.pcm_of)
        sel = np.asarray(idx)
        return Split(mel, mo, bs, bo, self.emotion[sel], self.intensity[sel], self.voice[sel],
                     self.sentence[sel], self.group[sel], self.text[sel], pcm, po,
                     {k: v[sel] for k, v in self.extra.items()})


def load_split(path: Path) -> Split:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no corpus split at {path}; build it with "
                                f"`morpheus train audio2bs --corpus-only` (a few minutes)")
    with np.load(path, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    return Split(mel=d["mel"], mel_off=d["mel_off"], bs=d["bs"], bs_off=d["bs_off"],
                 emotion=d["emotion"], intensity=d["intensity"], voice=d["voice"],
                 sentence=d["sentence"], group=d["group"], text=d["text"],
                 pcm=d.get("pcm"), pcm_off=d.get("pcm_off"),
                 extra={k: d[k] for k in PER_UTTERANCE_EXTRA if k in d})


def ensure_corpus(folder: Path, rebuild: bool = False, progress: bool = True,
                  templates: str | None = None, training: bool = True) -> dict[str, Path]:
    """The corpus's split files in `folder`, built there first when missing (or `rebuild`), with
    the `templates` table (None: the one the corpus in `folder` records, else "shipped"); a
    corpus made with other tables is rebuilt, and, when it is for `training`, one rendered
    before the training clips had edge silence (an evaluation reads only the held-out split,
    which has none)."""
    folder = Path(folder)
    paths = {s: folder / f"{s}.npz" for s in ("train", "test")}
    name = templates or recorded_templates(folder)
    cfg = CorpusConfig(templates=name)
    if not rebuild and all(p.exists() for p in paths.values()):
        stale = stale_ground_truth(folder, name)
        old_clips = training and predates_edge_silence(folder)
        if stale is None and not old_clips:
            return paths
        if stale is not None:
            log.warning("corpus %s: its ground truth was made with other tables (%s, now %s, "
                        "templates %r): rebuilding it", folder, stale, definition_hash(name), name)
        else:
            log.warning("corpus %s: its training clips were rendered before the edge silence "
                        "(CorpusConfig.edge_silence_ms): rebuilding it", folder)
    return build_corpus(folder, cfg, progress=progress)


def predates_edge_silence(folder: Path) -> bool:
    """Whether `folder`'s corpus was built before CorpusConfig.edge_silence_ms existed (training
    rebuilds it; a corpus built with edges of its own choosing, e.g. an experiment's, is kept as
    it was built, as its template table is)."""
    meta_path = Path(folder) / "corpus.json"
    return meta_path.exists() and "edge_silence_ms" not in json.loads(
        meta_path.read_text()).get("config", {})


def recorded_templates(folder: Path) -> str:
    """The template table the corpus in `folder` was built with ("shipped" when it says none)."""
    meta_path = Path(folder) / "corpus.json"
    if not meta_path.exists():
        return "shipped"
    return json.loads(meta_path.read_text()).get("config", {}).get("templates", "shipped")


def stale_ground_truth(folder: Path, templates: str | None = None) -> str | None:
    """The ground-truth fingerprint `folder`'s corpus was built with when it is not the current
    one of `templates` (None: its own table) ("unknown" for corpora from before the
    fingerprint), else None."""
    meta_path = Path(folder) / "corpus.json"
    if not meta_path.exists():
        return None  # split files without metadata (made by hand, e.g. in tests): taken as they are
    built_with = json.loads(meta_path.read_text()).get("ground_truth", "unknown")
    want = definition_hash(templates or recorded_templates(folder))
    return None if built_with == want else built_with
