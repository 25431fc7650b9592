"""`morpheus train audio2bs` and `morpheus eval audio2bs`.

    morpheus train audio2bs                      # corpus (if missing) + the full model -> models/
    morpheus train audio2bs --ablation all       # the full model and both ablations
    morpheus train audio2bs --resume             # continue runs/audio2bs/<name>/last.pt
    morpheus train audio2bs --ablation all --recogniser-only
                                                 # refit only the emotion recogniser inside the
                                                 # shipped checkpoints (networks unchanged)
    morpheus eval audio2bs                       # held-out LVE/EVE, ablations, baseline, jaw and
                                                 # lip-closure figures, real-speech mouth (JSON)
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from shared.device import add_device_argument

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CORPUS = REPO / "runs" / "audio2bs" / "corpus"
DEFAULT_RUNS = REPO / "runs" / "audio2bs"
MODELS = REPO / "models" / "audio2bs"
CHECKPOINTS = {"none": MODELS / "audio2bs.pt", "no_dtw": MODELS / "audio2bs_no_dtw.pt",
               "one_encoder": MODELS / "audio2bs_one_encoder.pt"}


def add_train_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--corpus", type=Path, default=DEFAULT_CORPUS,
                   help="corpus folder (built there first if it has no train.npz)")
    p.add_argument("--runs", type=Path, default=DEFAULT_RUNS, help="run folders (checkpoints)")
    p.add_argument("--ablation", default="none", choices=("none", "no_dtw", "one_encoder", "all"))
    p.add_argument("--steps", type=int, default=None, help="training steps (default: config)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    add_device_argument(p)
    p.add_argument("--resume", action="store_true", help="continue from the run's last.pt")
    p.add_argument("--stop-after", type=int, default=None, metavar="STEP",
                   help="time-boxed run: stop at this step of the schedule and ship that model")
    p.add_argument("--out", type=Path, default=None,
                   help="where the final checkpoint goes: a file (one ablation) or a folder "
                        "(each ablation's file, named as shipped; default: models/audio2bs/)")
    p.add_argument("--corpus-only", action="store_true", help="build the corpus and stop")
    p.add_argument("--recogniser-only", action="store_true",
                   help="refit the prosody emotion recogniser from the corpus into the existing "
                        "checkpoints (--out, or the shipped ones of --ablation); the networks "
                        "are not touched")
    p.add_argument("--init", nargs="?", const="shipped", default=None, metavar="CHECKPOINT",
                   help="fine-tune: start from CHECKPOINT (alone: the shipped checkpoint of each "
                        "ablation) instead of from scratch")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (default: config)")
    p.add_argument("--output-margin", type=float, default=None,
                   help="the decoder's output margin (model.ModelConfig.output_margin); with "
                        "--init the checkpoint's model config is kept otherwise")
    p.add_argument("--closure-gate", type=float, default=None, metavar="WEIGHT",
                   help="the closure gate's cross-entropy weight (model.LossWeights.gate; "
                        "default: the config's 0.5 with the gate on); 0 trains without a gate; "
                        "with --init, a checkpoint without a gate starts with a closed one")
    p.add_argument("--templates", choices=("shipped", "facs"), default=None,
                   help="the ground truth's emotion templates when the corpus is (re)built "
                        "(groundtruth.TEMPLATE_TABLES; default: the corpus's own, else shipped); "
                        "a corpus made with another table is rebuilt")
    p.add_argument("--rebuild-corpus", action="store_true")
    p.add_argument("--no-progress", action="store_true")


def checkpoint_destinations(out: Path | None, ablations: tuple[str, ...]) -> dict[str, Path]:
    """Where each ablation's final checkpoint goes: the shipped files without `out`; with an
    `out` that is a folder (existing, or written with a trailing slash), the shipped file names
    in it; a file `out` for one ablation only. Decided before training, so a run does not end
    in an error (or write over the shipped models) after its hours of work."""
    if out is None:
        return {ab: CHECKPOINTS[ab] for ab in ablations}
    if Path(out).is_dir() or str(out).endswith("/"):
        return {ab: Path(out) / CHECKPOINTS[ab].name for ab in ablations}
    if len(ablations) > 1:
        raise SystemExit(f"morpheus train audio2bs: --out {out} is one file for "
                         f"{len(ablations)} models; give a folder (--out {out}/) instead")
    return {ablations[0]: Path(out)}


def run_train(args: argparse.Namespace) -> int:
    from services.audio2bs.corpus import ensure_corpus, load_split
    from services.audio2bs.model import default_model_config
    from services.audio2bs.train import TrainConfig, train

    paths = ensure_corpus(args.corpus, args.rebuild_corpus, not args.no_progress,
                          templates=args.templates)
    if args.corpus_only:
        print(json.dumps({k: str(v) for k, v in paths.items()}))
        return 0
    ablations = ("none", "no_dtw", "one_encoder") if args.ablation == "all" else (args.ablation,)
    dest = checkpoint_destinations(args.out, ablations)
    tr, te = load_split(paths["train"]), load_split(paths["test"])
    if args.recogniser_only:
        return refit_recognisers(tr, [dest[ab] for ab in ablations], args.seed)
    results = {}
    for ab in ablations:
        kw = {"ablation": ab, "seed": args.seed, "threads": args.threads}
        if args.steps:
            kw["steps"] = args.steps
        out = dest[ab]
        init = None
        if args.init:
            init = _fine_tune_start(CHECKPOINTS[ab] if args.init == "shipped" else
                                    Path(args.init), kw, args)
        elif _model_overrides(args):
            kw["model"] = replace(default_model_config(), **_model_overrides(args))
        if args.closure_gate is not None:
            kw["lambda_gate"] = args.closure_gate
        if args.lr:
            steps = kw.get("steps", TrainConfig.steps)  # the warm-up: a tenth, at most 100
            kw.update(lr=args.lr, lr_min=args.lr / 20, warmup=min(100, steps // 10))
        cfg = TrainConfig(**kw)
        name = "full" if ab == "none" else ab
        r = train(tr, te, cfg, args.runs / name, resume=args.resume,
                  progress=not args.no_progress, out=out, stop_after=args.stop_after,
                  device=args.device, init=init)
        if r["step"] < cfg.steps:  # time-boxed: ship the model at the step reached
            ship_partial(Path(r["checkpoint"]), out)
            r["checkpoint"] = str(out)
        last = r["history"][-1] if r["history"] else {}
        results[name] = {"checkpoint": r["checkpoint"], "steps": r["step"],
                         "parameters": r["parameters"], "val": last.get("val", {})}
    print(json.dumps(results))
    return 0


def _model_overrides(args: argparse.Namespace) -> dict:
    """The model-config fields the command line sets (--output-margin, --closure-gate)."""
    out = {}
    if args.output_margin is not None:
        out["output_margin"] = args.output_margin
    if args.closure_gate is not None:
        out["closure_gate"] = args.closure_gate > 0
    return out


def _fine_tune_start(checkpoint: Path, kw: dict, args: argparse.Namespace) -> Path:
    """`--init`: a copy of `checkpoint` to start from (the run may overwrite the original), and
    its model config (with --output-margin applied) into `kw`."""
    import shutil

    from services.audio2bs.model import config_from_dict, load_checkpoint
    from services.audio2bs.train import TrainConfig

    if not Path(checkpoint).exists():
        raise SystemExit(f"--init: no checkpoint at {checkpoint} to fine-tune; train it first")
    ck = load_checkpoint(checkpoint)
    model = config_from_dict(type(TrainConfig().model), ck["model_config"])
    kw["model"] = replace(model, **_model_overrides(args))
    start = args.runs / f"init-{Path(checkpoint).name}"
    start.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(checkpoint, start)
    return start


def refit_recognisers(train_split, checkpoints: list[Path], seed: int) -> int:
    """`--recogniser-only`: the recogniser refitted into each existing checkpoint."""
    from services.audio2bs.train import attach_recogniser, fit_recogniser

    missing = [str(c) for c in checkpoints if not Path(c).exists()]
    if missing:
        raise SystemExit(f"no checkpoint at {', '.join(missing)}: train it first "
                         f"(morpheus train audio2bs without --recogniser-only)")
    rec = fit_recogniser(train_split, seed)  # the corpus's, the same for every checkpoint
    if rec is None:
        raise SystemExit("the corpus has no prosody vectors to fit a recogniser on: rebuild it "
                         "with --rebuild-corpus")
    done = {str(c): attach_recogniser(Path(c), train_split, seed, rec) for c in checkpoints}
    print(json.dumps({"recogniser_refitted": done, "posterior_power": rec.power}))
    return 0


def ship_partial(last: Path, out: Path) -> None:
    """A run's last.pt without the optimizer and RNG state, as a shipped checkpoint."""
    import torch

    from services.audio2bs.model import count_parameters, load_checkpoint, model_from_checkpoint

    ck = load_checkpoint(last)
    ck.pop("optimizer", None)
    ck.pop("rng_state", None)
    ck["parameters"] = count_parameters(model_from_checkpoint(ck))
    ck["ablation"] = ck["train_config"]["ablation"]
    ck["time_boxed"] = {"stopped_at": ck["step"], "of": ck["train_config"]["steps"]}
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ck, out)


