"""The self-model: normalized expression-motor commands -> the head's landmarks, in millimetres.

One network per face group of the robot spec (`[groups]`: upper = brows and eyelids, lower = mouth,
jaw, nose and cheeks), each predicting only its own landmarks, as in the paper. The landmark
partition follows shared.face_regions (upper = eyes, brows, forehead; lower = mouth, jaw, nose,
cheeks); the leftover "other" landmarks go to the group whose motors explain more of their movement
in the babbling data (a linear fit per group). A spec without groups gets one network.

Which motors a group's network sees is measured, not assumed (`choose_inputs`): the paper gives each
group only its own motors, but MediaPipe's mesh is one regressor over the whole face, so on the twin
a brow raise moves the mouth landmarks it reports and a jaw drop the brows. A cubic least-squares
fit on a split of the training data decides: on morpheus-33-5000 the upper landmarks' error fell
from 0.77 to 0.44 mm with every motor as input, the lower's from 0.72 to 0.50, so both groups see
all 26 motors there; a head (or the tests' geometric face) without that coupling keeps its own.

Each group network is a cubic polynomial in its commands (every x_i, x_i x_j and x_i^3; a linear
layer over those features, initialised by ridge regression), a kernel path over what the
polynomial leaves (`KernelPath`: Gaussian kernel ridge regression on 1,500 of the training poses,
fitted in closed form, then fixed), and an MLP that learns what both miss (its last layer starts
at zero, so training starts from the closed-form fit). Measured on morpheus-33-5000 (held-out
mm): plain MLPs 0.689, cubic ridge alone 0.483, cubic + MLP 0.479; on the 5,000 random poses of
23 Dec (runs/babble-full, its own 500 held out): cubic + MLP 0.426, with the kernel path 0.342.

Outputs are 2-D displacements from the head's own neutral (the mean of the dataset's neutral
repeats), image axes (x right, y down), millimetres via the dataset's calibration.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.inverse.config import SelfModelTrainConfig
from shared.babble_dataset import BabbleDataset
from shared.checkpoints import load_checkpoint as shared_load_checkpoint
from shared.checkpoints import robot_flag
from shared.face_regions import LOWER_FACE, UPPER_FACE, region_errors_mm
from shared.messages import NUM_LANDMARKS
from shared.robot_spec import RobotSpec

CHECKPOINT_KIND = "morpheus-selfmodel"
CHECKPOINT_VERSION = 1
POLY_DEGREE = 3  # the polynomial path's degree (0: none, the first shipped format)
RIDGE = 0.1  # the cubic fits' ridge weight before it was chosen (features are O(1)); the shipped
# pair pins it, and a single group (no input choice) falls back to it
# Ridge weights tried where the config leaves `ridge` unset: per group and input set, the one
# whose fit predicts choose_inputs' held-out fifth best. The cubic path of all 26 commands has
# 403 features; with 1,000 babbling samples RIDGE over-fits it (held-out fifth 0.90 / 1.09 mm
# against 0.81 / 0.89 on the group's own motors), so the groups were denied the other motors and
# the self-model scored 0.679 mm; with the weight chosen, 0.61 / 0.70 and every motor
# (docs/babbling.md, run 4). At 5,000 samples the choice changes nothing that matters.
RIDGE_CHOICES = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
INPUT_GAIN = 0.02  # all motors as a group's inputs only when that cuts the fit's error by 2 %


class CheckpointError(ValueError):
    pass


def mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    d = n_in
    for _ in range(layers):
        mods += [nn.Linear(d, hidden), nn.SiLU()]
        d = hidden
    mods.append(nn.Linear(d, n_out))
    return nn.Sequential(*mods)


def poly_index(d: int) -> tuple[torch.Tensor, torch.Tensor]:
    i, j = torch.triu_indices(d, d)
    return i, j


class KernelPath(nn.Module):
    """x (B, d) -> (B, n_out): sum_k alpha_k exp(-|x - c_k|^2 / 2 l^2) over m centres, fitted
    in closed form (kernel ridge regression, subset of regressors) to what the polynomial leaves.

    Why: the cubic path cannot follow MediaPipe's response where several motors act at once (its
    crop and its mesh prior couple distant landmarks), and an MLP trained on 5,000 samples did
    not either (the two together: 0.479 mm held-out, the cubic alone 0.483). A kernel fit of the
    cubic's residual did: on the 5,000 random babbling poses of 23 Dec (runs/babble-full), held
    out 0.428 -> 0.341 mm with 1,500 centres, 0.328 with all 5,000, 0.352 with 800. Fixed
    (buffers), so training moves only the polynomial and the MLP around it."""

    def __init__(self, d: int, n_out: int, centres: int):
        super().__init__()
        self.register_buffer("centres", torch.zeros(centres, d))
        self.register_buffer("alpha", torch.zeros(centres, n_out))
        self.register_buffer("scale", torch.zeros(()))  # 1 / (2 l^2)

    def basis(self, x: torch.Tensor) -> torch.Tensor:
        d2 = (x.pow(2).sum(1, keepdim=True) + self.centres.pow(2).sum(1)[None]
              - 2.0 * x @ self.centres.T).clamp_min(0.0)
        return torch.exp(-d2 * self.scale)  # (B, m)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.basis(x) @ self.alpha

    @torch.no_grad()
    def fit(self, x: torch.Tensor, r: torch.Tensor, lengthscale: float, ridge: float,
            centres: torch.Tensor) -> None:
        """Least squares of r (N, n_out) on the basis at `centres` (m, d) of x (N, d), with the
        kernel's own norm as the penalty: (K_nm' K_nm + ridge K_mm) alpha = K_nm' r."""
        self.centres.copy_(centres)
        self.scale.fill_(0.5 / lengthscale ** 2)
        k_nm = self.basis(x).double()
        k_mm = self.basis(centres).double()
        m = len(centres)
        a = k_nm.T @ k_nm + ridge * k_mm + 1e-8 * m * torch.eye(m, dtype=k_nm.dtype)
        self.alpha.copy_(torch.linalg.solve(a, k_nm.T @ r.double()).float())


