"""The audio2bs network: content and emotion encoders, a transformer decoder with emotion-guided
attention, 33 outputs in [0, 1].

    features (B, T, 256) ─► content encoder (convs, look-ahead 2 frames) ─► c (B, T, d)
                         └► emotion encoder (causal convs) ─► e_t (B, T, d_e) ─► mean ─► z (B, d_e)
                                                                         └► emotion head (7 logits)
    z | label embedding, intensity, style ─► guide tokens (B, 6, d)
    c + proj(z) ─► N x [banded self-attention with relative position bias (look-ahead 1 frame),
                        emotion-guided cross-attention to the guide tokens, feed-forward]
              ─► linear ─► sigmoid ─► (B, T, 33)

Every layer sees a bounded window (`receptive_past` / `receptive_future` frames), which is what
lets the streaming runner reproduce the whole-clip output exactly from chunks with bounded
look-ahead. `one_encoder=True` is the "no disentanglement" ablation: the emotion vector is pooled
from the content encoder itself.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as Fn
from torch import nn

from services.audio2bs.features import FEAT_DIM
from shared.blendshapes import NUM_BLENDSHAPES
from shared.emotions import EMOTIONS


@dataclass(frozen=True)
class ModelConfig:
    feat_dim: int = FEAT_DIM
    # Sized for training on 2 shared CPU cores in ~15 min (FACTS: 5 M parameters decode 3000
    # frames/s; this one has ~0.5 M and is far above the 1500 frames/s aim).
    d_model: int = 96
    d_emotion: int = 64
    n_heads: int = 4
    n_layers: int = 2
    d_ff: int = 256
    conv_kernel: int = 5
    enc_layers: int = 3
    enc_future: tuple[int, ...] = (1, 1, 0)  # look-ahead of each content conv, frames
    attn_past: int = 20  # frames each self-attention layer sees back (0.67 s)
    attn_future: int = 1  # and ahead
    n_emotions: int = len(EMOTIONS)
    n_styles: int = 9  # style 0 = "any speaker", 1..8 = the training voices
    guide_tokens: int = 4  # tokens the emotion vector is split into for the guided attention
    dropout: float = 0.1
    one_encoder: bool = False

    def __post_init__(self):
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} must be a multiple of n_heads {self.n_heads}")
        if len(self.enc_future) != self.enc_layers:
            raise ValueError("enc_future needs one look-ahead per content conv layer")
        if any(f < 0 or f >= self.conv_kernel for f in self.enc_future):
            raise ValueError("each conv look-ahead must be in [0, conv_kernel)")

    @property
    def receptive_future(self) -> int:
        """Frames of future input that output frame t depends on."""
        return sum(self.enc_future) + self.n_layers * self.attn_future

    @property
    def receptive_past(self) -> int:
        conv = sum(self.conv_kernel - 1 - f for f in self.enc_future)
        return conv + self.n_layers * self.attn_past


class _Conv(nn.Module):
    """Conv over time with `future` frames of look-ahead, residual, layer norm, GELU.

    Written as shifted copies + one linear layer: on CPU that matmul runs ~3x faster than
    Conv1d's kernel for these sizes."""

    def __init__(self, d: int, kernel: int, future: int, dropout: float):
        super().__init__()
        self.kernel, self.past, self.future = kernel, kernel - 1 - future, future
        self.proj = nn.Linear(kernel * d, d)
        self.norm = nn.LayerNorm(d)
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:  # (B, T, d)
        T = x.shape[1]
        h = Fn.pad(x * mask[..., None], (0, 0, self.past, self.future))  # (B, T+k-1, d)
        h = torch.cat([h[:, i:i + T] for i in range(self.kernel)], -1)  # (B, T, k*d)
        return x + self.drop(Fn.gelu(self.norm(self.proj(h))))


