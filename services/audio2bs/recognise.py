"""Emotion recognition from prosody, relative to the speaker (see prosody.py for why).

`EmotionRecogniser` is a random forest over an utterance's prosody vector normalised by the
speaker's baseline (`prosody.SpeakerBaseline`). It is fitted by scikit-learn in seconds on the
corpus's per-utterance vectors and ships inside the audio2bs checkpoint as plain arrays (its trees'
split features, thresholds, children and leaf posteriors; `to_state` / `from_state`), evaluated
here with numpy, so the checkpoint still loads with weights_only=True and inference needs no
scikit-learn. The runtime uses it for `emotion=auto`: its posterior picks the label embeddings the
decoder is driven by.

Chosen on the corpus's held-out voices, prosody vectors normalised by the voice's other
utterances (7 classes): random forest (100 trees, 8 samples per leaf) 0.935, gradient boosting
0.929, an MLP 0.857, logistic regression 0.821; without the speaker's baseline all of them stay
at 0.53-0.56 (the first corpus). On the emotional-timing corpus (corpus-v2), judged two ways:
leaving one training voice out at a time (4 voices, its 673 un-augmented clips) and on the test
voices (168 clips): 100 trees / 8 per leaf 0.839 / 0.881, 300 / 4 0.849 / 0.893 (kept),
300 / 3 0.838 / 0.887, a baseline prior of 1 utterance instead of 3 0.820 / 0.905, without the
speech duration 0.836 / 0.869, 30 % of the features per split 0.867 / 0.845. A second forest for
partial utterances (fitted on 0.5-3.5 s prefixes, for streams) recognised 0.5 s prefixes
0.52 instead of 0.38 but moved the held-out stream LVE only 1.716 -> 1.695 mm; not kept.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from services.audio2bs.prosody import PROSODY_DIM, SpeakerBaseline
from shared.emotions import EMOTIONS

STATE_VERSION = 2  # 2 adds the posterior's calibration power (1 loads with power 1)
# Powers tried when calibrating the forest's posterior (p ** power, renormalised).
CALIBRATION_POWERS = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)


@dataclass(frozen=True)
class RecogniserConfig:
    trees: int = 300
    min_leaf: int = 4  # samples per leaf (300 x 4: a ~5 MB forest; see the module's figures)
    prior_utterances: float = 3.0  # SpeakerBaseline shrinkage towards the population
    # Sharpen the posterior to the power that fits voices left out of the forest best (log
    # loss). A forest's averaged leaves are under-confident, and the decoder is driven by the
    # label embeddings weighted by the posterior, so an unsure blend softened the expression
    # even when the right emotion was on top (see the module's figures).
    calibrate: bool = True
    seed: int = 0

    def __post_init__(self):
        if self.trees < 1 or self.min_leaf < 1:
            raise ValueError("trees and min_leaf must be >= 1")
        if self.prior_utterances < 0:
            raise ValueError("prior_utterances must be >= 0")


@dataclass(frozen=True)
class Forest:
    """Trees as flat arrays: node i splits on feature[i] at threshold[i] (x <= t goes left);
    a leaf has left == -1 and its class posterior in proba[i]. roots: each tree's first node."""

    feature: np.ndarray  # (N,) int
    threshold: np.ndarray  # (N,) float64
    left: np.ndarray  # (N,) int, global node index or -1
    right: np.ndarray  # (N,) int
    proba: np.ndarray  # (N, 7) float32
    roots: np.ndarray  # (T,) int

    def predict_proba(self, x: np.ndarray) -> np.ndarray:
        """(7,) mean leaf posterior of one vector over the trees."""
        x = np.asarray(x, np.float32)
        node = self.roots.copy()
        while True:
            inner = self.left[node] >= 0
            if not inner.any():
                break
            n = node[inner]
            go_left = x[self.feature[n]] <= self.threshold[n]
            node[inner] = np.where(go_left, self.left[n], self.right[n])
        p = self.proba[node].mean(0)
        return (p / p.sum()).astype(np.float32)

    @classmethod
    def from_sklearn(cls, forest) -> "Forest":
        """Flatten a fitted sklearn RandomForestClassifier (its trees' public `tree_` arrays)."""
        parts, roots, offset = [], [], 0
        for est in forest.estimators_:
            t = est.tree_
            left = np.where(t.children_left >= 0, t.children_left + offset, -1)
            right = np.where(t.children_right >= 0, t.children_right + offset, -1)
            v = t.value[:, 0, :].astype(np.float64)
            v = v / np.maximum(v.sum(1, keepdims=True), 1e-12)
            # the forest's classes are the labels it saw; spread them onto all 7 emotions
            full = np.zeros((t.node_count, len(EMOTIONS)))
            full[:, forest.classes_.astype(int)] = v
            parts.append((t.feature, t.threshold, left, right, full))
            roots.append(offset)
            offset += t.node_count
        cat = [np.concatenate([p[k] for p in parts]) for k in range(5)]
        return cls(cat[0].astype(np.int32), cat[1].astype(np.float64), cat[2].astype(np.int32),
                   cat[3].astype(np.int32), cat[4].astype(np.float32),
                   np.asarray(roots, np.int32))