class PolyMLP(nn.Module):
    """x (B, d) in [-1, 1] -> (B, n_out): linear over [x, x_i x_j (i <= j), x^3] plus an MLP,
    and with `kernel` centres a KernelPath over what the polynomial leaves."""

    def __init__(self, d: int, n_out: int, hidden: int, layers: int, kernel: int = 0):
        super().__init__()
        i, j = poly_index(d)
        self.register_buffer("pi", i)
        self.register_buffer("pj", j)
        self.poly = nn.Linear(2 * d + len(i), n_out)
        self.kernel = KernelPath(d, n_out, kernel) if kernel else None
        self.mlp = mlp(d, n_out, hidden, layers)
        nn.init.zeros_(self.mlp[-1].weight)  # starts as the polynomial alone
        nn.init.zeros_(self.mlp[-1].bias)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, x[:, self.pi] * x[:, self.pj], x ** 3], dim=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.poly(self.features(x)) + self.mlp(x)
        return y if self.kernel is None else y + self.kernel(x)

    @torch.no_grad()
    def fit_poly(self, x: torch.Tensor, y: torch.Tensor, ridge: float = RIDGE) -> None:
        """Ridge regression of y (N, n_out) on the features of x (N, d): the polynomial's start."""
        f = self.features(x).double()
        f = torch.cat([f, f.new_ones(len(f), 1)], dim=1)
        reg = ridge * torch.eye(f.shape[1], dtype=f.dtype, device=f.device)
        reg[-1, -1] = 0.0  # the bias is not shrunk
        w = torch.linalg.solve(f.T @ f + reg, f.T @ y.double())
        self.poly.weight.copy_(w[:-1].T.float())
        self.poly.bias.copy_(w[-1].float())