class _Encoder(nn.Module):
    def __init__(self, d_in: int, d: int, kernel: int, futures: tuple[int, ...], dropout: float):
        super().__init__()
        self.inp = nn.Linear(d_in, d)
        self.convs = nn.ModuleList(_Conv(d, kernel, f, dropout) for f in futures)

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.inp(x)
        for c in self.convs:
            h = c(h, mask)
        return h


class _BandSelfAttention(nn.Module):
    """Multi-head self-attention limited to [t - past, t + future], with a learned relative
    position bias per head (the decoder's positional encoding)."""

    def __init__(self, d: int, heads: int, past: int, future: int, dropout: float):
        super().__init__()
        self.h, self.past, self.future = heads, past, future
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.rel = nn.Parameter(torch.zeros(heads, past + future + 1))
        self.drop = dropout

    def forward(self, x: torch.Tensor, mask: torch.Tensor, q0: int = 0,
                q1: int | None = None) -> torch.Tensor:
        """Outputs for query rows q0..q1-1 of x (B, T, d), keys over all of x -> (B, q1-q0, d).
        Long inputs at inference are processed in query blocks whose keys are only the band they
        need (the same numbers, far less work); training keeps one block."""
        T = x.shape[1]
        q1 = T if q1 is None else q1
        block = 64
        if self.training or q1 - q0 <= block:
            return self._rows(x, mask, q0, q1)
        outs = []
        for a in range(q0, q1, block):
            b = min(a + block, q1)
            k0, k1 = max(0, a - self.past), min(T, b + self.future)
            outs.append(self._rows(x[:, k0:k1], mask[:, k0:k1], a - k0, b - k0))
        return torch.cat(outs, 1)

    def _rows(self, x: torch.Tensor, mask: torch.Tensor, q0: int, q1: int) -> torch.Tensor:
        B, T, D = x.shape
        hd = D // self.h
        q, k, v = self.qkv(x).view(B, T, 3, self.h, hd).permute(2, 0, 3, 1, 4)  # (B, H, T, hd)
        q = q[:, :, q0:q1]
        qpos = torch.arange(q0, q1, device=x.device)
        kpos = torch.arange(T, device=x.device)
        off = kpos[None, :] - qpos[:, None]  # (Q, T): key - query
        band = (off >= -self.past) & (off <= self.future)
        bias = self.rel[:, (off + self.past).clamp(0, self.past + self.future)]  # (H, Q, T)
        allowed = band[None, None] & mask[:, None, None, :].bool()  # (B, 1, Q, T)
        bias = bias[None].masked_fill(~allowed, float("-inf"))
        y = Fn.scaled_dot_product_attention(q, k, v, attn_mask=bias,
                                            dropout_p=self.drop if self.training else 0.0)
        return self.out(y.transpose(1, 2).reshape(B, q1 - q0, D))  # (B, Q, d)


class _DecoderLayer(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        d = cfg.d_model
        self.n1, self.n2, self.n3 = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.self_attn = _BandSelfAttention(d, cfg.n_heads, cfg.attn_past, cfg.attn_future,
                                            cfg.dropout)
        self.guided = nn.MultiheadAttention(d, cfg.n_heads, dropout=cfg.dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(d, cfg.d_ff), nn.GELU(), nn.Dropout(cfg.dropout),
                                nn.Linear(cfg.d_ff, d))
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, h, mask, guide, q0: int = 0, q1: int | None = None):
        """h (B, T, d), guide (B, G, d) -> the layer's output rows q0..q1-1 (B, Q, d)."""
        q1 = h.shape[1] if q1 is None else q1
        out = h[:, q0:q1] + self.drop(self.self_attn(self.n1(h), mask, q0, q1))
        g, _ = self.guided(self.n2(out), guide, guide, need_weights=False)  # emotion-guided
        out = out + self.drop(g)
        return out + self.drop(self.ff(self.n3(out)))