def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--corpus", type=Path, default=DEFAULT_CORPUS,
                   help="corpus folder with test.npz (built if missing)")
    p.add_argument("--checkpoint", type=Path, default=CHECKPOINTS["none"])
    p.add_argument("--no-dtw", type=Path, default=CHECKPOINTS["no_dtw"])
    p.add_argument("--one-encoder", type=Path, default=CHECKPOINTS["one_encoder"])
    p.add_argument("--limit", type=int, default=0, help="evaluate only the first N utterances")
    p.add_argument("--report", type=Path, default=DEFAULT_RUNS / "eval.json",
                   help="full report (per emotion, confusion matrix) as JSON")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--realspeech", type=Path, default=DEFAULT_RUNS / "realspeech",
                   help="cache of the real recordings (fetch once: python -m "
                        "services.audio2bs.realspeech); absent: the real_* keys are null")


def run_eval(args: argparse.Namespace) -> int:
    from services.audio2bs.evaluate import evaluate_all

    report = evaluate_all(args.corpus, args.checkpoint, args.no_dtw, args.one_encoder,
                          limit=args.limit, threads=args.threads,
                          realspeech_cache=args.realspeech)
    args.report.parent.mkdir(parents=True, exist_ok=True)
    args.report.write_text(json.dumps(report, indent=1))
    for line in report["lines"]:
        print(line)
    print(json.dumps(report["summary"]))
    return 0


TRAIN = {"audio2bs": ("train audio2bs (emotional speech -> 33 blendshapes) on the synthesized "
                      "corpus", add_train_arguments, run_train)}
EVAL = {"audio2bs": ("held-out LVE/EVE per emotion, ablations, baseline, emotion confusion, "
                     "jaw peaks, lip closures, mouth on real recordings",
                     add_eval_arguments, run_eval)}
