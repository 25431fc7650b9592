"""The closure gate (closure_gate.py): a read-out of the decoder's last hidden state that mixes the
/p b m/ viseme into the lips' shapes, fitted after training on the training split."""
import numpy as np
import torch

from services.audio2bs.closure_gate import GATE_CHANNELS, attach_gate, gate_target
from services.audio2bs.model import ModelConfig, build_model, load_model, save_checkpoint
from shared.blendshapes import INDEX, lip_closure

TINY = dict(d_model=32, d_emotion=16, n_heads=2, d_ff=64, attn_past=8)


def _gated(bias: float):
    net = build_model(ModelConfig(closure_gate=True, **TINY)).eval()
    with torch.no_grad():
        net.gate.weight.zero_()
        net.gate.bias.fill_(bias)
    return net


def test_a_sure_gate_closes_the_lips_to_the_viseme_and_touches_nothing_else():
    h = torch.randn(1, 6, 32)
    plain = build_model(ModelConfig(**TINY)).eval()
    shut, open_ = _gated(30.0), _gated(-30.0)
    for net in (shut, open_):  # the same network under the gate
        net.load_state_dict({**plain.state_dict(), **{k: v for k, v in net.state_dict().items()
                                                      if k.startswith("gate")}})
    target, mask = gate_target()
    with torch.no_grad():
        y, y_shut, y_open = plain._output(h), shut._output(h), open_._output(h)
    driven = [INDEX[c] for c in GATE_CHANNELS]
    others = [i for i in range(y.shape[-1]) if i not in driven]
    assert torch.allclose(y_shut[..., driven], torch.as_tensor(target[driven]).expand(1, 6, -1))
    assert torch.equal(y_shut[..., others], y[..., others])
    assert torch.allclose(y_open, y, atol=1e-6)  # a gate sure of "open" changes nothing
    assert mask.sum() == len(GATE_CHANNELS) and lip_closure(target) > 0.5


class _Split:
    """The few columns of a corpus split the gate's fit reads."""

    def __init__(self, n: int, frames: int, rng):
        self.mel = [rng.normal(-5, 1, (frames * 4, 64)).astype(np.float32) for _ in range(n)]
        self.bs = []
        for k in range(n):  # lips closed over one stretch of each clip, loud mel there
            b = np.zeros((frames, 33), np.float32)
            a = 5 + k % 20
            b[a:a + 6, INDEX["mouthClose"]] = 0.35
            b[a:a + 6, INDEX["mouthPressLeft"]] = b[a:a + 6, INDEX["mouthPressRight"]] = 0.45
            self.mel[k][int(a * 10 / 3):int((a + 6) * 10 / 3), :8] += 6.0
            self.bs.append(b)
        self.emotion = np.zeros(n, np.int64)
        self.intensity = np.ones(n, np.float32)
        self.extra = {}

    def __len__(self):
        return len(self.bs)

    def mel_of(self, i):
        return self.mel[i]

    def bs_of(self, i):
        return self.bs[i]


def test_attaching_a_gate_writes_a_gated_checkpoint_that_loads_and_keeps_the_network(tmp_path):
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    net = build_model(ModelConfig(**TINY)).eval()
    src = tmp_path / "plain.pt"
    save_checkpoint(src, net, np.zeros(256, np.float32), np.ones(256, np.float32))
    report = attach_gate(src, tmp_path / "gated.pt", _Split(30, 40, rng), clips=30)
    gated, _, _ = load_model(tmp_path / "gated.pt")
    assert gated.cfg.closure_gate and 0 < report["closed_share"] < 0.5
    assert report["train_auc"] > 0.6  # the loud stretch is where the lips are closed
    with torch.no_grad():
        assert torch.equal(gated.head.weight, net.head.weight)  # the network is not refitted
        assert gated.gate.weight.abs().sum() > 0


def _pair_batch(rng, pairs: int = 6, frames: int = 40):
    """Pseudo-pairs whose lips close over one loud stretch of each clip (both clips of a pair
    share their timeline here, so `other` is `own`)."""
    feat = rng.normal(0, 1, (2 * pairs, frames, 256)).astype(np.float32)
    own = np.zeros((2 * pairs, frames, 33), np.float32)
    for k in range(2 * pairs):
        a = 4 + (k * 7) % 28
        own[k, a:a + 5, INDEX["mouthClose"]] = 0.35
        own[k, a:a + 5, [INDEX["mouthPressLeft"], INDEX["mouthPressRight"]]] = 0.45
        feat[k, a:a + 5, :16] += 3.0
    n = 2 * pairs
    return {"feat": feat, "mask": np.ones((n, frames), np.float32), "own": own, "other": own,
            "emotion": np.zeros(n, np.int64), "intensity": np.ones(n, np.float32),
            "style": np.zeros(n, np.int64), "label_ctl": np.zeros(n, bool)}


def test_a_gate_trained_with_the_network_learns_where_the_lips_close():
    from sklearn.metrics import roc_auc_score

    from services.audio2bs.model import LossWeights, reconstruction_losses

    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    net = build_model(ModelConfig(closure_gate=True, **TINY))
    weights = LossWeights(landmark=0.0, gate=1.0)
    batch = _pair_batch(rng)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    first = None
    for _ in range(80):
        out = reconstruction_losses(net, batch, weights)
        first = float(out["gate"].detach()) if first is None else first
        opt.zero_grad()
        out["total"].backward()
        opt.step()
    net.eval()
    test = _pair_batch(np.random.default_rng(1))
    x = torch.as_tensor(test["feat"])
    with torch.no_grad():
        z = net.label_emotion(torch.zeros(len(x), dtype=torch.long))
        _, logits = net.decode_gated(net.encode_content(x), None, z, torch.ones(len(x)),
                                     torch.zeros(len(x), dtype=torch.long))
    closed = lip_closure(test["own"]) > 0.3
    assert float(out["gate"].detach()) < 0.5 * first  # the cross-entropy term trains the gate
    assert roc_auc_score(closed.ravel(), logits.numpy().ravel()) > 0.95  # on clips never seen


def test_a_fresh_gate_starts_nearly_shut():
    net = build_model(ModelConfig(closure_gate=True, **TINY)).eval()
    with torch.no_grad():
        _, logits = net.decode_gated(torch.randn(2, 5, 32), None, torch.randn(2, 16),
                                     torch.ones(2), torch.zeros(2, dtype=torch.long))
    g = torch.sigmoid(logits)
    assert torch.all(g < 0.06)  # ~ the share of closed frames, not half a closure everywhere
