"""The audio2bs model: the contract every model keeps, the model that ships, its checkpoints and
its training loss.

The runtime, the service, training, evaluation and the bench see a model only through
`Audio2BSModel`'s public methods and the functions at the end of this module (`build_model`,
`save_checkpoint`, `load_checkpoint`, `model_from_checkpoint`, `reconstruction_losses`). Another
model is another `Audio2BSModel` subclass decorated with `@register` here; nothing else changes.

The model that ships (`EmotionGuidedTransformer`, architecture "emotion-guided-transformer"):

    features (B, T, 256) ─► content encoder (convs, look-ahead 2 frames) ─► c (B, T, d)
                         └► emotion encoder (causal convs) ─► e_t (B, T, d_e) ─► mean ─► z (B, d_e)
                                                                         └► emotion head (7 logits)
    z | label embedding, intensity, style ─► guide tokens (B, 6, d)
    c + proj(z) ─► N x [banded self-attention with relative position bias (look-ahead 1 frame),
                        emotion-guided cross-attention to the guide tokens, feed-forward]
              ─► linear ─► sigmoid (stretched by output_margin) ─► (B, T, 33)

Every stage sees a bounded window of frames (`receptive_past` / `receptive_future` in all), which
is what lets the streaming runner reproduce the whole-clip output exactly from chunks with bounded
look-ahead. `one_encoder=True` is the "no disentanglement" ablation: the emotion vector is pooled
from the content encoder itself.
"""
from __future__ import annotations

import dataclasses
from abc import ABCMeta, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import nn
from torch.nn.functional import (
    binary_cross_entropy_with_logits,
    cross_entropy,
    gelu,
    pad,
    scaled_dot_product_attention,
)

from services.audio2bs.features import FEAT_DIM
from shared.blendshapes import NUM_BLENDSHAPES, lip_closure
from shared.checkpoints import load_checkpoint as load_checked_checkpoint
from shared.emotions import EMOTIONS
from shared.provenance import git_revision

CHECKPOINT_KIND = "morpheus-audio2bs"
# Version 1 checkpoints made before the model registry carry no `architecture`: they hold the
# emotion-guided transformer (the key is additive, so the version stays 1).
CHECKPOINT_VERSION = 1
REMAKE = "morpheus train audio2bs"


def _ones(x: torch.Tensor) -> torch.Tensor:
    """The all-frames-valid mask of a (B, T, ...) batch: what inference and streaming use."""
    return torch.ones(x.shape[:2], dtype=x.dtype, device=x.device)


@dataclass(frozen=True)
class WindowStage:
    """One step of streamed decoding. `run(window, a, b)` returns the output rows for input rows
    a..b-1 of `window` (T, d_in) -> (b - a, d_out); output row t depends on input rows
    t - past .. t + future only, so a caller that keeps `past` rows before and `future` rows after
    gets the whole-clip numbers."""

    past: int
    future: int
    run: Callable[[torch.Tensor, int, int], torch.Tensor]


