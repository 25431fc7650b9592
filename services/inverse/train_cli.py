"""`morpheus train selfmodel | inverse` and `morpheus eval selfmodel`.

    morpheus train selfmodel            # data/babble/morpheus-33-5000.npz -> models/morpheus/
    morpheus train inverse              # models/morpheus/inverse.pt
    morpheus train inverse-defaults     # both, as shipped
    morpheus train selfmodel --robot shared/robots/morpheus-16.toml   # models/morpheus16/...

Every default path is the head's own (shared.checkpoints: models/<robot id>/, data/babble/<robot
id>-<motors>-5000.npz), so training for another head never overwrites the default head's models.
Each run writes its checkpoint, and a report (JSON and plots) into runs/<what>/<UTC time>/;
earlier runs are never touched. The last line printed is one JSON object of the headline figures.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from shared.checkpoints import BABBLE_SAMPLES, REPO, dataset_for, model_path
from shared.device import add_device_argument
from shared.robot_spec import RobotSpec

# The shipped recipe's settings beyond the config defaults (services/inverse/config.py), and
# the share of reachable poses in the inverse network's batches; models/morpheus/README.md has
# what each gave.
# best epoch 0-1 of 120: no gain later; the ridge the shipped pair was made with (before the
# chosen one: the chosen start alone gave 0.495 against its 0.496 mm there, not worth a new
# pair); no kernel path: the pair with one (held-out 0.446 mm against 0.496) closed the loop
# 0.283 / 0.273 against this pair's 0.288 (models/morpheus/README.md), at 2.6 x the size
SHIPPED_SELFMODEL: tuple[str, ...] = ("epochs=40", "ridge=0.1", "kernel_centres=0")
SHIPPED_INVERSE: tuple[str, ...] = ()
REACHABLE_SHARE = 0.5
DATA_HELP = (f"babbling dataset (.npz; default the head's own, data/babble/<robot id>-<motors>-"
             f"{BABBLE_SAMPLES}.npz)")


def _common(p, name: str) -> None:
    p.add_argument("--robot", default=None, help="robot spec TOML (default: the 33-motor head)")
    p.add_argument("--out", type=Path, default=None, help=f"checkpoint path (default "
                                                          f"models/<robot id>/{name}.pt)")
    p.add_argument("--runs", type=Path, default=REPO / "runs", help="where reports go")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a training setting (repeatable); see services/inverse/config.py")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_device_argument(p)


def _run_dir(runs: Path, what: str) -> Path:
    d = runs / what / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    k = 1
    while d.exists():  # never overwrite an earlier run
        d = d.with_name(f"{d.name.split('.')[0]}.{k}")
        k += 1
    d.mkdir(parents=True)
    return d


def _selfmodel_path(args, spec: RobotSpec) -> Path:
    return args.selfmodel or model_path(spec.robot_id, "selfmodel")


# -- selfmodel --------------------------------------------------------------------------------

def add_selfmodel_args(p) -> None:
    p.add_argument("--data", type=Path, default=None, help=DATA_HELP)
    _common(p, "selfmodel")


def run_selfmodel(args) -> int:
    from services.inverse.config import SelfModelTrainConfig
    from services.inverse.plots import plot_selfmodel_report
    from services.inverse.selfmodel import checkpoint_meta, train_selfmodel
    from shared.babble_dataset import BabbleDataset
    from shared.config import load_config, parse_sets
    from shared.robot_spec import load_spec

    spec = load_spec(args.robot)
    cfg = load_config(SelfModelTrainConfig, overrides=parse_sets(args.set))
    data = dataset_for(spec, args.data)
    out = args.out or model_path(spec.robot_id, "selfmodel")
    ds = BabbleDataset.load(data, expect_spec_hash=spec.spec_hash)
    model, report = train_selfmodel(ds, spec, cfg, progress=not args.no_progress,
                                    device=getattr(args, "device", "auto"))
    run_dir = _run_dir(args.runs, "selfmodel")
    meta = checkpoint_meta(spec, ds, report, str(data))
    model.save(out, meta)
    model.save(run_dir / "selfmodel.pt", meta)
    (run_dir / "report.json").write_text(json.dumps(report, indent=2, default=str))
    plot_selfmodel_report(report, run_dir)
    print(f"checkpoint {out}; report and plots in {run_dir}")
    print(json.dumps({"heldout_mm": report["heldout_mm"]["all"],
                      "heldout_mm_regions": report["heldout_mm"], "n_train": report["n_train"],
                      "n_heldout": report["n_heldout"], "train_seconds": report["train_seconds"]}))
    return 0


# -- inverse ----------------------------------------------------------------------------------

def add_inverse_args(p) -> None:
    p.add_argument("--selfmodel", type=Path, default=None,
                   help="frozen self-model checkpoint (default models/<robot id>/selfmodel.pt)")
    p.add_argument("--data", type=Path, default=None,
                   help="babbling dataset whose training split gives the reachable targets "
                        "(default: the self-model's own)")
    p.add_argument("--reachable-share", type=float, default=REACHABLE_SHARE,
                   help="share of each batch asking for poses the head made (0: only sampled "
                        "blendshape vectors, the first shipped recipe)")
    _common(p, "inverse")


def _reachable(args, spec: RobotSpec, selfmodel, sm_meta: dict, retarget):
    """The self-model's training split (never its held-out one) as reachable targets."""
    from services.inverse.solvers import reachable_pairs
    from shared.babble_dataset import BabbleDataset

    if getattr(args, "reachable_share", REACHABLE_SHARE) <= 0:
        return None
    data = getattr(args, "data", None) or sm_meta.get("dataset") or dataset_for(spec, None)
    if not Path(data).is_file():
        print(f"no dataset at {data}: the inverse network trains on sampled blendshapes only")
        return None
    ds = BabbleDataset.load(data, expect_spec_hash=spec.spec_hash).valid()
    cfg = sm_meta.get("report", {}).get("config", {})
    train = ds.split(cfg.get("holdout", 0.1), cfg.get("seed", 0))[0]
    disp = train.landmarks_mm - selfmodel.neutral_mm.numpy()
    return reachable_pairs(selfmodel, retarget, train.commands, disp)


