"""Pseudo-pairs for training: the same sentence by the same voice in two emotions, each clip's
ground truth warped onto the other's timeline.

With DTW between their content features (MFCCs, which hear the phonemes more than the prosody),
frame i of clip a is paired with the frames of clip b that say the same thing; the `no_dtw`
ablation warps by uniform time-stretching instead.
"""
from __future__ import annotations

import numpy as np

from services.audio2bs import features
from services.audio2bs.corpus import Split
from shared.blendshapes import NUM_BLENDSHAPES

# -- alignment -------------------------------------------------------------------------------

def content_features(mel: np.ndarray, n_frames: int) -> np.ndarray:
    """(n_frames, 19) MFCC 1..19 at 30 fps (no c0: loudness), for DTW."""
    from scipy.fft import dct

    centre = np.clip(features.stack_indices(np.arange(n_frames))[:, 2], 0, len(mel) - 1)
    c = dct(mel[centre].astype(np.float32), type=2, norm="ortho", axis=1)[:, 1:20]
    return (c - c.mean(0)) / (c.std(0) + 1e-5)


def dtw_path(fa: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """(L, 2) monotone alignment path (i in a, j in b), start to end (librosa's DTW)."""
    import librosa

    _, wp = librosa.sequence.dtw(X=fa.T, Y=fb.T, metric="euclidean")
    return np.ascontiguousarray(wp[::-1])


def linear_path(ta: int, tb: int) -> np.ndarray:
    """The no-DTW ablation: uniform time-stretch of b onto a."""
    i = np.arange(ta)
    j = np.round(i * (tb - 1) / max(ta - 1, 1)).astype(np.int64)
    return np.stack([i, j], 1)


def warp(values_b: np.ndarray, path: np.ndarray, ta: int) -> np.ndarray:
    """Values of b on a's timeline: frame i of a gets the mean of the b frames aligned to it."""
    out = np.zeros((ta,) + values_b.shape[1:], np.float64)
    cnt = np.zeros(ta)
    np.add.at(out, path[:, 0], values_b[path[:, 1]])
    np.add.at(cnt, path[:, 0], 1)
    return (out / np.maximum(cnt, 1)[(...,) + (None,) * (values_b.ndim - 1)]).astype(np.float32)


# -- data ------------------------------------------------------------------------------------

class PairSampler:
    """Draws (a, b) pseudo-pairs of one group and builds padded batches."""

    def __init__(self, split: Split, mean: np.ndarray, std: np.ndarray, cfg,
                 rng: np.random.Generator):
        """`cfg` is the run's train.TrainConfig (batch size, crop, ablation, control rates)."""
        self.split, self.cfg, self.rng = split, cfg, rng
        self.mean, self.std = mean.astype(np.float32), std.astype(np.float32)
        groups: dict[int, list[int]] = {}
        for i, g in enumerate(split.group):
            groups.setdefault(int(g), []).append(i)
        real = self.real = split.extra.get("real", np.zeros(len(split), bool))
        usable = [v for v in groups.values() if len(v) >= 2]
        # real recordings (one speaker, neutral: each group is a clip and its augmented copy)
        # are drawn for a fixed share of the pairs, so they teach the channel and the voice
        # without crowding out the emotional pairs the cross-reconstruction needs
        self.groups = [v for v in usable if not real[v[0]]]
        self.real_groups = [v for v in usable if real[v[0]]]
        if not self.groups:
            raise ValueError("the corpus has no group with two emotions of one sentence; build "
                             "it with at least two emotions")
        self._feat: dict[int, np.ndarray] = {}
        self._paths: dict[tuple[int, int], np.ndarray] = {}

    def n_frames(self, i: int) -> int:
        return len(self.split.bs_of(i))

    def feats(self, i: int) -> np.ndarray:
        f = self._feat.get(i)
        if f is None:
            mel = self.split.mel_of(i).astype(np.float32)
            f = (features.stack(mel, np.arange(self.n_frames(i))) - self.mean) / self.std
            self._feat[i] = f = f.astype(np.float16)
        return f

    def path(self, a: int, b: int) -> np.ndarray:
        key = (a, b)
        p = self._paths.get(key)
        if p is None:
            ta, tb = self.n_frames(a), self.n_frames(b)
            if self.cfg.ablation == "no_dtw":
                p = linear_path(ta, tb)
            else:
                p = dtw_path(content_features(self.split.mel_of(a), ta),
                             content_features(self.split.mel_of(b), tb))
            self._paths[key] = p
        return p

    def batch(self) -> dict:
        """Padded arrays for batch_pairs pairs; index 0 = a, 1 = b."""
        cfg, rng, s = self.cfg, self.rng, self.split
        items = []
        share = getattr(cfg, "real_pair_fraction", 0.0) if self.real_groups else 0.0
        for _ in range(cfg.batch_pairs):
            pool = self.real_groups if share and rng.random() < share else self.groups
            g = pool[rng.integers(len(pool))]
            a, b = rng.choice(g, 2, replace=False)
            items.append((int(a), int(b)))
        seqs = []  # per sequence: feats, own bs, other's bs warped onto it
        for a, b in items:
            for x, y in ((a, b), (b, a)):
                tx = self.n_frames(x)
                seqs.append((self.feats(x), s.bs_of(x).astype(np.float32),
                             warp(s.bs_of(y).astype(np.float32), self.path(x, y), tx)))
        T = min(max(len(q[0]) for q in seqs), cfg.max_frames)
        n = len(seqs)
        feat = np.zeros((n, T, features.FEAT_DIM), np.float32)
        own = np.zeros((n, T, NUM_BLENDSHAPES), np.float32)
        other = np.zeros((n, T, NUM_BLENDSHAPES), np.float32)
        mask = np.zeros((n, T), np.float32)
        for k, (f, bo, bw) in enumerate(seqs):
            t0 = int(rng.integers(0, len(f) - T + 1)) if len(f) > T else 0
            L = min(len(f) - t0, T)
            feat[k, :L], own[k, :L], other[k, :L] = f[t0:t0 + L], bo[t0:t0 + L], bw[t0:t0 + L]
            mask[k, :L] = 1
        idx = np.array([x for pair in items for x in pair])
        style = s.voice[idx] + 1  # style k + 1 is training voice k; unseen voices get style 0
        known = (style < cfg.model.n_styles) & (rng.random(n) < cfg.style_known_p)
        style = np.where(known & ~self.real[idx], style, 0)  # a real speaker has no style id
        return {"feat": feat, "own": own, "other": other, "mask": mask,
                "emotion": s.emotion[idx], "intensity": s.intensity[idx], "style": style,
                "label_ctl": rng.random(n) < cfg.label_control_p, "real": self.real[idx]}


def norm_stats(split: Split) -> tuple[np.ndarray, np.ndarray]:
    """Per-input-dim mean and std of the stacked features (the mel stats tiled)."""
    mel = split.mel.astype(np.float32)
    m, sd = mel.mean(0), mel.std(0) + 1e-3
    return np.tile(m, features.STACK), np.tile(sd, features.STACK)
