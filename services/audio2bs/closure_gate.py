"""The closure gate: what the network already knows about /p b m/, read out where the lips show it.

Measured on `audio2bs.pt` (models/audio2bs/README.md, "Why the closures are missed"): the content
encoder tells bilabial frames from the frames of other stops at AUC 0.987 with a linear probe, but
the decoder reaches 80 % of the truth's closure on 29 % of held-out bilabials (on 16 % of the
training clips' own: it under-fits the short ones). The gate is a logistic read-out of the
decoder's last hidden state (after its layer norm): its probability g that the lips are closed
now mixes the /p b m/ viseme's shapes in, y' = y + g (PP - y) on mouthClose, mouthPress and
jawOpen. The shipped networks train it with the rest (model.LossWeights.gate: its cross-entropy
against the truth's closed frames); `attach_gate` fits one after the fact on a network trained
without it (the network unchanged), which closes as many but costs more LVE.
"""
from __future__ import annotations

import numpy as np

from shared.blendshapes import INDEX, NUM_BLENDSHAPES, lip_closure

GATE_CHANNELS = ("mouthClose", "mouthPressLeft", "mouthPressRight", "jawOpen")
CLOSED = 0.3  # a frame is "closed" where the truth's lip closure exceeds this (its peak ~0.55)
GATE_KEYS = frozenset({"gate.weight", "gate.bias", "gate_value", "gate_mask"})  # its state_dict


def gate_target() -> tuple[np.ndarray, np.ndarray]:
    """(33,) the /p b m/ viseme's values and (33,) 1 on the channels the gate drives."""
    from services.audio2bs.groundtruth import viseme_vector

    mask = np.zeros(NUM_BLENDSHAPES, np.float32)
    mask[[INDEX[c] for c in GATE_CHANNELS]] = 1.0
    return viseme_vector("PP").astype(np.float32) * mask, mask


def hidden_states(net, feats, emotion: int, intensity: float, style: int = 0):
    """(T, d) the decoder's normalised last hidden state for one clip, emotion given."""
    import torch

    x = torch.as_tensor(feats, dtype=torch.float32)[None]
    with torch.no_grad():
        h = net.decode_hidden(net.encode_content(x), None, net.label_emotion(torch.tensor([emotion])),
                              torch.tensor([float(intensity)]), torch.tensor([style]))
        return net.norm(h)[0].numpy()


def fit_gate(net, mean: np.ndarray, std: np.ndarray, split, clips: int = 800, seed: int = 0,
             c: float = 0.3) -> tuple[np.ndarray, float, dict]:
    """(weights (d,), bias, report) of the gate's logistic regression on `clips` synthetic clips
    of the training `split` drawn with `seed` (the real recordings are one neutral speaker with
    aligner timing; left out)."""
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import roc_auc_score

    from services.audio2bs import features

    real = split.extra.get("real", np.zeros(len(split), bool))
    pool = np.flatnonzero(~real)
    rng = np.random.default_rng(seed)
    idx = rng.choice(pool, min(clips, len(pool)), replace=False)
    xs, ys = [], []
    for i in idx:
        gt = split.bs_of(int(i)).astype(np.float32)
        mel = split.mel_of(int(i))
        k = len(gt)
        while k > 0 and features.stack_indices(np.arange(k)).max() >= len(mel):
            k -= 1  # a clip whose last frames lack their mel frames
        if k < 1:
            continue
        f = (features.stack(mel, np.arange(k)) - mean) / std
        xs.append(hidden_states(net, f, int(split.emotion[i]), float(split.intensity[i])))
        ys.append(lip_closure(gt[:k]) > CLOSED)
    x, y = np.vstack(xs), np.concatenate(ys)
    clf = LogisticRegression(C=c, max_iter=3000).fit(x, y)
    report = {"clips": len(idx), "frames": len(y), "closed_share": float(y.mean()),
              "train_auc": float(roc_auc_score(y, clf.decision_function(x))), "C": c,
              "closed_above": CLOSED, "seed": seed}
    return clf.coef_[0].astype(np.float32), float(clf.intercept_[0]), report


def attach_gate(checkpoint, out, split, clips: int = 800, seed: int = 0) -> dict:
    """Fit the gate for the network in `checkpoint` and write the gated checkpoint to `out`."""
    from dataclasses import replace
    from pathlib import Path

    import torch

    from services.audio2bs.model import (
        build_model,
        load_checkpoint,
        model_from_checkpoint,
        save_checkpoint,
    )

    ck = load_checkpoint(Path(checkpoint))
    net = model_from_checkpoint(ck).eval()
    mean, std = np.asarray(ck["norm_mean"]), np.asarray(ck["norm_std"])
    w, b, report = fit_gate(net, mean, std, split, clips, seed)
    gated = build_model(replace(net.cfg, closure_gate=True)).eval()
    missing = gated.load_state_dict(net.state_dict(), strict=False).missing_keys
    assert set(missing) <= GATE_KEYS, missing
    with torch.no_grad():
        gated.gate.weight.copy_(torch.as_tensor(w)[None])
        gated.gate.bias.fill_(b)
    # everything else the checkpoint carried (recogniser, training record) goes with it
    kept = {k: v for k, v in ck.items() if k not in (
        "kind", "version", "architecture", "model_config", "state_dict", "norm_mean", "norm_std",
        "git", "closure_gate")}
    save_checkpoint(out, gated, mean, std, **kept, closure_gate=report)
    return report
