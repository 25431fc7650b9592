"""Training: the optimisation loop over pseudo-pairs, with resumable checkpoints.

The batches come from `pairs.PairSampler` (DTW-aligned pseudo-pairs), the network and its loss
(cross- plus self-reconstruction, velocity, emotion head, label tie) from `model`; this module
holds the schedule, the loop, validation and the run's checkpoints.

Ablations: `no_dtw` warps by uniform time-stretching instead; `one_encoder` has no separate
emotion encoder and no cross-reconstruction.
"""
from __future__ import annotations

import json
import logging
import math
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from services.audio2bs.corpus import Split
from services.audio2bs.model import (
    LossWeights,
    build_model,
    config_dict,
    count_parameters,
    default_model_config,
    landmark_basis,
    load_checkpoint,
    reconstruction_losses,
    save_checkpoint,
)
from services.audio2bs.pairs import PairSampler, norm_stats

log = logging.getLogger("morpheus.audio2bs.train")
ABLATIONS = ("none", "no_dtw", "one_encoder")


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 2000  # 34 min at 1 thread, three runs at once on the 2-core machine; 1200 steps
    # (the models before) left held-out LVE at 1.389 mm against 1.289 (same recogniser)
    batch_pairs: int = 12  # pairs per step (24 clips, 48 decodes); the paper uses batch 16
    lr: float = 1e-3  # the paper's 1e-4 is for 80 GPU epochs; 1e-3 with decay fits our budget
    lr_min: float = 2e-5
    warmup: int = 100
    weight_decay: float = 1e-4
    lambda_cross: float = 1.0  # paper
    lambda_self: float = 1.0  # paper
    lambda_velocity: float = 0.5
    lambda_emotion: float = 0.1
    lambda_tie: float = 0.1
    lambda_landmark: float = 0.1  # mm^2 on the virtual face (model.LossWeights.landmark)
    lambda_closure: float = 0.0  # lip closure, off (model.LossWeights.closure says why)
    lambda_closure_l1: float = 0.0  # absolute lip-closure error (model.LossWeights.closure_l1)
    # The closure gate's cross-entropy (model.LossWeights.gate; a model with closure_gate).
    # Trained from scratch with it (held-out, 23 Dec, same forest): bilabial closures 0.288 ->
    # 0.821, LVE 1.294 -> 1.274 mm (label given 1.212 -> 1.179); weight 2 in a 300-step
    # fine-tune cost 9 % more label LVE than 0.5.
    lambda_gate: float = 0.5
    label_control_p: float = 0.25  # fraction of decodes driven by the label embedding
    style_known_p: float = 0.7  # fraction of decodes told the speaker's style (else style 0)
    real_pair_fraction: float = 0.15  # pairs drawn from the real recordings, when the corpus has them
    max_frames: int = 120  # random crop of long utterances (4 s): bounds the step time
    ablation: str = "none"
    seed: int = 0
    threads: int = 1  # measured here: 2 threads are slower than 1 when the team loads the CPU
    eval_every: int = 200
    checkpoint_every: int = 200
    # any registered model's config (model.build_model); by default the shipped architecture's
    model: object = field(default_factory=default_model_config)

    def __post_init__(self):
        if self.ablation not in ABLATIONS:
            raise ValueError(f"ablation {self.ablation!r} is not one of {ABLATIONS}")
        if self.ablation == "one_encoder" and not getattr(self.model, "one_encoder", False):
            if not hasattr(self.model, "one_encoder"):
                raise ValueError(f"the one_encoder ablation needs a model config with a "
                                 f"one_encoder setting; {type(self.model).__name__} has none")
            object.__setattr__(self, "model", replace(self.model, one_encoder=True))
        if self.steps < 1 or self.batch_pairs < 1:
            raise ValueError("steps and batch_pairs must be >= 1")

    @property
    def loss_weights(self) -> LossWeights:
        return LossWeights(cross=self.lambda_cross, self=self.lambda_self,
                           velocity=self.lambda_velocity, emotion=self.lambda_emotion,
                           tie=self.lambda_tie, landmark=self.lambda_landmark,
                           closure=self.lambda_closure, closure_l1=self.lambda_closure_l1,
                           gate=self.lambda_gate)