def run_inverse(args) -> int:
    from services.inverse.config import InverseTrainConfig
    from services.inverse.plots import plot_curve
    from services.inverse.retarget import Retargeter
    from services.inverse.selfmodel import SelfModel
    from services.inverse.solvers import train_inverse
    from shared.config import load_config, parse_sets
    from shared.robot_spec import load_spec
    from shared.virtual_face import default_rig

    spec = load_spec(args.robot)
    cfg = load_config(InverseTrainConfig, overrides=parse_sets(args.set))
    sm_path = _selfmodel_path(args, spec)
    out = args.out or model_path(spec.robot_id, "inverse")
    selfmodel, sm_meta = SelfModel.load(sm_path, spec)
    retarget = Retargeter(default_rig(), selfmodel.neutral_mm.numpy(), cfg.gain)
    reachable = _reachable(args, spec, selfmodel, sm_meta, retarget)
    net, report = train_inverse(selfmodel, retarget, spec, spec.start_norm(spec.expression_ids),
                                cfg, progress=not args.no_progress,
                                device=getattr(args, "device", "auto"), reachable=reachable,
                                reachable_share=getattr(args, "reachable_share", REACHABLE_SHARE))
    meta = {"spec_hash": spec.spec_hash, "robot_id": spec.robot_id,
            "selfmodel": str(sm_path), "selfmodel_heldout_mm": sm_meta.get("heldout_mm"),
            "gain": cfg.gain, "report": report}
    run_dir = _run_dir(args.runs, "inverse")
    net.save(out, meta)
    net.save(run_dir / "inverse.pt", meta)
    (run_dir / "report.json").write_text(json.dumps(report, indent=2, default=str))
    plot_curve(report["curve"]["step"], {"training L1 (mm)": report["curve"]["l1_mm"]},
               "step", run_dir / "loss.png", "inverse network through the frozen self-model")
    print(f"checkpoint {out}; report and plots in {run_dir}")
    print(json.dumps({"final_l1_mm": report["final_l1_mm"],
                      "train_seconds": report["train_seconds"]}))
    return 0


