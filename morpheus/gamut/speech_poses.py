"""Babble where speech goes: the poses the inverse asked for during recorded performances, seen
through the services like any babbling pose, and a self-model + inverse pair trained with them.

The random babbling plan moves a few motors (half its poses at most 6) or all of them far (0.41
from rest); speech moves ~21 of the 26 motors a little at once (0.11 from rest), which the plan
never makes, and there the shipped self-model's cubic path interpolates badly (on the twin, the
mouth is seen 1.17 mm from its prediction at the network's speech commands against 0.63 mm on
held-out babbling poses; models/morpheus/README.md). An experiment, not the shipped recipe:

    # the poses: motor frames of recorded sessions (e.g. two `morpheus eval loop` runs), a
    # jittered copy of some, and neutral repeats, babbled on a running head:
    morpheus up twin actuation vision --args twin="--set ports_file=/tmp/t/ports.toml" \
        --args actuation="--config /tmp/t/ports.toml" &
    python -m morpheus.gamut.speech_poses collect --sessions out/eval-loop/session.mcap \
        --out data/babble/speech-poses.npz
    # the pair: the shipped recipe on the default dataset's training split + those poses
    # (the default dataset's held-out split stays out, and is what heldout_mm reports):
    python -m morpheus.gamut.speech_poses train --extra data/babble/speech-poses.npz --out DIR
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

NEUTRAL_KIND = "neutral"


def session_commands(paths: list[Path], spec) -> np.ndarray:
    """(N, M) every motor frame the recordings hold, columns in spec.expression_ids order."""
    from morpheus.perform.session import load_session

    rows = []
    for path in paths:
        for x in load_session(path, spec.robot_id).motors:
            ids = [int(i) for i in x.msg.motor_ids]
            rows.append(np.asarray(x.msg.targets, np.float64)[[ids.index(i)
                                                                for i in spec.expression_ids]])
    if not rows:
        raise ValueError(f"no motor frames in {', '.join(map(str, paths))}: record a performance "
                         f"first (`morpheus eval loop` writes session.mcap)")
    return np.stack(rows)


def speech_plan(spec, commands: np.ndarray, poses: int = 600, jitter: int = 200,
                jitter_sd: float = 0.04, neutral: int = 30, seed: int = 7):
    """A babbling plan: `neutral` repeats of the start pose first (the session's own rest, which
    every sample is measured from), then `poses` of the recorded commands and `jitter` of them
    with Gaussian noise (sd `jitter_sd`, clipped to [0, 1]), shuffled."""
    from services.babble.plan import BabblePlan

    rng = np.random.default_rng(seed)
    commands = np.asarray(commands, np.float64)
    on = commands[rng.choice(len(commands), min(poses, len(commands)), replace=False)]
    jit = np.clip(on[rng.choice(len(on), min(jitter, len(on)), replace=len(on) < jitter)]
                  + rng.normal(0.0, jitter_sd, (min(jitter, len(on)), commands.shape[1])), 0, 1)
    rest = np.tile(spec.start_norm(spec.expression_ids), (neutral, 1))
    body = np.concatenate([on, jit])
    kinds = np.array(["speech"] * len(on) + ["speech-jitter"] * len(jit))
    order = rng.permutation(len(body))
    return BabblePlan(tuple(spec.expression_ids), np.concatenate([rest, body[order]]),
                      np.concatenate([[NEUTRAL_KIND] * neutral, kinds[order]]), seed)


def augmented(base, extras, holdout: float = 0.1, seed: int = 0):
    """(training set, held-out set): `base`'s training split (as `train_selfmodel` splits it)
    plus the non-neutral samples of each of `extras`, their landmarks
    moved by the difference of the two sessions' neutral faces (each sample is a displacement
    from its own session's rest); `base`'s held-out split is kept out."""
    from shared.babble_dataset import BabbleDataset

    base = base.valid()
    train, held = base.split(holdout, seed)
    parts = [(train.commands, train.landmarks_px, train.landmarks_z, train.face_present,
              train.kinds)]
    for extra in extras:
        if extra.spec_hash != base.spec_hash or tuple(extra.motor_ids) != tuple(base.motor_ids):
            raise ValueError("the extra poses were babbled on another head: babble them on "
                             "this one")
        extra = extra.valid()
        shift = base.neutral_px() - extra.neutral_px()  # (468, 2) px
        ex = extra.subset(np.flatnonzero(extra.kinds != NEUTRAL_KIND))
        parts.append((ex.commands, ex.landmarks_px + shift, ex.landmarks_z, ex.face_present,
                      ex.kinds))
    cols = [np.concatenate(c) for c in zip(*parts)]
    joined = BabbleDataset(base.motor_ids, *cols, base.mm_per_px, base.image_size, base.robot_id,
                           base.spec_hash, base.seed,
                           {**base.meta, "extra_poses": len(cols[0]) - len(train.commands)})
    return joined, held


def collect(args) -> int:
    from services.babble import cli as babble_cli
    from services.babble.source import FixedPlanSource
    from shared.robot_spec import load_spec

    spec = load_spec(args.robot)
    plan = speech_plan(spec, session_commands(args.sessions, spec), args.poses, args.jitter,
                       neutral=args.neutral, seed=args.seed)
    p = argparse.ArgumentParser()
    babble_cli.add_arguments(p)
    bargs = p.parse_args(["--samples", str(len(plan)), "--out", str(args.out), "--no-progress"]
                         + (["--connect", args.connect] if args.connect else [])
                         + (["--robot", args.robot] if args.robot else []))
    return babble_cli.collect(bargs, spec, FixedPlanSource(plan, 200),
                              meta={"plan": "speech poses", "sessions": list(map(str,
                                                                                   args.sessions))})


def train(args) -> int:
    import torch

    from services.inverse.config import InverseTrainConfig, SelfModelTrainConfig
    from services.inverse.retarget import Retargeter
    from services.inverse.selfmodel import RIDGE, checkpoint_meta, evaluate, train_selfmodel
    from services.inverse.solvers import reachable_pairs, train_inverse
    from shared.babble_dataset import BabbleDataset
    from shared.checkpoints import dataset_for
    from shared.config import load_config, parse_sets
    from shared.robot_spec import load_spec
    from shared.virtual_face import default_rig

    torch.set_num_threads(1)
    spec = load_spec(args.robot)
    data = dataset_for(spec, None)
    base = BabbleDataset.load(data, expect_spec_hash=spec.spec_hash)
    extras = [BabbleDataset.load(x, expect_spec_hash=spec.spec_hash) for x in args.extra]
    joined, held = augmented(base, extras)
    # the shipped recipe (train_cli.SHIPPED_SELFMODEL: 40 epochs); its own split of `joined`
    # picks the epoch, `held` (never trained on) is what is reported
    # as the shipped pair was made (no kernel path: train_cli.SHIPPED_SELFMODEL says why)
    cfg = SelfModelTrainConfig(epochs=40, holdout=0.05, ridge=RIDGE, kernel_centres=0)
    sm, rep = train_selfmodel(joined, spec, cfg, progress=False)
    rep["heldout_mm"] = evaluate(sm, held)
    args.out.mkdir(parents=True, exist_ok=True)
    sm.save(args.out / "selfmodel.pt", checkpoint_meta(spec, joined, rep,
                                                         " + ".join(map(str, [data, *args.extra]))))
    rt = Retargeter(default_rig(), sm.neutral_mm.numpy())
    tr = joined.split(cfg.holdout, cfg.seed)[0]  # the self-model's training rows
    reach = reachable_pairs(sm, rt, tr.commands, tr.landmarks_mm - sm.neutral_mm.numpy())
    icfg = load_config(InverseTrainConfig, overrides=parse_sets(args.set))
    net, irep = train_inverse(sm, rt, spec, spec.start_norm(spec.expression_ids), icfg,
                              progress=False, reachable=reach,
                              reachable_share=args.reachable_share)
    net.save(args.out / "inverse.pt", {"spec_hash": spec.spec_hash, "robot_id": spec.robot_id,
                                       "selfmodel": str(args.out / "selfmodel.pt"),
                                       "selfmodel_heldout_mm": rep["heldout_mm"]["all"],
                                       "gain": 1.0, "report": irep})
    print(json.dumps({"heldout_mm": rep["heldout_mm"], "extra_poses": joined.meta["extra_poses"],
                      "inverse_final_l1_mm": irep["final_l1_mm"]}))
    return 0


def main(argv: list[str] | None = None) -> int:
    from services.inverse.train_cli import REACHABLE_SHARE

    p = argparse.ArgumentParser(prog="python -m morpheus.gamut.speech_poses",
                                description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    c = sub.add_parser("collect", help="babble the recorded speech poses on a running head")
    c.add_argument("--sessions", type=Path, nargs="+", required=True, help="session.mcap files")
    c.add_argument("--out", type=Path, required=True, help="dataset (.npz)")
    c.add_argument("--poses", type=int, default=600, help="recorded poses (600)")
    c.add_argument("--jitter", type=int, default=200, help="jittered copies (200)")
    c.add_argument("--neutral", type=int, default=30, help="neutral repeats first (30)")
    c.add_argument("--seed", type=int, default=7)
    c.add_argument("--connect", default=None, help="the head's router (default the local one)")
    c.add_argument("--robot", default=None, help="robot spec TOML")
    t = sub.add_parser("train", help="the shipped recipe with the speech poses added")
    t.add_argument("--extra", type=Path, nargs="+", required=True,
                   help="the collected speech poses (.npz; several: each against its own rest)")
    t.add_argument("--out", type=Path, required=True, help="folder for selfmodel.pt, inverse.pt")
    t.add_argument("--robot", default=None, help="robot spec TOML")
    t.add_argument("--reachable-share", type=float, default=REACHABLE_SHARE,
                   help=f"share of each inverse batch asking for poses the head made "
                        f"({REACHABLE_SHARE})")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="inverse training setting (InverseTrainConfig: steps, imagined_poses, "
                        "imagined_share, ...)")
    args = p.parse_args(argv)
    return collect(args) if args.what == "collect" else train(args)


if __name__ == "__main__":
    sys.exit(main())