def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine decay to lr_min (a pure function of the step)."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1 + math.cos(math.pi * p))


# -- checkpoints -----------------------------------------------------------------------------

def _train_config_dict(cfg: TrainConfig) -> dict:
    d = asdict(cfg)
    d["model"] = config_dict(cfg.model)
    return d


def save_run_checkpoint(path: Path, net, cfg: TrainConfig, mean, std, step: int, history: list,
                        extra: dict | None = None, optimizer=None, rng_state=None) -> None:
    """A model checkpoint with the run's config, step and history (and, for resuming, the
    optimizer and RNG state)."""
    fields = {"train_config": _train_config_dict(cfg), "step": step, "history": history,
              **(extra or {})}
    if optimizer is not None:
        fields["optimizer"] = optimizer.state_dict()
    if rng_state is not None:
        fields["rng_state"] = rng_state
    save_checkpoint(path, net, mean, std, **fields)


# -- the loop --------------------------------------------------------------------------------

def fit_recogniser(split: Split, seed: int = 0):
    """The prosody emotion recogniser (recognise.py) fitted on the split's synthesized
    utterances, or None for a corpus stored without prosody vectors (built before them)."""
    from services.audio2bs.recognise import RecogniserConfig, train_recogniser

    vecs = split.extra.get("prosody")
    if vecs is None:
        log.warning("the corpus has no prosody vectors: no emotion recogniser in this checkpoint "
                    "(rebuild the corpus with --rebuild-corpus to get one)")
        return None
    synthetic = ~split.extra.get("real", np.zeros(len(split), bool))  # real ones: one speaker,
    # neutral only; its baseline would sit at neutral, unlike every synthesized voice's
    return train_recogniser(vecs[synthetic], split.emotion[synthetic], split.voice[synthetic],
                            RecogniserConfig(seed=seed))


def attach_recogniser(checkpoint: Path, split: Split, seed: int = 0, rec=None) -> bool:
    """Store the recogniser (`rec`, or one fitted on `split`) in an existing checkpoint (the
    network is unchanged)."""
    import torch

    rec = rec if rec is not None else fit_recogniser(split, seed)
    if rec is None:
        return False
    ck = load_checkpoint(checkpoint)
    ck["emotion_recogniser"] = rec.to_state()
    tmp = Path(checkpoint).with_suffix(".tmp")
    torch.save(ck, tmp)
    tmp.replace(checkpoint)
    return True


def validate(net, sampler: PairSampler, cfg: TrainConfig, batches: int = 4,
             basis=None) -> dict:
    import torch

    net.eval()
    acc: dict[str, float] = {}
    with torch.no_grad():
        for _ in range(batches):
            for k, v in reconstruction_losses(net, sampler.batch(), cfg.loss_weights,
                                                 basis).items():
                acc[k] = acc.get(k, 0.0) + float(v) / batches
    net.train()
    return acc


