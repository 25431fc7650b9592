"""`morpheus bench inverse`: solver speed on this machine and the achieved error on the twin.

1. selfmodel_mm: the self-model's held-out error (mean L2 over landmarks, mm) on its dataset split.
2. ms per frame, one frame at a time as the service runs them, over a blendshape sequence (smooth
   random trajectories at 30 fps): (a) descent, (b) amortized, (b) + refine.
3. Closed loop on the twin: held-out reachable targets (landmarks the twin produced from known
   commands, as MediaPipe saw them) are solved, the commands are sent to the twin's face and
   camera, MediaPipe observes the rendered frame, and the achieved error (mm, dataset calibration)
   is reported per region, with the rest pose as the do-nothing baseline. (a) descends straight onto the landmarks; (b) gets the blendshape
   coefficients that best explain the target (bounded least squares on the retargeted rig), and
   (b) + refine then descends a few steps onto the landmarks.

The twin is used here, by the benchmark only; the service never imports it.
The last line is one JSON object with exactly the keys of `KEYS`.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from services.inverse.config import MODELS_DIR
from services.inverse.train_cli import DEFAULT_DATA

KEYS = ("selfmodel_mm", "ms_per_frame_opt", "ms_per_frame_amortized", "ms_per_frame_refined",
        "achieved_mm_opt", "achieved_mm_amortized", "achieved_mm_refined")
SOLVER_KEYS = {"optimize": "opt", "amortized": "amortized", "refined": "refined"}


def add_arguments(p) -> None:
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="babbling dataset (.npz)")
    p.add_argument("--selfmodel", type=Path, default=MODELS_DIR / "selfmodel.pt")
    p.add_argument("--inverse", type=Path, default=MODELS_DIR / "inverse.pt")
    p.add_argument("--robot", default=None, help="robot spec TOML (default: the 33-motor head)")
    p.add_argument("--frames", type=int, default=300, help="frames timed per solver")
    p.add_argument("--targets", type=int, default=40, help="closed-loop held-out targets")
    p.add_argument("--twin-seed", type=int, default=0, help="seed of the twin head that babbled")
    p.add_argument("--static", action="store_true",
                   help="observe with MediaPipe's per-image detection instead of its tracker")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="inverse service setting (steps, lr, smooth, refine_steps, ...)")
    p.add_argument("--out", type=Path, default=None, help="also write the report JSON here")


def blendshape_sequence(n: int, seed: int = 0, fps: float = 30.0) -> np.ndarray:
    """(n, 33) smooth, sparse coefficient trajectories: each shape a sum of slow sinusoids,
    rectified (most shapes are off most of the time, as in speech)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)[:, None] / fps
    freq = rng.uniform(0.2, 2.0, (3, 33))
    phase = rng.uniform(0, 2 * np.pi, (3, 33))
    amp = rng.uniform(0.2, 0.6, (3, 33))
    x = sum(amp[k] * np.sin(2 * np.pi * freq[k] * t + phase[k]) for k in range(3))
    return np.clip(x - 0.3, 0.0, 1.0).astype(np.float32)


def time_solvers(core, frames: np.ndarray) -> dict[str, dict[str, float]]:
    out = {}
    for solver in ("optimize", "amortized", "refined"):
        core.reset()
        ms = []
        for c in frames:
            t = time.perf_counter()
            core.solve(c, solver)
            ms.append((time.perf_counter() - t) * 1e3)
        ms = np.array(ms)
        out[solver] = {"mean": float(ms.mean()), "median": float(np.median(ms)),
                       "p99": float(np.percentile(ms, 99))}
    return out


class TwinObserver:
    """Commands -> the twin's rendered face -> MediaPipe landmarks in mm (dataset frame)."""

    def __init__(self, spec, identity: str, seed: int, size: int, mm_per_px: float,
                 tracking: bool = True):
        from services.vision.core import FaceMeshDetector
        from twin.face import TwinFace

        self.spec = spec
        self.face = TwinFace(spec, identity=identity, seed=seed, size=size)
        # Tracking mode, as the babbling camera ran: measured here, MediaPipe's tracker puts the
        # same frame ~1 mm (jaw 1.6 mm) away from a fresh detection, so targets, data and
        # observations must all come through the same mode.
        self.detector = FaceMeshDetector(static_image_mode=not tracking)
        self.mm_per_px = mm_per_px
        self.cols = [spec.motor_ids.index(i) for i in spec.expression_ids]

    def observe_mm(self, u: np.ndarray) -> np.ndarray | None:
        raw = self.face.rest_raw.copy()
        raw[self.cols] = self.spec.to_raw(self.spec.expression_ids, u)
        det = self.detector.detect(self.face.render(raw))
        return det.xy_px.astype(np.float64) * self.mm_per_px if det.face_present else None

    def close(self) -> None:
        self.detector.close()