class SelfModel(nn.Module):
    """`forward(u)`: (B, M) commands in [0, 1] -> (B, 468, 2) mm displacement from the neutral."""

    def __init__(self, motor_ids: tuple[int, ...], groups: dict[str, dict], hidden: int,
                 layers: int, neutral_mm: np.ndarray, mm_per_px: float, poly: int = 0,
                 kernel: int = 0):
        super().__init__()
        self.motor_ids = tuple(int(i) for i in motor_ids)
        self.groups = {g: {"cols": tuple(int(c) for c in v["cols"]),
                           "landmarks": tuple(int(i) for i in v["landmarks"])}
                       for g, v in groups.items()}
        self.hidden, self.layers, self.mm_per_px = hidden, layers, float(mm_per_px)
        if poly not in (0, POLY_DEGREE):
            raise CheckpointError(f"polynomial degree {poly} is not 0 or {POLY_DEGREE}")
        self.poly, self.kernel = int(poly), int(kernel)
        if self.kernel and not self.poly:
            raise CheckpointError("a kernel path needs the polynomial path (poly 3)")

        def net(d: int, n_out: int) -> nn.Module:
            if not self.poly:
                return mlp(d, n_out, hidden, layers)
            return PolyMLP(d, n_out, hidden, layers, self.kernel)

        self.nets = nn.ModuleDict({g: net(len(v["cols"]), 2 * len(v["landmarks"]))
                                   for g, v in self.groups.items()})
        for g, v in self.groups.items():
            self.register_buffer(f"cols_{g}", torch.tensor(v["cols"], dtype=torch.long))
            self.register_buffer(f"lm_{g}", torch.tensor(v["landmarks"], dtype=torch.long))
        self.register_buffer("neutral_mm", torch.as_tensor(np.asarray(neutral_mm),
                                                           dtype=torch.float32))  # (468, 2)

    @property
    def num_motors(self) -> int:
        return len(self.motor_ids)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        out = u.new_zeros(u.shape[0], NUM_LANDMARKS, 2)  # (B, 468, 2)
        x = (u - 0.5) * 2.0  # commands centred on the middle of their travel
        for g, net in self.nets.items():
            cols, lm = getattr(self, f"cols_{g}"), getattr(self, f"lm_{g}")
            out[:, lm] = net(x[:, cols]).view(u.shape[0], -1, 2)  # (B, L_g, 2)
        return out

    def landmarks_mm(self, u: torch.Tensor) -> torch.Tensor:
        return self.neutral_mm + self(u)

    # -- checkpoints ---------------------------------------------------------------------------
    def save(self, path: str | Path, meta: dict) -> Path:
        return save_checkpoint(path, CHECKPOINT_KIND, {
            "motor_ids": list(self.motor_ids), "groups": self.groups, "hidden": self.hidden,
            "layers": self.layers, "mm_per_px": self.mm_per_px, "poly": self.poly,
            "kernel": self.kernel},
            {k: v.cpu() for k, v in self.state_dict().items()}, meta)

    @classmethod
    def load(cls, path: str | Path, spec: RobotSpec | None = None) -> tuple["SelfModel", dict]:
        ck = load_checkpoint(path, CHECKPOINT_KIND, selfmodel_remedy(spec))
        a = ck["args"]
        model = cls(tuple(a["motor_ids"]), a["groups"], a["hidden"], a["layers"],
                    np.zeros((NUM_LANDMARKS, 2)), a["mm_per_px"], a.get("poly", 0),
                    a.get("kernel", 0))
        model.load_state_dict(ck["state"])
        model.eval()
        check_spec(ck["meta"], spec, path, model.motor_ids)
        return model, ck["meta"]