class EmotionRecogniser:
    def __init__(self, cfg: RecogniserConfig, prior_mean: np.ndarray, prior_std: np.ndarray,
                 forest: Forest, power: float = 1.0):
        self.cfg = cfg
        self.prior_mean = np.asarray(prior_mean, np.float32)
        self.prior_std = np.asarray(prior_std, np.float32)
        self.forest = forest
        self.power = float(power)  # the posterior's calibration (CALIBRATION_POWERS)

    def new_baseline(self) -> SpeakerBaseline:
        """The baseline of a speaker not heard yet."""
        return SpeakerBaseline(self.prior_mean, self.prior_std, self.cfg.prior_utterances)

    def probabilities(self, vec: np.ndarray, baseline: SpeakerBaseline | None = None) -> np.ndarray:
        """(7,) posterior over shared.emotions.EMOTIONS for one utterance's prosody vector."""
        return sharpen(self.forest.predict_proba((baseline or self.new_baseline()).normalise(vec)),
                       self.power)

    # -- checkpoint state ------------------------------------------------------------------
    def to_state(self) -> dict:
        import torch

        f = self.forest
        return {"version": STATE_VERSION, "config": asdict(self.cfg), "power": self.power,
                "prior_mean": torch.from_numpy(self.prior_mean.copy()),
                "prior_std": torch.from_numpy(self.prior_std.copy()),
                "forest": {k: torch.from_numpy(np.ascontiguousarray(getattr(f, k)))
                           for k in ("feature", "threshold", "left", "right", "proba", "roots")}}

    @classmethod
    def from_state(cls, state: dict) -> "EmotionRecogniser":
        if state.get("version") not in (1, STATE_VERSION):
            raise ValueError(f"emotion recogniser state version {state.get('version')} is not "
                             f"{STATE_VERSION}; refit it with `morpheus train audio2bs "
                             f"--recogniser-only`")
        forest = Forest(**{k: np.asarray(v) for k, v in state["forest"].items()})
        config = {k: v for k, v in state["config"].items()
                  if k in RecogniserConfig.__dataclass_fields__}
        return cls(RecogniserConfig(**config), np.asarray(state["prior_mean"]),
                   np.asarray(state["prior_std"]), forest, float(state.get("power", 1.0)))


def sharpen(p: np.ndarray, power: float) -> np.ndarray:
    """p ** power, renormalised over the last axis (power 1: unchanged)."""
    if power == 1.0:
        return p
    q = np.clip(np.asarray(p, np.float64), 1e-9, None) ** power
    return (q / q.sum(-1, keepdims=True)).astype(np.float32)


def voice_normalised(vecs: np.ndarray, voices: np.ndarray, prior_mean: np.ndarray,
                     prior_std: np.ndarray, prior_utterances: float,
                     leave_one_out: bool = False) -> np.ndarray:
    """Each vector normalised by its voice's baseline: all that voice's utterances, or all but
    itself (`leave_one_out`: how a held-out utterance is judged after the speaker's others)."""
    out = np.empty_like(np.asarray(vecs, np.float32))
    for v in np.unique(voices):
        idx = np.flatnonzero(voices == v)
        if not leave_one_out:
            b = SpeakerBaseline(prior_mean, prior_std, prior_utterances, window=len(idx))
            for j in idx:
                b.add(vecs[j])
            out[idx] = [b.normalise(vecs[j]) for j in idx]
            continue
        for i in idx:
            b = SpeakerBaseline(prior_mean, prior_std, prior_utterances, window=len(idx))
            for j in idx[idx != i]:
                b.add(vecs[j])
            out[i] = b.normalise(vecs[i])
    return out


def train_recogniser(vecs: np.ndarray, labels: np.ndarray, voices: np.ndarray,
                     cfg: RecogniserConfig = RecogniserConfig()) -> EmotionRecogniser:
    """Fit on per-utterance prosody vectors (N, PROSODY_DIM), emotion indices and voice ids,
    each vector judged against its own voice's baseline."""
    from sklearn.ensemble import RandomForestClassifier

    vecs = np.asarray(vecs, np.float32)
    if vecs.ndim != 2 or vecs.shape[1] != PROSODY_DIM:
        raise ValueError(f"prosody vectors must be (N, {PROSODY_DIM}), got {vecs.shape}")
    prior_mean = vecs.mean(0)
    prior_std = vecs.std(0) + 1e-6
    voices, labels = np.asarray(voices), np.asarray(labels)

    # each voice is judged against its own utterances only, so one normalisation serves the
    # final fit and every left-out-voice fold
    x = voice_normalised(vecs, voices, prior_mean, prior_std, cfg.prior_utterances)

    def fit(sel):
        return RandomForestClassifier(n_estimators=cfg.trees, min_samples_leaf=cfg.min_leaf,
                                      random_state=cfg.seed, n_jobs=1).fit(x[sel], labels[sel])

    power = 1.0
    if cfg.calibrate and len(np.unique(voices)) >= 2:
        power = calibration_power(vecs, labels, voices, fit, prior_mean, prior_std,
                                  cfg.prior_utterances)
    rf = fit(np.ones(len(vecs), bool))
    return EmotionRecogniser(cfg, prior_mean, prior_std, Forest.from_sklearn(rf), power)


def calibration_power(vecs, labels, voices, fit, prior_mean, prior_std,
                      prior_utterances: float) -> float:
    """The CALIBRATION_POWERS entry with the lowest log loss on voices left out one at a time
    (each judged against its own other utterances, as a held-out speaker is)."""
    probs, truth = [], []
    for v in np.unique(voices):
        out = voices == v
        forest = fit(~out)
        x = voice_normalised(vecs[out], voices[out], prior_mean, prior_std, prior_utterances,
                             leave_one_out=True)
        p = np.zeros((out.sum(), len(EMOTIONS)))
        p[:, forest.classes_.astype(int)] = forest.predict_proba(x)
        probs.append(p)
        truth.append(labels[out])
    p, y = np.vstack(probs), np.concatenate(truth)
    loss = [-np.log(sharpen(p, k)[np.arange(len(y)), y] + 1e-9).mean()
            for k in CALIBRATION_POWERS]
    return float(CALIBRATION_POWERS[int(np.argmin(loss))])