class Audio2BSNet(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        d, de = cfg.d_model, cfg.d_emotion
        self.content = _Encoder(cfg.feat_dim, d, cfg.conv_kernel, cfg.enc_future, cfg.dropout)
        if cfg.one_encoder:
            self.emotion = None
            self.emo_proj = nn.Linear(d, de)
        else:
            self.emotion = _Encoder(cfg.feat_dim, de, cfg.conv_kernel, (0,) * cfg.enc_layers,
                                    cfg.dropout)
            self.emo_proj = nn.Linear(de, de)
        self.emo_head = nn.Sequential(nn.LayerNorm(de), nn.Linear(de, cfg.n_emotions))
        self.label_emb = nn.Embedding(cfg.n_emotions, de)
        self.style_emb = nn.Embedding(cfg.n_styles, d)
        self.to_tokens = nn.Linear(de, cfg.guide_tokens * d)
        self.intensity_tok = nn.Linear(1, d)
        self.z_in = nn.Linear(de + 1, d)
        self.layers = nn.ModuleList(_DecoderLayer(cfg) for _ in range(cfg.n_layers))
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, NUM_BLENDSHAPES)

    # -- pieces, used separately by training, the streaming runner and the ablations ----------
    def encode_content(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return self.content(x, mask)  # (B, T, d)

    def emotion_frames(self, x: torch.Tensor, mask: torch.Tensor,
                       content: torch.Tensor | None = None) -> torch.Tensor:
        """Per-frame emotion features (B, T, d_e); the one-encoder ablation reuses `content`."""
        if self.emotion is None:
            if content is None:
                content = self.encode_content(x, mask)
            return self.emo_proj(content)
        return self.emo_proj(self.emotion(x, mask))

    @staticmethod
    def pool(frames: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        m = mask[..., None].to(frames.dtype)
        return (frames * m).sum(1) / m.sum(1).clamp_min(1.0)  # (B, d_e)

    def classify(self, z: torch.Tensor) -> torch.Tensor:
        return self.emo_head(z)  # (B, 7) logits

    def decode(self, content: torch.Tensor, mask: torch.Tensor, z: torch.Tensor,
               intensity: torch.Tensor, style: torch.Tensor) -> torch.Tensor:
        """content (B, T, d), z (B, d_e), intensity (B,), style (B,) long -> (B, T, 33)."""
        guide = self.guide(z, intensity, style)
        h = self.decoder_input(content, z, intensity)
        for layer in self.layers:
            h = layer(h, mask, guide)
        return self.output(h)

    def guide(self, z: torch.Tensor, intensity: torch.Tensor, style: torch.Tensor):
        """The tokens the emotion-guided attention attends to: (B, guide_tokens + 2, d)."""
        B, d = z.shape[0], self.cfg.d_model
        inten = intensity.to(z.dtype)[:, None]  # (B, 1)
        return torch.cat([self.to_tokens(z).view(B, self.cfg.guide_tokens, d),
                          self.intensity_tok(inten)[:, None], self.style_emb(style)[:, None]], 1)

    def decoder_input(self, content: torch.Tensor, z: torch.Tensor, intensity: torch.Tensor):
        inten = intensity.to(z.dtype)[:, None]
        return content + self.z_in(torch.cat([z, inten], -1))[:, None]  # (B, T, d)

    def output(self, h: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.head(self.norm(h)))  # (B, T, 33)

    def forward(self, x, mask, intensity, style, label=None):
        """Whole-clip forward: emotion from the audio, or from `label` (B,) where >= 0."""
        c = self.encode_content(x, mask)
        z = self.pool(self.emotion_frames(x, mask, c), mask)
        logits = self.classify(z)
        if label is not None:
            use = (label >= 0)[:, None]
            z = torch.where(use, self.label_emb(label.clamp_min(0)), z)
        return self.decode(c, mask, z, intensity, style), logits


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def config_dict(cfg: ModelConfig) -> dict:
    d = asdict(cfg)
    d["enc_future"] = list(cfg.enc_future)
    return d


def config_from_dict(d: dict) -> ModelConfig:
    d = dict(d)
    d["enc_future"] = tuple(d["enc_future"])
    return ModelConfig(**d)
