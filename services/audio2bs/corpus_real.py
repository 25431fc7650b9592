"""Real human recordings in the training corpus (issue 12: a model that hears people, not one
synthesizer).

The TRAIN recordings of `realspeech` (Debian's Asterisk prompts, one speaker, telephone band;
the EVAL ones never come here) are force-aligned to their transcripts (`align`), and the aligned
phonemes give their ground truth exactly as the synthesizer's do. They are all neutral, so each
recording forms a group of two: the clip as recorded and a domain-randomised copy. A pair of them
teaches the content path the real voice and channel (self- and cross-reconstruction with the
same emotion), and training draws them for a fixed share of its pairs
(train.TrainConfig.real_pair_fraction) so the emotional pairs keep their weight.
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from services.audio2bs import features
from services.audio2bs.augment import AugmentConfig, augment
from services.audio2bs.groundtruth import FaceStyle, ground_truth
from services.audio2bs.prosody import prosody_features

log = logging.getLogger("morpheus.audio2bs.corpus")

REAL_VOICE = "asterisk-allison"  # the Asterisk prompts' speaker (realspeech.py)


def real_rendering(pcm16k: np.ndarray, phonemes, voice_index: int) -> dict:
    """Features, ground truth (neutral, intensity 1) and prosody of one real clip."""
    k = features.num_frames(len(pcm16k))
    bs = ground_truth(tuple(phonemes), k, "neutral", 1.0, FaceStyle.from_seed(voice_index))
    return {"mel": features.logmel(pcm16k).astype(np.float16), "bs": bs.astype(np.float16),
            "phonemes": [(p.name, p.start_s, p.end_s) for p in phonemes],
            "prosody": prosody_features(pcm16k)}


def real_training_part(cache: Path | None, voice_index: int, first_group: int, seed: int,
                       augmentation: AugmentConfig) -> list[tuple[dict, dict]]:
    """[(item fields, rendering)] for the real TRAIN recordings, two per recording (clean,
    augmented), groups numbered from `first_group`; [] with a warning saying how to fetch them
    when they are not here."""
    from services.audio2bs import realspeech

    try:
        utts = realspeech.training_utterances(cache or realspeech.DEFAULT_CACHE)
    except realspeech.RealSpeechMissing as e:
        log.warning("no real recordings in the corpus: %s", e)
        return []
    rng = np.random.default_rng(seed)
    out = []
    for n, (name, pcm, phonemes) in enumerate(utts):
        group = first_group + n
        for copy in (False, True):
            x = augment(pcm, rng, augmentation) if copy else np.asarray(pcm, np.float32)
            fields = {"text": name, "sentence": -1, "voice": REAL_VOICE,
                      "voice_index": voice_index, "emotion": "neutral", "intensity": 1.0,
                      "group": group, "seed": int(rng.integers(1 << 31)), "augment": copy}
            out.append((fields, real_rendering(x, phonemes, voice_index)))
    return out