def save_checkpoint(path: str | Path, kind: str, args: dict, state: dict, meta: dict) -> Path:
    """A checkpoint that describes itself: kind, version, constructor args, weights, meta."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"kind": kind, "version": CHECKPOINT_VERSION, "args": args, "state": state,
                "meta": meta}, tmp)
    tmp.replace(path)  # never a half-written checkpoint under the real name
    return path


def selfmodel_remedy(spec: RobotSpec | None) -> str:
    """The commands that make a self-model for this head: babble on it, then train."""
    flag = robot_flag(spec)
    return f"morpheus babble{flag}` then `morpheus train selfmodel{flag}"


def load_checkpoint(path: str | Path, kind: str, remedy: str) -> dict:
    return shared_load_checkpoint(path, kind, CHECKPOINT_VERSION, remedy, CheckpointError)


def check_spec(meta: dict, spec: RobotSpec | None, path, motor_ids: tuple[int, ...]) -> None:
    if spec is None:
        return
    if tuple(spec.expression_ids) != tuple(motor_ids):
        raise CheckpointError(f"{path} drives motors {list(motor_ids)} but robot "
                              f"{spec.robot_id!r} ({spec.source}) has expression motors "
                              f"{list(spec.expression_ids)}: train for this head")
    if meta.get("spec_hash") and meta["spec_hash"] != spec.spec_hash:
        raise CheckpointError(f"{path} was trained for spec hash {meta['spec_hash']}, the head "
                              f"{spec.source} has {spec.spec_hash}: retrain for this head")


# -- groups ---------------------------------------------------------------------------------

def plan_groups(spec: RobotSpec, ds: BabbleDataset, disp_mm: np.ndarray) -> dict[str, dict]:
    """Motor columns and landmarks of each face group (see the module docstring)."""
    ids = [int(i) for i in ds.motor_ids]
    gnames = [g for g in ("upper", "lower") if g in spec.groups and spec.group_ids(g)]
    if len(gnames) < 2:
        return {"all": {"cols": tuple(range(len(ids))), "landmarks": tuple(range(NUM_LANDMARKS))}}
    cols = {g: tuple(ids.index(i) for i in spec.group_ids(g) if i in ids) for g in gnames}
    ungrouped = [k for k, i in enumerate(ids) if not any(k in c for c in cols.values())]
    if ungrouped:  # expression motors in no group: give them to the lower face, say so in meta
        cols["lower"] = tuple(sorted(cols["lower"] + tuple(ungrouped)))
    fixed = {"upper": set(UPPER_FACE), "lower": set(LOWER_FACE)}
    other = [i for i in range(NUM_LANDMARKS) if not any(i in s for s in fixed.values())]
    # Residual of a linear fit of each "other" landmark's motion on each group's commands.
    resid = {}
    y = disp_mm[:, other].reshape(len(disp_mm), -1)  # (N, 2 * L_other)
    for g in gnames:
        x = np.c_[ds.commands[:, list(cols[g])], np.ones(len(ds))]
        coef, *_ = np.linalg.lstsq(x, y, rcond=None)
        r = ((y - x @ coef) ** 2).reshape(len(ds), len(other), 2).sum(axis=(0, 2))
        resid[g] = r
    for j, i in enumerate(other):
        fixed[min(gnames, key=lambda g: resid[g][j])].add(i)
    return {g: {"cols": cols[g], "landmarks": tuple(sorted(fixed[g]))} for g in gnames}


def _cubic_fit_error(x: np.ndarray, y: np.ndarray, fit: np.ndarray,
                     ridge: float | None = None) -> tuple[float, float]:
    """(mean L2 in mm on the rows outside `fit`, ridge weight) of a cubic ridge fit of y (N, L, 2)
    on x (N, d); `ridge` None: the RIDGE_CHOICES weight with the lowest of those errors."""
    net = PolyMLP(x.shape[1], y.shape[1] * 2, 8, 1)
    xt = torch.as_tensor((x - 0.5) * 2.0, dtype=torch.float32)
    yt = torch.as_tensor(y.reshape(len(y), -1), dtype=torch.float32)
    best = (float("inf"), RIDGE)
    for r in (RIDGE_CHOICES if ridge is None else (ridge,)):
        net.fit_poly(xt[fit], yt[fit], r)
        with torch.no_grad():
            pred = net.poly(net.features(xt[~fit])).view(-1, y.shape[1], 2)
        err = float((pred - yt[~fit].view(-1, y.shape[1], 2)).norm(dim=-1).mean())
        best = min(best, (err, float(r)))
    return best


def choose_inputs(groups: dict[str, dict], commands: np.ndarray, disp_mm: np.ndarray,
                  seed: int = 0, ridge: float | None = None,
                  ) -> tuple[dict[str, dict], dict[str, dict]]:
    """Give a group every motor as input where a cubic fit of its landmarks on all motors beats
    the fit on its own motors by `INPUT_GAIN` on a fifth of the training rows (the module
    docstring says why), each fit with `ridge` (None: its best of RIDGE_CHOICES). Returns the
    groups and, per group, both errors (mm) and the ridge of the inputs chosen, for the report."""
    if len(groups) < 2:
        return groups, {}
    fit = np.random.default_rng(seed).random(len(commands)) >= 0.2
    every = tuple(range(commands.shape[1]))
    out, seen = {}, {}
    for g, v in groups.items():
        y = disp_mm[:, list(v["landmarks"])]
        own, own_ridge = _cubic_fit_error(commands[:, list(v["cols"])], y, fit, ridge)
        full, full_ridge = _cubic_fit_error(commands, y, fit, ridge)
        wide = full < (1 - INPUT_GAIN) * own
        out[g] = {**v, "cols": every if wide else v["cols"]}
        seen[g] = {"fit_own_mm": own, "fit_all_mm": full, "sees": "all" if wide else "own",
                   "ridge": full_ridge if wide else own_ridge}
    return out, seen


# Kernel path choices (x in [-1, 1] units), each group's pair chosen on a fifth of its training
# rows. On the 5,000 random poses of 23 Dec, both groups chose lengthscale 0.6 and ridge 0.1
# from (0.6, 0.8, 1.2) x (0.01, 0.03, 0.1), the grid's corner, so it reaches past it now.
KERNEL_LENGTHSCALES = (0.4, 0.6, 0.8, 1.2)
KERNEL_RIDGES = (0.03, 0.1, 0.3)


def fit_kernel(net: PolyMLP, x: torch.Tensor, y: torch.Tensor, seed: int = 0) -> dict:
    """Fit `net`'s kernel path to what its polynomial path leaves of y (N, n_out): the centres a
    seeded draw of the rows, lengthscale and ridge those whose fit on four fifths of the rows
    predicts the last fifth best, then the fit on all rows. Returns the choice, for the report."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        r = y - net.poly(net.features(x))
    m = net.kernel.centres.shape[0]
    centres = x[torch.randperm(len(x), generator=g)[:m]]
    fit = torch.rand(len(x), generator=g) >= 0.2
    if int(fit.sum()) < 2 or int((~fit).sum()) < 2:  # too few rows to choose: 5,000 poses' pick
        net.kernel.fit(x, r, 0.6, 0.1, centres)
        return {"kernel_centres": m, "kernel_lengthscale": 0.6, "kernel_ridge": 0.1,
                "kernel_fifth_mm": None, "poly_fifth_mm": None}
    best = (float("inf"), KERNEL_LENGTHSCALES[0], KERNEL_RIDGES[0])
    base = float(r[~fit].view(int((~fit).sum()), -1, 2).norm(dim=-1).mean())
    for ls in KERNEL_LENGTHSCALES:
        for ridge in KERNEL_RIDGES:
            net.kernel.fit(x[fit], r[fit], ls, ridge, centres)
            with torch.no_grad():
                e = r[~fit] - net.kernel(x[~fit])
            err = float(e.view(len(e), -1, 2).norm(dim=-1).mean())
            best = min(best, (err, ls, ridge))
    net.kernel.fit(x, r, best[1], best[2], centres)
    return {"kernel_centres": m, "kernel_lengthscale": best[1], "kernel_ridge": best[2],
            "kernel_fifth_mm": round(best[0], 4), "poly_fifth_mm": round(base, 4)}