# -- both, as shipped --------------------------------------------------------------------------

def add_defaults_args(p) -> None:
    p.add_argument("--data", type=Path, default=None, help=DATA_HELP)
    p.add_argument("--robot", default=None, help="robot spec TOML (default: the 33-motor head)")
    p.add_argument("--models", type=Path, default=None,
                   help="folder for both checkpoints (default models/<robot id>/)")
    p.add_argument("--runs", type=Path, default=REPO / "runs", help="where reports go")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_device_argument(p)


def run_defaults(args) -> int:
    """The shipped checkpoints: the self-model, then the inverse network through it."""
    import argparse

    from shared.robot_spec import load_spec

    robot_id = load_spec(args.robot).robot_id
    sm, inv = ((args.models / f"{name}.pt") if args.models else model_path(robot_id, name)
               for name in ("selfmodel", "inverse"))
    common = {"robot": args.robot, "runs": args.runs, "no_progress": args.no_progress,
              "device": args.device, "data": args.data}
    run_selfmodel(argparse.Namespace(out=sm, set=list(SHIPPED_SELFMODEL), **common))
    return run_inverse(argparse.Namespace(selfmodel=sm, out=inv, set=list(SHIPPED_INVERSE),
                                          reachable_share=REACHABLE_SHARE, **common))


# -- eval -------------------------------------------------------------------------------------

def add_eval_selfmodel_args(p) -> None:
    p.add_argument("--data", type=Path, default=None, help=DATA_HELP)
    p.add_argument("--selfmodel", type=Path, default=None,
                   help="self-model checkpoint (default models/<robot id>/selfmodel.pt)")
    p.add_argument("--robot", default=None, help="robot spec TOML (default: the 33-motor head)")
    p.add_argument("--holdout", type=float, default=None,
                   help="evaluate on the held-out split the model was trained with (default: the "
                        "checkpoint's own holdout and seed); 0 = the whole dataset")


def run_eval_selfmodel(args) -> int:
    from services.inverse.selfmodel import SelfModel, evaluate
    from shared.babble_dataset import BabbleDataset
    from shared.robot_spec import load_spec

    spec = load_spec(args.robot)
    model, meta = SelfModel.load(_selfmodel_path(args, spec), spec)
    ds = BabbleDataset.load(dataset_for(spec, args.data), expect_spec_hash=spec.spec_hash).valid()
    cfg = meta.get("report", {}).get("config", {})
    holdout = cfg.get("holdout", 0.1) if args.holdout is None else args.holdout
    held = ds if holdout == 0 else ds.split(holdout, cfg.get("seed", 0))[1]
    err = evaluate(model, held)
    print(json.dumps({"selfmodel_mm": err["all"], "regions_mm": err, "n": len(held)}))
    return 0


TRAIN = {
    "selfmodel": ("train the self-model (commands -> landmarks) on a babbling dataset",
                  add_selfmodel_args, run_selfmodel),
    "inverse": ("train the amortized inverse network through the frozen self-model",
                add_inverse_args, run_inverse),
    "inverse-defaults": ("remake a head's models/<robot id>/ checkpoints (self-model, then the "
                         "inverse network) from its default dataset", add_defaults_args,
                         run_defaults),
}
EVAL = {
    "selfmodel": ("held-out landmark error (mm) of a self-model on a babbling dataset",
                  add_eval_selfmodel_args, run_eval_selfmodel),
}