def closed_loop(core, held, observer, n_targets: int, seed: int = 0) -> dict:
    """Per solver: mean achieved error per region over held-out reachable targets (mm)."""
    from tqdm import tqdm

    from shared.face_regions import region_errors_mm

    rng = np.random.default_rng(seed)
    pick = rng.choice(len(held), size=min(n_targets, len(held)), replace=False)
    neutral = core.selfmodel.neutral_mm.numpy().astype(np.float64)
    u_rest = core.u_neutral[0].numpy()
    rows = {k: [] for k in ("optimize", "amortized", "refined", "rest_pose")}
    missed = {k: 0 for k in rows}
    for i in tqdm(pick, desc="closed loop", unit="target"):
        # The target: the twin at held-out commands, as MediaPipe sees it through the same
        # render path as the solutions (the dataset's own frames were taken while servos settled).
        target = observer.observe_mm(held.commands[i])
        if target is None:
            continue
        disp = target - neutral
        c = core.retarget.fit_coeffs(disp)
        core.reset()
        sol = {"optimize": core.solve_target(disp, init=u_rest),
               "amortized": core.amortized(c)}
        sol["refined"] = core.solve_target(disp, init=sol["amortized"],
                                           steps=core.cfg.refine_steps)
        sol["rest_pose"] = u_rest  # the ceiling: doing nothing
        for k, u in sol.items():
            seen = observer.observe_mm(np.clip(u, 0, 1))
            if seen is None:
                missed[k] += 1
                continue
            rows[k].append(region_errors_mm(seen, target))
    out = {}
    for k, errs in rows.items():
        out[k] = {r: float(np.mean([e[r] for e in errs])) for r in errs[0]} if errs else {}
        out[k]["no_face"] = missed[k]
    return out


def run(args) -> int:
    import torch

    from shared.babble_dataset import BabbleDataset
    from shared.config import load_config, parse_sets
    from shared.robot_spec import load_spec
    from services.inverse.config import InverseConfig
    from services.inverse.core import InverseCore
    from services.inverse.selfmodel import SelfModel, evaluate
    from services.inverse.solvers import InverseNet

    torch.set_num_threads(1)
    spec = load_spec(args.robot)
    overrides = {"selfmodel": str(args.selfmodel), "inverse": str(args.inverse),
                 **parse_sets(args.set)}
    cfg = load_config(InverseConfig, overrides=overrides)
    selfmodel, sm_meta = SelfModel.load(cfg.selfmodel, spec)
    net, _ = InverseNet.load(cfg.inverse, spec)
    core = InverseCore(spec, selfmodel, net, cfg)
    ds = BabbleDataset.load(args.data, expect_spec_hash=spec.spec_hash).valid()
    tcfg = sm_meta.get("report", {}).get("config", {})
    held = ds.split(tcfg.get("holdout", 0.1), tcfg.get("seed", 0))[1]
    selfmodel_err = evaluate(selfmodel, held)
    print(f"self-model held-out error on {len(held)} samples (mm): "
          f"{json.dumps({k: round(v, 3) for k, v in selfmodel_err.items()})}")

    core.warm_up()
    timing = time_solvers(core, blendshape_sequence(args.frames))
    for k, v in timing.items():
        print(f"{k:10s} ms/frame mean {v['mean']:.3f}  median {v['median']:.3f}  "
              f"p99 {v['p99']:.3f}")
    print(f"ratio (a)/(b) = {timing['optimize']['mean'] / timing['amortized']['mean']:.1f}")

    observer = TwinObserver(spec, ds.meta.get("identity", "hopper"), args.twin_seed,
                            int(ds.image_size[0]), ds.mm_per_px, tracking=not args.static)
    try:
        loop = closed_loop(core, held, observer, args.targets)
    finally:
        observer.close()
    for k, v in loop.items():
        print(f"closed loop {k:14s} " + "  ".join(f"{r} {e:.3f}" for r, e in v.items()
                                                   if r != "no_face")
              + f"  (no face: {v['no_face']})")
    report = {"selfmodel_mm": selfmodel_err["all"],
              **{f"ms_per_frame_{SOLVER_KEYS[k]}": timing[k]["mean"] for k in SOLVER_KEYS},
              **{f"achieved_mm_{SOLVER_KEYS[k]}": loop[k].get("all", float("nan"))
                 for k in SOLVER_KEYS}}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"figures": report, "timing": timing,
                                        "closed_loop": loop, "selfmodel": selfmodel_err,
                                        "config": {k: str(v) for k, v in cfg.__dict__.items()}},
                                       indent=2))
    print(json.dumps({k: report[k] for k in KEYS}))
    return 0