# -- training -------------------------------------------------------------------------------

def _tensors(ds: BabbleDataset, neutral_mm: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    u = torch.as_tensor(ds.commands, dtype=torch.float32)
    y = torch.as_tensor(ds.landmarks_mm - neutral_mm, dtype=torch.float32)  # (N, 468, 2)
    return u, y


@torch.no_grad()
def evaluate(model: SelfModel, ds: BabbleDataset) -> dict:
    """Mean L2 landmark error in mm (overall and per report region) on a dataset."""
    model.eval()
    u = torch.as_tensor(ds.commands, dtype=torch.float32, device=model.neutral_mm.device)
    return region_errors_mm(model.landmarks_mm(u).cpu().numpy(), ds.landmarks_mm)


def landmark_loss(d: torch.Tensor) -> torch.Tensor:
    """Mean L2 over landmarks of (B, L, 2) errors, mm: the metric itself (the first recipe's L1
    over coordinates drew the least-squares start away, held-out 0.483 -> 0.487 mm)."""
    return (d.pow(2).sum(-1) + 1e-6).sqrt().mean()


def lr_at(step: int, total: int, base: float, warmup: int = 100) -> float:
    """Linear warm-up, then cosine decay to 5 % of `base`."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = (step - warmup) / max(1, total - warmup)
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def train_selfmodel(ds: BabbleDataset, spec: RobotSpec, cfg: SelfModelTrainConfig,
                    progress: bool = True, device: str | torch.device | None = "cpu",
                    ) -> tuple[SelfModel, dict]:
    """Train on `ds` (validated against `spec`) on `device` (services.inverse.device: auto, cpu,
    cuda); returns the model, on the CPU, and a report dict."""
    from tqdm import tqdm

    from shared.device import resolve_device

    if tuple(int(i) for i in ds.motor_ids) != tuple(spec.expression_ids):
        raise ValueError(f"dataset commands motors {ds.motor_ids.tolist()}, the spec "
                         f"{spec.source} has expression motors {list(spec.expression_ids)}: "
                         f"babble with this spec")
    if ds.spec_hash != spec.spec_hash:
        raise ValueError(f"dataset spec hash {ds.spec_hash} != {spec.spec_hash} of {spec.source}:"
                         f" babble on this head")
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    neutral_mm = ds.neutral_px() * ds.mm_per_px  # (468, 2)
    valid = ds.valid()
    train_all, held = valid.split(cfg.holdout, cfg.seed)
    # Model selection (the epoch kept) uses a validation split of the training part; the held-out
    # split is evaluated once, at the end.
    train, val = train_all.split(cfg.val_fraction, cfg.seed + 1)
    dev = resolve_device(device)
    u_tr, y_tr = _tensors(train, neutral_mm)
    own_groups = plan_groups(spec, train, y_tr.numpy())
    groups, inputs = choose_inputs(own_groups, train.commands, y_tr.numpy(), cfg.seed,
                                   cfg.ridge)
    model = SelfModel(spec.expression_ids, groups, cfg.hidden, cfg.layers, neutral_mm,
                      ds.mm_per_px, POLY_DEGREE, min(cfg.kernel_centres, len(train)))
    x_tr = (u_tr - 0.5) * 2.0
    ridges, kernels = {}, {}
    for g, net in model.nets.items():  # the polynomial path starts at the least-squares fit
        lm, cols = list(groups[g]["landmarks"]), list(groups[g]["cols"])
        ridges[g] = cfg.ridge if cfg.ridge is not None else inputs.get(g, {}).get("ridge", RIDGE)
        y_g = y_tr[:, lm].reshape(len(y_tr), -1)
        net.fit_poly(x_tr[:, cols], y_g, ridges[g])
        if net.kernel is not None:  # then the kernel path on what the polynomial leaves
            kernels[g] = fit_kernel(net, x_tr[:, cols], y_g, cfg.seed)
    model.to(dev)
    u_tr, y_tr = u_tr.to(dev), y_tr.to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n = len(u_tr)
    steps_per_epoch = max(1, math.ceil(n / cfg.batch))
    total = cfg.epochs * steps_per_epoch
    curve = {"epoch": [], "train_l1": [], "val_mm": []}
    # the closed-form start competes with the epochs (-1: training never beat it)
    best = (evaluate(model, val)["all"], -1, {k: v.clone() for k, v in model.state_dict().items()})
    gen = torch.Generator().manual_seed(cfg.seed)
    step, t0 = 0, time.perf_counter()
    bar = tqdm(range(cfg.epochs), desc="selfmodel", disable=not progress, unit="epoch")
    for epoch in bar:
        model.train()
        perm = torch.randperm(n, generator=gen).to(dev)
        total_l1 = 0.0
        for b in range(steps_per_epoch):
            idx = perm[b * cfg.batch:(b + 1) * cfg.batch]
            for gparam in opt.param_groups:
                gparam["lr"] = lr_at(step, total, cfg.lr)
            loss = landmark_loss(model(u_tr[idx]) - y_tr[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total_l1 += float(loss.detach()) * len(idx)
            step += 1
        err = evaluate(model, val)["all"]
        if err < best[0]:
            best = (err, epoch, {k: v.clone() for k, v in model.state_dict().items()})
        curve["epoch"].append(epoch)
        curve["train_l1"].append(total_l1 / n)
        curve["val_mm"].append(err)
        bar.set_postfix(l1=f"{total_l1 / n:.3f}", val_mm=f"{err:.3f}")
    model.load_state_dict(best[2])
    model.cpu().eval()  # checkpoints, evaluation and the service all start from the CPU copy
    report = {"heldout_mm": evaluate(model, held), "val_mm": best[0], "best_epoch": best[1],
              "train_mm": evaluate(model, train),
              "n_train": len(train), "n_val": len(val), "n_heldout": len(held),
              "n_dropped_no_face": int(len(ds) - len(valid)),
              "groups": {g: {"motors": [spec.expression_ids[c] for c in own_groups[g]["cols"]],
                             "inputs": [spec.expression_ids[c] for c in v["cols"]],
                             "n_landmarks": len(v["landmarks"]), **inputs.get(g, {})}
                         for g, v in groups.items()},
              "device": str(dev), "poly_degree": POLY_DEGREE, "ridge": ridges,
              "kernel": kernels,
              "parameters": sum(p.numel() for p in model.parameters()),
              "train_seconds": time.perf_counter() - t0, "curve": curve,
              "config": asdict(cfg), "metric": "mean L2 over landmarks, mm (dataset calibration)"}
    return model, report


def checkpoint_meta(spec: RobotSpec, ds: BabbleDataset, report: dict, source: str) -> dict:
    return {"spec_hash": spec.spec_hash, "robot_id": spec.robot_id, "dataset": source,
            "dataset_seed": ds.seed, "mm_per_px": ds.mm_per_px,
            "heldout_mm": report["heldout_mm"]["all"],
            "report": json.loads(json.dumps(report, default=str))}

