"""Ground-truth blendshapes at 30 fps from the synthesizer's timed phonemes and the emotion.

Mouth: each phoneme has a viseme target (a few of the 33 coefficients) and a dominance function
(Cohen & Massaro's coarticulation model): its influence peaks over the phoneme and decays
exponentially into its neighbours, so /p/ between two vowels still closes the lips (high dominance)
while /h/ takes the shape of the vowel that follows (low dominance). The blended trajectory is the
dominance-weighted mean of the targets, sampled by averaging over each 1/30 s frame.

Upper face and mouth corners: a per-emotion expression template scaled by the utterance's intensity
and the speaker's style, with an onset and a release, accents on stressed vowels (brows move with
the pitch accent), and blinks at pauses. Everything derives from the audio's own events, so a model
that hears the audio can in principle recover all of it.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np

from services.audio2bs.espeak import Phoneme
from shared.blendshapes import INDEX, NUM_BLENDSHAPES
from shared.emotions import EMOTIONS
from shared.speech import FPS

# Viseme targets: coefficient name -> value (unnamed coefficients are 0).
VISEMES: dict[str, dict[str, float]] = {
    "sil": {},
    "PP": {"mouthClose": 0.35, "mouthPressLeft": 0.45, "mouthPressRight": 0.45, "jawOpen": 0.02},
    "FF": {"jawOpen": 0.08, "mouthUpperUpLeft": 0.3, "mouthUpperUpRight": 0.3, "mouthFunnel": 0.1},
    "TH": {"jawOpen": 0.14, "mouthLowerDownLeft": 0.15, "mouthLowerDownRight": 0.15},
    "DD": {"jawOpen": 0.16, "mouthLowerDownLeft": 0.1, "mouthLowerDownRight": 0.1,
           "mouthStretchLeft": 0.1, "mouthStretchRight": 0.1},
    "SS": {"jawOpen": 0.06, "mouthStretchLeft": 0.25, "mouthStretchRight": 0.25,
           "mouthSmileLeft": 0.08, "mouthSmileRight": 0.08},
    "CH": {"jawOpen": 0.12, "mouthFunnel": 0.45, "mouthPucker": 0.2},
    "kk": {"jawOpen": 0.22, "mouthStretchLeft": 0.1, "mouthStretchRight": 0.1},
    "RR": {"jawOpen": 0.1, "mouthPucker": 0.35, "mouthFunnel": 0.2},
    "W": {"jawOpen": 0.05, "mouthPucker": 0.7, "mouthFunnel": 0.15},
    "aa": {"jawOpen": 0.62, "mouthLowerDownLeft": 0.3, "mouthLowerDownRight": 0.3,
           "mouthUpperUpLeft": 0.08, "mouthUpperUpRight": 0.08},
    "E": {"jawOpen": 0.38, "mouthStretchLeft": 0.2, "mouthStretchRight": 0.2,
          "mouthLowerDownLeft": 0.2, "mouthLowerDownRight": 0.2},
    "@": {"jawOpen": 0.28, "mouthLowerDownLeft": 0.1, "mouthLowerDownRight": 0.1},
    "I": {"jawOpen": 0.18, "mouthStretchLeft": 0.4, "mouthStretchRight": 0.4,
          "mouthSmileLeft": 0.12, "mouthSmileRight": 0.12},
    "O": {"jawOpen": 0.45, "mouthFunnel": 0.5, "mouthPucker": 0.25},
    "U": {"jawOpen": 0.14, "mouthPucker": 0.62, "mouthFunnel": 0.3},
}
# Dominance (strength, reach in s before / after the phoneme) per viseme.
DOMINANCE: dict[str, tuple[float, float, float]] = {
    "sil": (0.6, 0.05, 0.05), "PP": (6.0, 0.06, 0.04), "FF": (4.0, 0.06, 0.04),
    "TH": (1.5, 0.05, 0.04), "DD": (0.8, 0.05, 0.04), "SS": (1.5, 0.05, 0.04),
    "CH": (2.5, 0.07, 0.05), "kk": (0.5, 0.05, 0.04), "RR": (1.5, 0.07, 0.05),
    "W": (3.0, 0.08, 0.05), "aa": (1.0, 0.06, 0.06), "E": (1.0, 0.06, 0.06),
    "@": (0.6, 0.05, 0.05), "I": (1.0, 0.06, 0.06), "O": (1.2, 0.07, 0.06),
    "U": (1.5, 0.08, 0.06),
}
_LOW_DOMINANCE = {"h": 0.15}  # /h/ borrows its neighbours' mouth shape

# espeak-ng English phoneme mnemonics -> one or two visemes (diphthongs glide).
_CONSONANTS = {
    "p": "PP", "b": "PP", "m": "PP", "f": "FF", "v": "FF", "T": "TH", "D": "TH",
    "t": "DD", "d": "DD", "n": "DD", "l": "DD", "L": "DD", "s": "SS", "z": "SS",
    "S": "CH", "Z": "CH", "tS": "CH", "dZ": "CH", "k": "kk", "g": "kk", "N": "kk", "h": "kk",
    "x": "kk", "r": "RR", "r-": "RR", "w": "W", "j": "I", "?": "kk", "t#": "DD", "n-": "DD",
    "l-": "DD", "m-": "PP",
}
_DIPHTHONGS = {"aI": ("aa", "I"), "aU": ("aa", "U"), "eI": ("E", "I"), "oU": ("O", "U"),
               "OI": ("O", "I"), "i@": ("I", "@"), "e@": ("E", "@"), "U@": ("U", "@"),
               "aI@": ("aa", "@"), "aU@": ("aa", "@"), "I@": ("I", "@"), "O@": ("O", "@"),
               "A@": ("aa", "@"), "eI@": ("E", "@")}


def phoneme_visemes(name: str) -> tuple[str, ...]:
    """Viseme(s) of one espeak-ng phoneme mnemonic (stress marks ignored)."""
    core = name.lstrip("',%=").rstrip(":;")
    if not core or core.startswith("_"):
        return ("sil",)
    if core in _DIPHTHONGS:
        return _DIPHTHONGS[core]
    if core in _CONSONANTS:
        return (_CONSONANTS[core],)
    base = core.rstrip("0123456789#")
    if base in _DIPHTHONGS:
        return _DIPHTHONGS[base]
    if base in _CONSONANTS:
        return (_CONSONANTS[base],)
    c = base[:1]
    if c in ("a", "A", "V"):
        return ("aa",)
    if c in ("E", "e", "3"):
        return ("E",)
    if c in ("i", "I", "y"):
        return ("I",)
    if c in ("0", "O", "o"):
        return ("O",)
    if c in ("u", "U"):
        return ("U",)
    return ("@",)


def is_stressed_vowel(name: str) -> bool:
    return name.startswith("'") and phoneme_visemes(name)[0] in ("aa", "E", "@", "I", "O", "U")


def _vector(targets: dict[str, float]) -> np.ndarray:
    v = np.zeros(NUM_BLENDSHAPES)
    for k, x in targets.items():
        v[INDEX[k]] = x
    return v


# Emotion expression templates at intensity 1 (brows, eyelids, cheeks, nose, mouth corners).
TEMPLATES: dict[str, dict[str, float]] = {
    "neutral": {},
    "happy": {"cheekSquintLeft": 0.5, "cheekSquintRight": 0.5, "mouthSmileLeft": 0.7,
              "mouthSmileRight": 0.7, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3,
              "browOuterUpLeft": 0.1, "browOuterUpRight": 0.1},
    "angry": {"browDownLeft": 0.8, "browDownRight": 0.8, "eyeSquintLeft": 0.4,
              "eyeSquintRight": 0.4, "noseSneerLeft": 0.35, "noseSneerRight": 0.35,
              "mouthPressLeft": 0.25, "mouthPressRight": 0.25, "mouthFrownLeft": 0.2,
              "mouthFrownRight": 0.2},
    "sad": {"browInnerUp": 0.7, "mouthFrownLeft": 0.6, "mouthFrownRight": 0.6,
            "eyeBlinkLeft": 0.25, "eyeBlinkRight": 0.25, "mouthPressLeft": 0.15,
            "mouthPressRight": 0.15},
    "fear": {"browInnerUp": 0.7, "browOuterUpLeft": 0.5, "browOuterUpRight": 0.5,
             "eyeWideLeft": 0.7, "eyeWideRight": 0.7, "mouthStretchLeft": 0.45,
             "mouthStretchRight": 0.45},
    "disgust": {"noseSneerLeft": 0.7, "noseSneerRight": 0.7, "browDownLeft": 0.4,
                "browDownRight": 0.4, "mouthUpperUpLeft": 0.45, "mouthUpperUpRight": 0.45,
                "cheekSquintLeft": 0.3, "cheekSquintRight": 0.3, "mouthFrownLeft": 0.3,
                "mouthFrownRight": 0.3, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3},
    "surprise": {"browInnerUp": 0.8, "browOuterUpLeft": 0.8, "browOuterUpRight": 0.8,
                 "eyeWideLeft": 0.8, "eyeWideRight": 0.8, "jawOpen": 0.12, "mouthFunnel": 0.1},
}
# A proposal, not trained on (docs/expressions.md, "Templates"): the templates as FACS prototypes
# (Ekman & Friesen's EMFACS), each action unit as the ARKit blendshapes that make it on the rig:
#   AU1 inner brow raiser = browInnerUp; AU2 outer brow raiser = browOuterUp; AU4 brow lowerer =
#   browDown; AU5 upper lid raiser = eyeWide; AU6 cheek raiser = cheekSquint (+ a little
#   eyeSquint); AU7 lid tightener = eyeSquint; AU9 nose wrinkler = noseSneer (it also lowers the
#   inner brow and lifts the cheek); AU10 upper lip raiser = mouthUpperUp; AU12 lip corner puller
#   = mouthSmile; AU15 lip corner depressor = mouthFrown; AU20 lip stretcher = mouthStretch;
#   AU23/24 lip tightener / presser = mouthPress; AU26 jaw drop = jawOpen.
# With the rig's expression shapes 1.5x as large, an expression classifier trained on human faces
# reads happy, fear and disgust as asked, still and speaking (`morpheus eval templates --templates
# facs --rig-gain 1.5`); angry reads neutral or disgust at every amplitude tried. A model trained on
# them (with that rig) closed the lips on 16 % of /p b m/ against 30 % and lost most of the DTW
# gain; without angry's strong press and the jaw drop, 22 %, DTW 3.4 % below no-DTW and the real
# recordings' fit down too (models/audio2bs/README.md), so the corpus still uses TEMPLATES above
# by default; with the closure gate the cost is 11 % of the closures (docs/expressions.md).
# `CorpusConfig(templates="facs")` (`morpheus train audio2bs --templates facs`) builds on them.
FACS_TEMPLATES: dict[str, dict[str, float]] = {
    "neutral": {},
    # AU6 + AU12
    "happy": {"cheekSquintLeft": 0.8, "cheekSquintRight": 0.8, "mouthSmileLeft": 0.9,
              "mouthSmileRight": 0.9, "eyeSquintLeft": 0.3, "eyeSquintRight": 0.3},
    # AU4 + AU5 + AU7 + AU23
    "angry": {"browDownLeft": 1.0, "browDownRight": 1.0, "eyeWideLeft": 0.5,
              "eyeWideRight": 0.5, "eyeSquintLeft": 0.5, "eyeSquintRight": 0.5,
              "mouthPressLeft": 0.8, "mouthPressRight": 0.8},
    # AU1 + AU4 + AU15 (and lids a little lowered)
    "sad": {"browInnerUp": 0.9, "browDownLeft": 0.4, "browDownRight": 0.4,
            "mouthFrownLeft": 0.9, "mouthFrownRight": 0.9, "eyeBlinkLeft": 0.2,
            "eyeBlinkRight": 0.2},
    # AU1 + AU2 + AU4 + AU5 + AU20 + AU26
    "fear": {"browInnerUp": 1.0, "browOuterUpLeft": 0.6, "browOuterUpRight": 0.6,
             "browDownLeft": 0.3, "browDownRight": 0.3, "eyeWideLeft": 1.0, "eyeWideRight": 1.0,
             "mouthStretchLeft": 0.8, "mouthStretchRight": 0.8, "jawOpen": 0.3},
    # AU9 + AU10 + AU15 (AU9's brow lowering, cheek raise and lid narrowing with it)
    "disgust": {"noseSneerLeft": 1.0, "noseSneerRight": 1.0, "mouthUpperUpLeft": 1.0,
                "mouthUpperUpRight": 1.0, "mouthFrownLeft": 0.7, "mouthFrownRight": 0.7,
                "browDownLeft": 0.5, "browDownRight": 0.5, "eyeSquintLeft": 0.4,
                "eyeSquintRight": 0.4, "cheekSquintLeft": 0.3, "cheekSquintRight": 0.3},
    # AU1 + AU2 + AU5 + AU26
    "surprise": {"browInnerUp": 0.9, "browOuterUpLeft": 0.9, "browOuterUpRight": 0.9,
                 "eyeWideLeft": 0.8, "eyeWideRight": 0.8, "jawOpen": 0.35},
}
# Accent on stressed vowels: which coefficients move with the pitch accent, and how much.
ACCENTS: dict[str, dict[str, float]] = {
    "neutral": {"browInnerUp": 0.12},
    "happy": {"browOuterUpLeft": 0.2, "browOuterUpRight": 0.2, "browInnerUp": 0.1},
    "angry": {"browDownLeft": 0.2, "browDownRight": 0.2},
    "sad": {"browInnerUp": 0.12},
    "fear": {"browInnerUp": 0.15, "eyeWideLeft": 0.1, "eyeWideRight": 0.1},
    "disgust": {"noseSneerLeft": 0.15, "noseSneerRight": 0.15},
    "surprise": {"browInnerUp": 0.15, "browOuterUpLeft": 0.2, "browOuterUpRight": 0.2},
}
# How strongly each emotion articulates (jaw and lip amplitude).
ARTICULATION = {"neutral": 1.0, "happy": 1.1, "angry": 1.2, "sad": 0.75, "fear": 0.9,
                "disgust": 0.85, "surprise": 1.15}
assert set(TEMPLATES) == set(FACS_TEMPLATES) == set(EMOTIONS) == set(ACCENTS) == set(ARTICULATION)
# The template tables a corpus can be built with, by the name it records (CorpusConfig.templates):
# "shipped" is what the shipped models learned; "facs" the proposal above, for experiments.
TEMPLATE_TABLES: dict[str, dict[str, dict[str, float]]] = {"shipped": TEMPLATES,
                                                             "facs": FACS_TEMPLATES}


def template_table(name: str) -> dict[str, dict[str, float]]:
    if name not in TEMPLATE_TABLES:
        raise ValueError(f"templates {name!r}: use one of {sorted(TEMPLATE_TABLES)}")
    return TEMPLATE_TABLES[name]


def template_vector(emotion: str, templates: dict[str, dict[str, float]] | None = None
                    ) -> np.ndarray:
    """(33,) the emotion's expression template at intensity 1: the ground truth's (TEMPLATES),
    or that of another table such as FACS_TEMPLATES."""
    table = TEMPLATES if templates is None else templates
    if emotion not in table:
        raise ValueError(f"unknown emotion {emotion!r}; one of {EMOTIONS}")
    return _vector(table[emotion])


def viseme_vector(viseme: str) -> np.ndarray:
    """(33,) a viseme's mouth target (VISEMES; a copy)."""
    return _VISEME_V[viseme].copy()