class Audio2BSModel(nn.Module, metaclass=ABCMeta):
    """What every audio2bs model provides. Shapes: features (B, T, feat_dim) at 30 fps; masks
    (B, T) with 1 for real frames (None: all real); z (B, d_emotion); intensity (B,) in [0, 1];
    style (B,) long; frames (B, T, 33) in [0, 1].

    A subclass sets `architecture` (the name its checkpoints record) and `config_class` (a frozen
    dataclass with at least `feat_dim`, `d_emotion`, `n_styles`), sets the five receptive-field
    attributes below in its __init__, and implements the abstract stages (a class that misses
    one cannot be built)."""

    architecture: ClassVar[str]
    config_class: ClassVar[type]
    # Whether emotion comes from an encoder of its own: training reconstructs across emotions
    # (decoding one clip's content with its pair's emotion) only when it does.
    disentangled: bool = True

    def __init__(self, cfg):
        super().__init__()
        if not isinstance(cfg, self.config_class):
            raise TypeError(f"{type(self).__name__} is built from a {self.config_class.__name__}, "
                            f"got {type(cfg).__name__}")
        self.cfg = cfg

    # -- sizes and receptive fields (frames) ------------------------------------------------
    @property
    def n_styles(self) -> int:
        return self.cfg.n_styles

    @property
    def d_emotion(self) -> int:
        return self.cfg.d_emotion

    content_past: int  # encode_content row t depends on feature rows t - past .. t + future
    content_future: int
    emotion_past: int  # encode_emotion row t depends on feature rows t - past .. t (causal)
    decode_past: int  # decode row t depends on content rows t - past .. t + future
    decode_future: int

    @property
    def receptive_past(self) -> int:
        """Frames of past input that output frame t depends on."""
        return self.content_past + self.decode_past

    @property
    def receptive_future(self) -> int:
        """Frames of future input that output frame t depends on."""
        return self.content_future + self.decode_future

    # -- stages ------------------------------------------------------------------------------
    @abstractmethod
    def encode_content(self, feats: torch.Tensor, mask: torch.Tensor | None = None):
        """(B, T, feat_dim) -> content (B, T, d)."""
        raise NotImplementedError

    @abstractmethod
    def encode_emotion(self, feats: torch.Tensor, mask: torch.Tensor | None = None,
                       content: torch.Tensor | None = None) -> torch.Tensor:
        """Per-frame emotion features (B, T, d_emotion); `content` may pass encode_content's
        output for models that derive emotion from it."""
        raise NotImplementedError

    @staticmethod
    def pool_emotion(frames: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """The utterance's emotion vector z: the mean of its frames' emotion features."""
        m = (_ones(frames) if mask is None else mask)[..., None].to(frames.dtype)
        return (frames * m).sum(1) / m.sum(1).clamp_min(1.0)  # (B, d_e)

    @abstractmethod
    def classify_emotion(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, d_e) -> (B, 7) logits over shared.emotions.EMOTIONS."""
        raise NotImplementedError

    @abstractmethod
    def label_emotion(self, labels: torch.Tensor) -> torch.Tensor:
        """Emotion indices (B,) long -> z (B, d_e): emotion control by label."""
        raise NotImplementedError

    @abstractmethod
    def decode(self, content: torch.Tensor, mask: torch.Tensor | None, z: torch.Tensor,
               intensity: torch.Tensor, style: torch.Tensor) -> torch.Tensor:
        """content (B, T, d) -> frames (B, T, 33)."""
        raise NotImplementedError

    def decode_gated(self, content: torch.Tensor, mask: torch.Tensor | None, z: torch.Tensor,
                     intensity: torch.Tensor, style: torch.Tensor):
        """(frames, closure-gate logits (B, T) or None): what the training loss needs to teach a
        closure gate where the lips close. A model without one: decode's frames and None."""
        return self.decode(content, mask, z, intensity, style), None

    def decode_window(self, content: torch.Tensor, z: torch.Tensor, intensity: torch.Tensor,
                      style: torch.Tensor) -> torch.Tensor:
        """Frames for a window of content rows (1, T, d) -> (1, T, 33); the rows within
        decode_past / decode_future of the window's edges lack context (callers drop them)."""
        return self.decode(content, None, z, intensity, style)

    def decode_stages(self, z: torch.Tensor, intensity: torch.Tensor,
                      style: torch.Tensor) -> list[WindowStage]:
        """Content rows -> frames as a chain of windowed stages, for streaming. One stage over
        decode_window by default; a model overrides this to cache its layers' outputs."""

        def run(window, a, b):
            return self.decode_window(window[None], z, intensity, style)[0, a:b]

        return [WindowStage(self.decode_past, self.decode_future, run)]


ARCHITECTURES: dict[str, type[Audio2BSModel]] = {}


def register(cls: type[Audio2BSModel]) -> type[Audio2BSModel]:
    """Class decorator: make a model buildable from its config and loadable from checkpoints."""
    if ARCHITECTURES.get(cls.architecture, cls) is not cls:
        raise ValueError(f"architecture {cls.architecture!r} is already registered by "
                         f"{ARCHITECTURES[cls.architecture].__name__}")
    ARCHITECTURES[cls.architecture] = cls
    return cls


# -- the shipped model ------------------------------------------------------------------------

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
    # Look-ahead: one frame in all (33 ms; with the features' 28 ms, a frame is final 61 ms
    # after its time). Measured at 400 training steps, look-ahead 4 frames (the first shipped
    # model) and 1 frame gave the same held-out LVE (2.249 vs 2.250 mm).
    enc_future: tuple[int, ...] = (1, 0, 0)  # look-ahead of each content conv, frames
    attn_past: int = 20  # frames each self-attention layer sees back (0.67 s)
    attn_future: int = 0  # and ahead
    n_emotions: int = len(EMOTIONS)
    n_styles: int = 9  # style 0 = "any speaker", 1..8 = the training voices
    guide_tokens: int = 4  # tokens the emotion vector is split into for the guided attention
    dropout: float = 0.1
    one_encoder: bool = False
    # The output is a sigmoid stretched by this margin on both sides, (1 + 2m) s - m, clamped to
    # [0, 1] at inference (not in training, so an overshoot still gets a gradient). A plain
    # sigmoid (0, the checkpoints before it) reaches 0 only as its input goes to -inf, and the
    # trained model rested its jaw at 0.065 even on digital silence, where the truth is 0.
    output_margin: float = 0.0
    # A closure gate on the decoder's last hidden state (closure_gate.py): its probability that
    # the lips are closed on /p b m/ now mixes mouthClose, mouthPress and jawOpen towards that
    # viseme's values. False: the checkpoints before 23 Dec (default_model_config turns it on).
    # The encoder tells those frames apart from other stops (a linear probe: AUC 0.987) but a
    # decoder without it under-fits the short closures; trained with its own cross-entropy
    # (LossWeights.gate) it reaches 82 % of them (29 % without).
    closure_gate: bool = False

    def __post_init__(self):
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model {self.d_model} must be a multiple of n_heads {self.n_heads}")
        if len(self.enc_future) != self.enc_layers:
            raise ValueError("enc_future needs one look-ahead per content conv layer")
        if any(f < 0 or f >= self.conv_kernel for f in self.enc_future):
            raise ValueError("each conv look-ahead must be in [0, conv_kernel)")
        if not 0.0 <= self.output_margin <= 0.5:
            raise ValueError(f"output_margin {self.output_margin} must be in [0, 0.5]")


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
        h = pad(x * mask[..., None], (0, 0, self.past, self.future))  # (B, T+k-1, d)
        h = torch.cat([h[:, i:i + T] for i in range(self.kernel)], -1)  # (B, T, k*d)
        return x + self.drop(gelu(self.norm(self.proj(h))))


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
        y = scaled_dot_product_attention(q, k, v, attn_mask=bias,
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


@register
class EmotionGuidedTransformer(Audio2BSModel):
    architecture = "emotion-guided-transformer"
    config_class = ModelConfig

    def __init__(self, cfg: ModelConfig):
        super().__init__(cfg)
        d, de = cfg.d_model, cfg.d_emotion
        # Attribute names are the state_dict keys of the shipped checkpoints: keep them.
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
        self.gate = None
        if getattr(cfg, "closure_gate", False):
            from services.audio2bs.closure_gate import gate_target

            self.gate = nn.Linear(d, 1)
            # start nearly shut (g ~ 0.05, about the share of closed frames), so a network
            # trained with the gate from scratch does not begin with half a closure everywhere
            nn.init.zeros_(self.gate.weight)
            nn.init.constant_(self.gate.bias, -3.0)
            target, channels = gate_target()
            self.register_buffer("gate_value", torch.as_tensor(target, dtype=torch.float32))
            self.register_buffer("gate_mask", torch.as_tensor(channels, dtype=torch.float32))
        self.disentangled = not cfg.one_encoder
        self.content_past = sum(cfg.conv_kernel - 1 - f for f in cfg.enc_future)
        self.content_future = sum(cfg.enc_future)
        self.emotion_past = cfg.enc_layers * (cfg.conv_kernel - 1)
        self.decode_past = cfg.n_layers * cfg.attn_past
        self.decode_future = cfg.n_layers * cfg.attn_future

    def encode_content(self, feats, mask=None):
        return self.content(feats, _ones(feats) if mask is None else mask)  # (B, T, d)

    def encode_emotion(self, feats, mask=None, content=None):
        mask = _ones(feats) if mask is None else mask
        if self.emotion is None:  # one-encoder ablation: emotion from the content encoder
            return self.emo_proj(self.encode_content(feats, mask) if content is None else content)
        return self.emo_proj(self.emotion(feats, mask))

    def classify_emotion(self, z):
        return self.emo_head(z)

    def label_emotion(self, labels):
        return self.label_emb(labels)

    def decode(self, content, mask, z, intensity, style):
        return self._output(self.decode_hidden(content, mask, z, intensity, style))

    def decode_hidden(self, content, mask, z, intensity, style):
        """The decoder's last hidden state (B, T, d), before its norm and output head."""
        mask = _ones(content) if mask is None else mask
        guide = self._guide(z, intensity, style)
        h = self._decoder_input(content, z, intensity)
        for layer in self.layers:
            h = layer(h, mask, guide)
        return h

    def decode_stages(self, z, intensity, style):
        """The decoder input, then one stage per layer (each caches its rows, so a chunk costs
        a few new rows per layer rather than a re-run over the layers' context)."""
        guide = self._guide(z, intensity, style)
        stages = [WindowStage(0, 0, lambda w, a, b: self._decoder_input(w[None, a:b], z,
                                                                        intensity)[0])]
        for i, layer in enumerate(self.layers):
            last = i == len(self.layers) - 1

            def run(w, a, b, layer=layer, last=last):
                h = layer(w[None], _ones(w[None]), guide, a, b)
                return (self._output(h) if last else h)[0]

            stages.append(WindowStage(self.cfg.attn_past, self.cfg.attn_future, run))
        return stages

    def forward(self, x, mask, intensity, style, label=None):
        """Whole-clip forward: emotion from the audio, or from `label` (B,) where >= 0."""
        c = self.encode_content(x, mask)
        z = self.pool_emotion(self.encode_emotion(x, mask, c), mask)
        logits = self.classify_emotion(z)
        if label is not None:
            use = (label >= 0)[:, None]
            z = torch.where(use, self.label_emotion(label.clamp_min(0)), z)
        return self.decode(c, mask, z, intensity, style), logits

    def _guide(self, z, intensity, style):
        """The tokens the emotion-guided attention attends to: (B, guide_tokens + 2, d)."""
        B, d = z.shape[0], self.cfg.d_model
        inten = intensity.to(z.dtype)[:, None]  # (B, 1)
        return torch.cat([self.to_tokens(z).view(B, self.cfg.guide_tokens, d),
                          self.intensity_tok(inten)[:, None], self.style_emb(style)[:, None]], 1)

    def _decoder_input(self, content, z, intensity):
        inten = intensity.to(z.dtype)[:, None]
        return content + self.z_in(torch.cat([z, inten], -1))[:, None]  # (B, T, d)

    def decode_gated(self, content, mask, z, intensity, style):
        return self._heads(self.decode_hidden(content, mask, z, intensity, style))

    def _output(self, h):
        return self._heads(h)[0]

    def _heads(self, h):
        """(frames (B, T, 33), the closure gate's logits (B, T) or None) from the last hidden
        state: one norm for both heads."""
        hn = self.norm(h)
        y = torch.sigmoid(self.head(hn))  # (B, T, 33)
        m = self.cfg.output_margin
        if m != 0.0:
            y = (1.0 + 2.0 * m) * y - m
            y = y if self.training else y.clamp(0.0, 1.0)
        if self.gate is None:
            return y, None
        logit = self.gate(hn)[..., 0]  # (B, T): P(lips closed on /p b m/ now)
        g = torch.sigmoid(logit)[..., None]
        return y + self.gate_mask * g * (self.gate_value - y), logit


DEFAULT_ARCHITECTURE = EmotionGuidedTransformer.architecture


def default_model_config() -> ModelConfig:
    """What `morpheus train audio2bs` builds: the shipped architecture at its shipped size, with
    the closure gate (trained with the network: TrainConfig.lambda_gate). Its output margin
    stays 0: a margin of 0.1 helped a fine-tune on real speech, but trained from scratch without
    a gate (on the FACS templates proposed 22 Dec) it closed the lips on 7 % of /p b m/ where the
    same training without it closed 16 %; with the gate it is measured, not yet shipped
    (models/audio2bs/README.md)."""
    return ModelConfig(closure_gate=True)


# -- building, checkpoints --------------------------------------------------------------------

def build_model(cfg) -> Audio2BSModel:
    """A fresh (untrained) model of the architecture whose config `cfg` is."""
    for cls in ARCHITECTURES.values():
        if type(cfg) is cls.config_class:
            return cls(cfg)
    known = ", ".join(f"{c.config_class.__name__} ({name})" for name, c in ARCHITECTURES.items())
    raise TypeError(f"no registered audio2bs model is built from a {type(cfg).__name__}; "
                    f"known configs: {known}")


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def config_dict(cfg) -> dict:
    """A model config as checkpoint data (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}


def config_from_dict(config_class: type, d: dict):
    names = {f.name for f in dataclasses.fields(config_class)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"the checkpoint's model_config has settings {unknown} that "
                         f"{config_class.__name__} does not know; remake it with `{REMAKE}`")
    return config_class(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def save_checkpoint(path: Path | str, net: Audio2BSModel, mean, std, **fields) -> None:
    """The model, its config and the feature normalisation, plus `fields` (training metadata,
    optimizer state) at `path`, written atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ck = {"kind": CHECKPOINT_KIND, "version": CHECKPOINT_VERSION,
          "architecture": net.architecture, "model_config": config_dict(net.cfg),
          # tensors, not numpy arrays: checkpoints load with weights_only=True
          # CPU copies: a checkpoint trained on a GPU loads anywhere
          "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
          "norm_mean": torch.from_numpy(np.asarray(mean, np.float32).copy()),
          "norm_std": torch.from_numpy(np.asarray(std, np.float32).copy()),
          "git": git_revision(), **fields}
    tmp = path.with_suffix(".tmp")
    torch.save(ck, tmp)
    tmp.replace(path)  # never leave a half-written checkpoint


def load_checkpoint(path: Path | str) -> dict:
    """The checkpoint dict, kind and version checked (data only: weights_only loading)."""
    return load_checked_checkpoint(path, CHECKPOINT_KIND, CHECKPOINT_VERSION, REMAKE)


def model_from_checkpoint(ck: dict) -> Audio2BSModel:
    """The trained model in a loaded checkpoint, in eval mode."""
    name = ck.get("architecture", DEFAULT_ARCHITECTURE)
    cls = ARCHITECTURES.get(name)
    if cls is None:
        raise ValueError(f"the checkpoint holds an audio2bs model of architecture {name!r}, "
                         f"which this build does not have (it has {sorted(ARCHITECTURES)}); "
                         f"use a build that registers it or remake it with `{REMAKE}`")
    net = cls(config_from_dict(cls.config_class, ck["model_config"]))
    net.load_state_dict(ck["state_dict"])
    return net.eval()


def load_model(path: Path | str) -> tuple[Audio2BSModel, np.ndarray, np.ndarray]:
    """(model, feature mean, feature std) from a checkpoint file."""
    ck = load_checkpoint(path)
    return model_from_checkpoint(ck), np.asarray(ck["norm_mean"]), np.asarray(ck["norm_std"])


# -- the training loss ------------------------------------------------------------------------

@dataclass(frozen=True)
class LossWeights:
    cross: float = 1.0  # paper
    self: float = 1.0  # paper
    velocity: float = 0.5
    emotion: float = 0.1
    tie: float = 0.1
    # Squared landmark error (mm^2) on the virtual face's lips, eyes and brows: the space LVE is
    # measured in. Coefficient MSE weighs a unit of jawOpen (lips move ~10 mm) like a unit of
    # a cheek coefficient (~1 mm), and its regression to the mean under-opened the jaw (peaks
    # ~0.3 where the truth reached 0.6). 0 turns it off (the checkpoints before it). Measured at
    # 400 steps (held-out LVE mm / jawOpen 95th-percentile ratio): 0 -> 2.250 / 0.66,
    # 0.002 -> 2.125 / 0.73, 0.015 -> 1.898 / 0.84, 0.04 -> 1.801 / 0.90, 0.1 -> 1.743 / 0.96.
    landmark: float = 0.1
    # Lip closure (shared.blendshapes.lip_closure) where either the truth or the model closes
    # (/p b m/ are a few frames each, nearly absent from the frame-averaged terms). Off: it
    # costs more LVE than it buys. Measured fine-tuning the shipped model 150 steps (held-out,
    # label control; LVE mm / bilabial_closure_rate): off 1.295 / 0.22; weighted by the truth's
    # closure alone, weight 2: 1.356 / 0.76 and 5: 1.370 / 0.79, but the lips then stayed closed
    # where the truth is open (closure 0.35 vs 0.00); weighted both ways (as here), weight 2:
    # 1.348 / 0.32 and 8: 1.375 / 0.34.
    closure: float = 0.0
    # Absolute (L1) lip-closure error over every valid frame. Under a squared loss an unsure
    # model predicts the mean closure (a half-closed mouth on every /p b m/ it is not sure of);
    # under L1 it predicts the median: closed where closure is more likely than not, open
    # elsewhere, which is what a viewer sees as a bilabial.
    closure_l1: float = 0.0
    # Binary cross-entropy of the closure gate (a model built with closure_gate) against the
    # truth's closed frames (closure_gate.CLOSED): teaches the gate with the network, where
    # the landmark loss alone pays it little for a few closed frames per clip.
    gate: float = 0.0


def _closure_l1(pred, target, mask):
    return ((lip_closure(pred) - lip_closure(target)).abs() * mask).sum() / mask.sum().clamp_min(1.0)


def _masked_closure(pred, target, mask):
    """Squared closure error weighted by the larger of the truth's and the prediction's closure:
    a missed closure and a closure where the truth has none cost alike (weighting by the truth
    alone taught the model to keep its lips closed everywhere)."""
    cp, cg = lip_closure(pred), lip_closure(target)
    w = torch.maximum(cg, cp.detach()).clamp_min(0.0) * mask
    return (w * (cp - cg) ** 2).sum() / w.sum().clamp_min(1e-3)


def _masked_gate(logits, target, mask):
    """Mean binary cross-entropy of the gate's logits against the truth's closed frames."""
    from services.audio2bs.closure_gate import CLOSED

    closed = (lip_closure(target) > CLOSED).to(logits.dtype)
    bce = binary_cross_entropy_with_logits(logits, closed, reduction="none")
    return (bce * mask).sum() / mask.sum().clamp_min(1.0)


def _masked_mse(pred, target, mask):
    m = mask[..., None]
    return ((pred - target) ** 2 * m).sum() / (m.sum() * pred.shape[-1]).clamp_min(1.0)


def _velocity(pred, target, mask):
    m = (mask[:, 1:] * mask[:, :-1])
    return _masked_mse(pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1], m)


def landmark_basis(device=None) -> torch.Tensor:
    """(33, n*3) mm per unit coefficient of the landmarks the evaluation measures (lips, eyes,
    brows) on the virtual face: the linear map the landmark loss uses."""
    from shared.face_regions import EYES_AND_FOREHEAD, LIPS
    from shared.virtual_face import default_rig

    ids = sorted(set(LIPS) | set(EYES_AND_FOREHEAD))
    b = default_rig().basis[:, ids].reshape(NUM_BLENDSHAPES, -1)
    return torch.as_tensor(np.ascontiguousarray(b), dtype=torch.float32, device=device)


def _masked_landmark(pred, target, mask, basis):
    """Mean squared landmark distance (mm^2) over the basis's landmarks and the valid frames."""
    d = (pred - target) @ basis  # (B, T, n*3): the rig is linear
    per_frame = (d ** 2).view(*d.shape[:2], -1, 3).sum(-1).mean(-1)  # (B, T)
    return (per_frame * mask).sum() / mask.sum().clamp_min(1.0)


def reconstruction_losses(net: Audio2BSModel, batch: dict, weights: LossWeights,
                          basis: torch.Tensor | None = None) -> dict:
    """All loss terms of one batch of pseudo-pairs (tensors); 'total' is what is minimised.

    For a pair (a, b), the same sentence by the same voice in two emotions, with B_b->a the ground
    truth of b warped onto a's timeline (pairs.py):

        L_cross = |D(Ec(A_a), Ee(A_b)) - B_b->a|^2 + |D(Ec(A_b), Ee(A_a)) - B_a->b|^2
        L_self  = |D(Ec(A_a), Ee(A_a)) - B_a|^2   + |D(Ec(A_b), Ee(A_b)) - B_b|^2

    (weights 1 and 1 as in the paper), plus what the paper leaves implicit and we found needed: a
    velocity term (frame-to-frame differences, against jitter), the emotion head's cross-entropy,
    and a tie between the label embeddings (emotion control) and the audio emotion vectors, with
    label control used for a quarter of the decodes so the decoder learns both ways in.

    The batch (see pairs.PairSampler) holds sequences 2k and 2k+1 of one pair: feat, mask, own
    (each clip's ground truth), other (its pair's ground truth warped onto its timeline),
    emotion, intensity, style, label_ctl (decode this one from the label embedding)."""
    device = next(net.parameters()).device  # the batch goes where the net is (cpu or cuda)
    t = {k: torch.as_tensor(v, device=device) for k, v in batch.items()}
    feat, mask = t["feat"], t["mask"]
    emotion, style = t["emotion"].long(), t["style"].long()
    inten = t["intensity"].float()
    c = net.encode_content(feat, mask)  # (2P, T, d)
    z_audio = net.pool_emotion(net.encode_emotion(feat, mask, c), mask)  # (2P, d_e)
    logits = net.classify_emotion(z_audio)
    z_label = net.label_emotion(emotion)
    z = torch.where(t["label_ctl"][:, None], z_label, z_audio)
    out = {"emotion": cross_entropy(logits, emotion),
           "tie": ((z_label - z_audio.detach()) ** 2).mean()}
    use_landmarks = weights.landmark > 0
    if use_landmarks and basis is None:  # callers in a loop pass it once (train.py)
        basis = landmark_basis(device)
    own, own_gate = net.decode_gated(c, mask, z, inten, style)
    gated = weights.gate > 0 and own_gate is not None
    gate = _masked_gate(own_gate, t["own"], mask) if gated else None
    out["self"] = _masked_mse(own, t["own"], mask)
    vel = _velocity(own, t["own"], mask)
    lm = _masked_landmark(own, t["own"], mask, basis) if use_landmarks else None
    if net.disentangled:
        # swap the emotion source within each pair: sequence 2k gets z of 2k+1 and vice versa
        n = feat.shape[0]
        swap = torch.arange(n, device=feat.device).view(-1, 2).flip(1).reshape(-1)
        cross, cross_gate = net.decode_gated(c, mask, z[swap], inten[swap], style[swap])
        if gated:
            gate = 0.5 * (gate + _masked_gate(cross_gate, t["other"], mask))
        out["cross"] = _masked_mse(cross, t["other"], mask)
        vel = 0.5 * (vel + _velocity(cross, t["other"], mask))
        if use_landmarks:
            lm = 0.5 * (lm + _masked_landmark(cross, t["other"], mask, basis))
    else:
        out["cross"] = torch.zeros((), device=feat.device)
    out["velocity"] = vel
    out["landmark"] = lm if use_landmarks else torch.zeros((), device=feat.device)
    # the closure terms (off by default) cost nothing per step unless weighted
    for key, term, weight in (("closure", _masked_closure, weights.closure),
                              ("closure_l1", _closure_l1, weights.closure_l1)):
        if weight > 0:
            v = term(own, t["own"], mask)
            if net.disentangled:
                v = 0.5 * (v + term(cross, t["other"], mask))
        else:
            v = torch.zeros((), device=feat.device)
        out[key] = v
    out["gate"] = gate if gated else torch.zeros((), device=feat.device)
    out["total"] = (weights.cross * out["cross"] + weights.self * out["self"]
                    + weights.velocity * vel + weights.emotion * out["emotion"]
                    + weights.tie * out["tie"] + weights.landmark * out["landmark"]
                    + weights.closure * out["closure"] + weights.closure_l1 * out["closure_l1"]
                    + weights.gate * out["gate"])
    with torch.no_grad():
        out["emotion_acc"] = (logits.argmax(-1) == emotion).float().mean()
    return out