def train(train_split: Split, val_split: Split, cfg: TrainConfig, run_dir: Path,
          resume: bool = False, progress: bool = True, out: Path | None = None,
          stop_after: int | None = None, device: str = "auto",
          init: Path | None = None) -> dict:
    """Train; checkpoints to run_dir/last.pt every `checkpoint_every` steps (resumable), the
    final model to `out` (and run_dir/final.pt). `stop_after` ends the session at that step
    with a resumable last.pt (a time-boxed run). `device` (auto|cpu|cuda) is where the net and
    its batches live; not part of the config, so a run can resume on another device. `init`
    starts from a checkpoint's weights and feature normalisation (fine-tuning: cfg.model must
    build the same parameters, e.g. the checkpoint's config with another output_margin).
    Returns the history and final figures."""
    import torch
    from tqdm import tqdm

    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    mean, std = norm_stats(train_split)
    from shared.device import resolve_device

    device = resolve_device(device)
    net = build_model(cfg.model).to(device)
    if init is not None:
        ck = load_checkpoint(Path(init))
        from services.audio2bs.closure_gate import GATE_KEYS

        # a start without a closure gate gets the new model's (closed) one
        keys = net.load_state_dict(ck["state_dict"], strict=False)
        if keys.unexpected_keys or not set(keys.missing_keys) <= GATE_KEYS:
            raise ValueError(f"{init} does not fit this model: missing {keys.missing_keys}, "
                             f"unexpected {keys.unexpected_keys}")
        mean, std = np.asarray(ck["norm_mean"]), np.asarray(ck["norm_std"])
        log.info("fine-tuning from %s (its step %s)", init, ck.get("step"))
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    history: list[dict] = []
    step = 0
    last = run_dir / "last.pt"
    if resume and last.exists():
        ck = load_checkpoint(last)
        if ck["train_config"] != _train_config_dict(cfg):
            raise ValueError(f"{last} was trained with another config; resume with the same "
                             f"settings or start a new --run-dir")
        net.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        rng.bit_generator.state = ck["rng_state"]["numpy"]
        torch.set_rng_state(ck["rng_state"]["torch"])
        step, history = ck["step"], ck["history"]
        log.info("resumed from %s at step %d", last, step)
    basis = landmark_basis(device) if cfg.lambda_landmark > 0 else None
    sampler = PairSampler(train_split, mean, std, cfg, rng)
    val_sampler = PairSampler(val_split, mean, std, cfg, np.random.default_rng(cfg.seed + 99))
    net.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train audio2bs ({cfg.ablation})",
               disable=not progress, unit="step")
    t_start = time.monotonic()
    running: dict[str, float] = {}
    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    while step < end:
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg)
        out_ = reconstruction_losses(net, sampler.batch(), cfg.loss_weights, basis)
        opt.zero_grad(set_to_none=True)
        out_["total"].backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        step += 1
        for k, v in out_.items():
            v = float(v.detach())
            running[k] = 0.9 * running.get(k, v) + 0.1 * v
        bar.update(1)
        bar.set_postfix(loss=f"{running['total']:.4f}", acc=f"{running['emotion_acc']:.2f}")
        if step % cfg.eval_every == 0 or step == cfg.steps:
            val = validate(net, val_sampler, cfg, basis=basis)
            history.append({"step": step, "lr": lr_at(step - 1, cfg),
                            "train": {k: round(v, 6) for k, v in running.items()},
                            "val": {k: round(v, 6) for k, v in val.items()},
                            "elapsed_s": round(time.monotonic() - t_start, 1)})
        if step % cfg.checkpoint_every == 0 or step == end:
            save_run_checkpoint(last, net, cfg, mean, std, step, history, optimizer=opt,
                                rng_state={"numpy": rng.bit_generator.state,
                                           "torch": torch.get_rng_state()})
    bar.close()
    if step < cfg.steps:
        return {"history": history, "step": step, "checkpoint": str(last),
                "parameters": count_parameters(net)}
    net.eval()
    final = run_dir / "final.pt"
    extra = {"parameters": count_parameters(net), "ablation": cfg.ablation}
    if init is not None:
        extra["initialised_from"] = str(init)
    recogniser = fit_recogniser(train_split, cfg.seed)
    if recogniser is not None:
        extra["emotion_recogniser"] = recogniser.to_state()
    save_run_checkpoint(final, net, cfg, mean, std, step, history, extra=extra)
    if out is not None:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(final, out)
    (run_dir / "history.json").write_text(json.dumps(history, indent=1))
    return {"history": history, "step": step, "checkpoint": str(out or final),
            "parameters": count_parameters(net)}
