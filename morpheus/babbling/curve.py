"""`morpheus eval babbling`: the learning curve, held-out landmark error (mm) against samples,
for random and for active babbling, on datasets collected through the real services.

Random: seeded random subsets of a random-plan dataset (a random subset of a random plan is a
random plan of that size). Active: the active dataset as it stood after each round (its meta
records the batch sizes), i.e. what active babbling had at that count. Every model is trained
the same way (morpheus.babbling.training: `train_selfmodel` with at least `--min-steps` steps)
and evaluated on the same held-out dataset, which neither trained on (collect it with another
seed). The last line is one JSON object: random_mm and active_mm ({samples: mm}),
active_samples_to_match_random_<N> (the fewest active samples whose error is at most random's
at its largest count N; null if none)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def add_arguments(p) -> None:
    p.add_argument("--robot", default=None, help="robot spec (default: the shipped head)")
    p.add_argument("--heldout", required=True, help="held-out dataset (random plan, own seed)")
    p.add_argument("--random", required=True, help="random-plan dataset (`morpheus babble`)")
    p.add_argument("--active", required=True, help="active dataset (`morpheus babble --active`)")
    p.add_argument("--counts", default="250,500,1000,2000,5000",
                   help="random sample counts (those above the dataset's size are left out)")
    p.add_argument("--min-steps", type=int, default=1500, help="gradient steps per model, "
                                                              "at least (default 1500)")
    p.add_argument("--plot", default="docs/babbling.png", help="picture of the curve ('' none)")


def random_subset(ds, n: int, seed: int = 0):
    """`n` samples at random, the first neutral always among them (the calibration needs one)."""
    idx = np.random.default_rng(seed).permutation(len(ds))[:n]
    neutral = np.flatnonzero(ds.kinds == "neutral")
    if not np.isin(neutral, idx).any():
        idx[-1] = neutral[0]
    return ds.subset(np.sort(idx))


def round_ends(ds) -> list[int]:
    """Sample counts at which an active run's rounds ended."""
    return [int(c) for c in np.cumsum(ds.meta.get("batches") or [len(ds)])]


def fewest_to_match(active_mm: dict[int, float], target_mm: float) -> int | None:
    hits = [n for n, e in sorted(active_mm.items()) if e <= target_mm]
    return hits[0] if hits else None


def run(args) -> int:
    import torch

    from morpheus.babbling.training import fit
    from services.inverse.config import SelfModelTrainConfig
    from services.inverse.selfmodel import evaluate
    from shared.babble_dataset import BabbleDataset
    from shared.robot_spec import load_spec

    torch.set_num_threads(1)
    spec = load_spec(args.robot)
    load = lambda p: BabbleDataset.load(p, expect_spec_hash=spec.spec_hash)  # noqa: E731
    held, rnd, act = load(args.heldout), load(args.random), load(args.active)
    cfg = SelfModelTrainConfig()

    def heldout_mm(ds) -> float:
        model, _ = fit(ds, spec, cfg, args.min_steps)
        return round(float(evaluate(model, held.valid())["all"]), 4)

    counts = [int(c) for c in args.counts.split(",") if int(c) <= len(rnd)]
    random_mm = {}
    for n in counts:
        random_mm[n] = heldout_mm(random_subset(rnd, n))
        print(f"babbling: random {n}: {random_mm[n]:.3f} mm held-out", flush=True)
    active_mm = {}
    for n in round_ends(act):
        active_mm[n] = heldout_mm(act.subset(np.arange(n)))
        print(f"babbling: active {n}: {active_mm[n]:.3f} mm held-out", flush=True)
    top = max(random_mm)
    result = {"random_mm": {str(k): v for k, v in random_mm.items()},
              "active_mm": {str(k): v for k, v in active_mm.items()},
              f"active_samples_to_match_random_{top}": fewest_to_match(active_mm, random_mm[top]),
              "n_heldout": len(held.valid()), "min_steps": args.min_steps,
              "datasets": {"heldout": args.heldout, "random": args.random, "active": args.active},
              "metric": "mean L2 over landmarks, mm, on the held-out dataset"}
    if args.plot:
        plot(Path(args.plot), random_mm, active_mm)
        result["plot"] = args.plot
    print(json.dumps(result))
    return 0


def plot(path: Path, random_mm: dict[int, float], active_mm: dict[int, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for name, d, style in (("random plan", random_mm, "o-"), ("active", active_mm, "s-")):
        ax.plot(list(d), list(d.values()), style, label=name)
    ax.set_xscale("log")
    counts = sorted({*random_mm, *active_mm})
    ax.set_xticks(counts, [f"{c:,}" for c in counts])  # the counts measured, not 10^k labels
    ax.minorticks_off()
    ax.set_xlabel("babbling samples")
    ax.set_ylabel("held-out landmark error (mm)")
    ax.set_title("Self-model learning curve, twin through the services")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


EVAL = {"babbling": ("held-out self-model error vs babbling samples, random against active",
                     add_arguments, run)}
