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
at 0.53-0.56.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from services.audio2bs.prosody import PROSODY_DIM, SpeakerBaseline
from shared.emotions import EMOTIONS

STATE_VERSION = 1


@dataclass(frozen=True)
class RecogniserConfig:
    trees: int = 100
    min_leaf: int = 8  # samples per leaf: smoother posteriors, a ~1 MB forest
    prior_utterances: float = 3.0  # SpeakerBaseline shrinkage towards the population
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
                 forest: Forest):
        self.cfg = cfg
        self.prior_mean = np.asarray(prior_mean, np.float32)
        self.prior_std = np.asarray(prior_std, np.float32)
        self.forest = forest

    def new_baseline(self) -> SpeakerBaseline:
        """The baseline of a speaker not heard yet."""
        return SpeakerBaseline(self.prior_mean, self.prior_std, self.cfg.prior_utterances)

    def probabilities(self, vec: np.ndarray, baseline: SpeakerBaseline | None = None) -> np.ndarray:
        """(7,) posterior over shared.emotions.EMOTIONS for one utterance's prosody vector."""
        return self.forest.predict_proba((baseline or self.new_baseline()).normalise(vec))

    # -- checkpoint state ------------------------------------------------------------------
    def to_state(self) -> dict:
        import torch

        f = self.forest
        return {"version": STATE_VERSION, "config": asdict(self.cfg),
                "prior_mean": torch.from_numpy(self.prior_mean.copy()),
                "prior_std": torch.from_numpy(self.prior_std.copy()),
                "forest": {k: torch.from_numpy(np.ascontiguousarray(getattr(f, k)))
                           for k in ("feature", "threshold", "left", "right", "proba", "roots")}}

    @classmethod
    def from_state(cls, state: dict) -> "EmotionRecogniser":
        if state.get("version") != STATE_VERSION:
            raise ValueError(f"emotion recogniser state version {state.get('version')} is not "
                             f"{STATE_VERSION}; retrain it with `morpheus train audio2bs`")
        forest = Forest(**{k: np.asarray(v) for k, v in state["forest"].items()})
        return cls(RecogniserConfig(**state["config"]), np.asarray(state["prior_mean"]),
                   np.asarray(state["prior_std"]), forest)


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
    x = voice_normalised(vecs, np.asarray(voices), prior_mean, prior_std, cfg.prior_utterances)
    rf = RandomForestClassifier(n_estimators=cfg.trees, min_samples_leaf=cfg.min_leaf,
                                random_state=cfg.seed, n_jobs=1).fit(x, np.asarray(labels))
    return EmotionRecogniser(cfg, prior_mean, prior_std, Forest.from_sklearn(rf))