def definition_hash(templates: str = "shipped") -> str:
    """A fingerprint of the tables the ground truth is made from (with the `templates` table): a
    corpus built with other tables is stale (corpus.ensure_corpus rebuilds it rather than train
    on the old truth)."""
    tables = [VISEMES, DOMINANCE, _LOW_DOMINANCE, template_table(templates), ACCENTS,
              ARTICULATION]
    return hashlib.sha256(json.dumps(tables, sort_keys=True).encode()).hexdigest()[:16]


_ACCENT_V = {e: _vector(t) for e, t in ACCENTS.items()}
_VISEME_V = {k: _vector(t) for k, t in VISEMES.items()}
_MOUTH = np.zeros(NUM_BLENDSHAPES, bool)
for _t in VISEMES.values():
    for _k in _t:
        _MOUTH[INDEX[_k]] = True
_BLINK = _vector({"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0})


@dataclass(frozen=True)
class FaceStyle:
    """A speaker's personal expression style (what `style` ids stand for)."""
    articulation: float = 1.0  # jaw and lip amplitude
    expressivity: float = 1.0  # gain of the emotion template
    asymmetry: float = 0.0  # > 0: the subject's left side moves more (fraction)
    accent: float = 1.0  # gain of the brow accents

    @staticmethod
    def from_seed(seed: int) -> "FaceStyle":
        r = np.random.default_rng(1000 + seed)
        return FaceStyle(articulation=float(r.uniform(0.85, 1.15)),
                         expressivity=float(r.uniform(0.8, 1.15)),
                         asymmetry=float(r.uniform(-0.12, 0.12)),
                         accent=float(r.uniform(0.6, 1.4)))


def _sides(v: np.ndarray, asym: float) -> np.ndarray:
    """Scale the Left/Right coefficients by (1 + asym) / (1 - asym) along the last axis."""
    from shared.blendshapes import BLENDSHAPES

    g = np.array([1 + asym if n.endswith("Left") else 1 - asym if n.endswith("Right") else 1.0
                  for n in BLENDSHAPES])
    return v * g


def _segments(phonemes: tuple[Phoneme, ...]) -> list[tuple[str, float, float, str]]:
    """(viseme, start, end, phoneme) with diphthongs split into two glide halves."""
    out = []
    for p in phonemes:
        vis = phoneme_visemes(p.name)
        if len(vis) == 1 or p.end_s - p.start_s < 0.04:
            out.append((vis[0], p.start_s, p.end_s, p.name))
        else:
            mid = p.start_s + 0.45 * (p.end_s - p.start_s)
            out.append((vis[0], p.start_s, mid, p.name))
            out.append((vis[1], mid, p.end_s, p.name))
    return out


def mouth_trajectory(phonemes: tuple[Phoneme, ...], n_frames: int, fps: float = FPS,
                     substeps: int = 4) -> np.ndarray:
    """(n_frames, 33) coarticulated viseme trajectory (mouth coefficients only)."""
    segs = [s for s in _segments(phonemes) if s[2] > s[1]]
    t = (np.arange(n_frames)[:, None] + (np.arange(substeps) + 0.5)[None, :] / substeps - 0.5)
    t = t.reshape(-1) / fps  # frame k covers [k - 1/2, k + 1/2) / fps
    num = np.zeros((t.size, NUM_BLENDSHAPES))
    den = np.full(t.size, 1e-3)  # the rest pose (all 0) wins where nothing speaks
    for vis, a, b, name in segs:
        strength, pre, post = DOMINANCE[vis]
        strength *= _LOW_DOMINANCE.get(name.lstrip("',%="), 1.0)
        before = np.clip(a - t, 0, None) / pre
        after = np.clip(t - b, 0, None) / post
        d = strength * np.exp(-(before + after) ** 1.5)
        num += d[:, None] * _VISEME_V[vis][None, :]
        den += d
    traj = (num / den[:, None]).reshape(n_frames, substeps, NUM_BLENDSHAPES).mean(1)
    return traj


def expression_envelope(phonemes: tuple[Phoneme, ...], n_frames: int, fps: float = FPS,
                        onset_s: float = 0.3, release_s: float = 0.5) -> np.ndarray:
    """(n_frames,) 0..1: the expression builds up as speech starts and releases after it ends."""
    spoken = [p for p in phonemes if phoneme_visemes(p.name) != ("sil",)]
    t = np.arange(n_frames) / fps
    if not spoken:
        return np.zeros(n_frames)
    start, end = spoken[0].start_s, spoken[-1].end_s
    up = np.clip((t - start + 0.1) / onset_s, 0, 1)
    down = np.clip(1 - (t - end) / release_s, 0, 1)
    e = np.minimum(up, down)
    return e * e * (3 - 2 * e)


def accent_curve(phonemes: tuple[Phoneme, ...], n_frames: int, fps: float = FPS,
                 width_s: float = 0.09) -> np.ndarray:
    """(n_frames,) bumps centred on stressed vowels (the pitch accents)."""
    t = np.arange(n_frames) / fps
    out = np.zeros(n_frames)
    for p in phonemes:
        if is_stressed_vowel(p.name):
            c = 0.5 * (p.start_s + p.end_s)
            out = np.maximum(out, np.exp(-0.5 * ((t - c) / width_s) ** 2))
    return out


def blink_curve(phonemes: tuple[Phoneme, ...], n_frames: int, fps: float = FPS,
                min_pause_s: float = 0.15, blink_s: float = 0.16) -> np.ndarray:
    """(n_frames,) 0..1: a blink at the start of each pause inside the utterance."""
    t = np.arange(n_frames) / fps
    out = np.zeros(n_frames)
    spoken = [i for i, p in enumerate(phonemes) if phoneme_visemes(p.name) != ("sil",)]
    if not spoken:
        return out
    for p in phonemes[spoken[0]:spoken[-1]]:
        if phoneme_visemes(p.name) == ("sil",) and p.end_s - p.start_s >= min_pause_s:
            c = p.start_s + 0.03 + blink_s / 2
            out = np.maximum(out, np.clip(1 - np.abs(t - c) / (blink_s / 2), 0, 1))
    return out


def ground_truth(phonemes: tuple[Phoneme, ...], n_frames: int, emotion: str, intensity: float,
                 style: FaceStyle = FaceStyle(), fps: float = FPS,
                 templates: str = "shipped") -> np.ndarray:
    """(n_frames, 33) blendshapes in [0, 1] for one rendered utterance, its expression from the
    `templates` table (TEMPLATE_TABLES)."""
    if emotion not in TEMPLATES:
        raise ValueError(f"unknown emotion {emotion!r}; one of {EMOTIONS}")
    if not 0.0 <= intensity <= 1.0:
        raise ValueError(f"intensity {intensity} outside [0, 1]")
    art = style.articulation * (1 + intensity * (ARTICULATION[emotion] - 1))
    mouth = mouth_trajectory(phonemes, n_frames, fps) * art
    env = expression_envelope(phonemes, n_frames, fps)[:, None]
    template = template_vector(emotion, template_table(templates))
    expr = env * (intensity * style.expressivity) * template[None, :]
    acc = accent_curve(phonemes, n_frames, fps)[:, None] * env * style.accent \
        * (0.5 + 0.5 * intensity) * _ACCENT_V[emotion][None, :]
    out = _sides(mouth + expr + acc, style.asymmetry)
    blink = blink_curve(phonemes, n_frames, fps)[:, None]
    out = out * (1 - blink * _BLINK) + blink * _BLINK  # a blink closes the lids fully
    return np.clip(out, 0.0, 1.0).astype(np.float32)
