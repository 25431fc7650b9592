"""Motor solvers through a frozen self-model.

(a) `DescentSolver`: the paper's method. Per frame, Adam on the commands u minimising
    mean |selfmodel(u) - target| (L1 over landmarks, mm) + smooth * ||u - u_prev||^2,
    projected onto [0, 1] after every step, warm-started from the previous frame.
(b) `InverseNet`: an amortized network, blendshape coefficients -> commands (a sigmoid keeps them in
    (0, 1)), trained through the frozen self-model on sampled coefficient vectors and their
    retargeted targets (`train_inverse`); optionally refined by a few steps of (a).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.inverse.config import InverseTrainConfig, SolverConfig
from services.inverse.retarget import Retargeter
from services.inverse.selfmodel import (
    SelfModel,
    check_spec,
    load_checkpoint,
    lr_at,
    mlp,
    save_checkpoint,
)
from shared.blendshapes import NUM_BLENDSHAPES
from shared.checkpoints import robot_flag
from shared.robot_spec import RobotSpec

INVERSE_KIND = "morpheus-inverse"


def freeze(model: nn.Module) -> nn.Module:
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


class DescentSolver:
    """Projected Adam on the commands, batched over independent targets (B, 468, 2)."""

    def __init__(self, selfmodel: SelfModel, cfg: SolverConfig):
        self.model = freeze(selfmodel)
        self.cfg = cfg

    def solve(self, target_disp: torch.Tensor, u_init: torch.Tensor,
              u_prev: torch.Tensor | None = None, steps: int | None = None) -> torch.Tensor:
        """target_disp (B, 468, 2) mm from the robot neutral; u_init, u_prev (B, M) -> (B, M)."""
        steps = self.cfg.steps if steps is None else steps
        u = u_init.detach().clone().clamp_(0, 1)
        if steps == 0:
            return u
        u.requires_grad_(True)
        opt = torch.optim.Adam([u], lr=self.cfg.lr)
        prev = u_init.detach() if u_prev is None else u_prev.detach()
        for _ in range(steps):
            loss = (self.model(u) - target_disp).abs().mean(dim=(1, 2)).sum()  # L1 per frame
            if self.cfg.smooth > 0:
                loss = loss + self.cfg.smooth * ((u - prev) ** 2).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            with torch.no_grad():
                u.clamp_(0.0, 1.0)  # the projection: commands stay in [0, 1]
        return u.detach()

    def solve_sequence(self, targets: torch.Tensor, u0: torch.Tensor,
                       init: torch.Tensor | None = None, steps: int | None = None) -> torch.Tensor:
        """Frames (T, 468, 2) in order: each warm-started from (and smoothed towards) the last
        solution; `init` (T, M) replaces the warm start (the amortized guess, for refining)."""
        out, prev = [], u0.view(1, -1)
        for k in range(len(targets)):
            start = prev if init is None else init[k:k + 1]
            prev = self.solve(targets[k:k + 1], start, prev, steps)
            out.append(prev)
        return torch.cat(out)


class InverseNet(nn.Module):
    """`forward(c)`: (B, 33) blendshape coefficients -> (B, M) commands in (0, 1)."""

    def __init__(self, motor_ids: tuple[int, ...], hidden: int, layers: int,
                 u_neutral: np.ndarray):
        super().__init__()
        self.motor_ids = tuple(int(i) for i in motor_ids)
        self.hidden, self.layers = hidden, layers
        self.net = mlp(NUM_BLENDSHAPES, len(self.motor_ids), hidden, layers)
        # Start at the neutral pose: zero last layer, bias = logit of the neutral commands.
        last = self.net[-1]
        nn.init.zeros_(last.weight)
        with torch.no_grad():
            last.bias.copy_(torch.logit(torch.as_tensor(u_neutral, dtype=torch.float32)
                                        .clamp(0.02, 0.98)))

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(c.clamp(0, 1)))

    def save(self, path: str | Path, meta: dict) -> Path:
        return save_checkpoint(path, INVERSE_KIND, {"motor_ids": list(self.motor_ids),
                                                    "hidden": self.hidden, "layers": self.layers},
                               self.state_dict(), meta)

    @classmethod
    def load(cls, path: str | Path, spec: RobotSpec | None = None) -> tuple["InverseNet", dict]:
        ck = load_checkpoint(path, INVERSE_KIND, f"morpheus train inverse{robot_flag(spec)}")
        a = ck["args"]
        net = cls(tuple(a["motor_ids"]), a["hidden"], a["layers"], np.full(len(a["motor_ids"]),
                                                                            0.5))
        net.load_state_dict(ck["state"])
        net.eval()
        check_spec(ck["meta"], spec, path, net.motor_ids)
        return net, ck["meta"]


def sample_coeffs(n: int, active: float, gen: torch.Generator) -> torch.Tensor:
    """Sparse random coefficient vectors: each shape on with probability `active`, at a uniform
    level, with a tenth of the rows neutral (all zero) so the net keeps the rest pose."""
    on = torch.rand(n, NUM_BLENDSHAPES, generator=gen) < active
    c = torch.rand(n, NUM_BLENDSHAPES, generator=gen) * on
    c[torch.rand(n, generator=gen) < 0.1] = 0.0
    return c


def fit_coeffs_batch(retarget: Retargeter, disp_mm: np.ndarray, iters: int = 3000) -> np.ndarray:
    """`Retargeter.fit_coeffs` for many displacements at once: the same bounded least squares
    (min ||A c - d||^2, c in [0, 1]^33), by accelerated projected gradient on A's 33 x 33 normal
    matrix instead of one scipy solve per row (4,050 rows: ~8 min of lsq_linear here)."""
    a = retarget.basis.reshape(NUM_BLENDSHAPES, -1).T  # (936, 33); the literal map
    d = np.asarray(disp_mm, np.float64).reshape(len(disp_mm), -1)
    gram, rhs = a.T @ a, d @ a  # (33, 33), (N, 33)
    step = 1.0 / float(np.linalg.eigvalsh(gram)[-1])
    c = np.zeros_like(rhs)
    y, t = c.copy(), 1.0
    for _ in range(iters):  # FISTA (numpy: torch's per-op threading costs more than the maths)
        c_next = np.clip(y - step * (y @ gram - rhs), 0.0, 1.0)
        t_next = (1 + math.sqrt(1 + 4 * t * t)) / 2
        y = c_next + ((t - 1) / t_next) * (c_next - c)
        c, t = c_next, t_next
    return c


def reachable_pairs(selfmodel: SelfModel, retarget: Retargeter, commands: np.ndarray,
                    disp_mm: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Landmark targets the head is known to reach, put as the service would put them: the
    blendshape coefficients that best explain each observed displacement (`fit_coeffs`), and as
    the target the self-model's own prediction at the commands that made it (reachable exactly,
    and free of the detector's noise). commands (N, M), disp_mm (N, 468, 2) -> (N, 33), (N, 468, 2).
    """
    coeffs = fit_coeffs_batch(retarget, disp_mm)
    with torch.no_grad():
        target = freeze(selfmodel)(torch.as_tensor(commands, dtype=torch.float32))
    return torch.as_tensor(coeffs, dtype=torch.float32), target


def imagined_pairs(selfmodel: SelfModel, retarget: Retargeter, spec: RobotSpec, n: int,
                   seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`reachable_pairs` for poses the head was never shown: `n` commands of a babbling plan
    (the distribution the self-model was trained on, another seed), their landmarks as the
    self-model predicts them, and the blendshape coefficients that best explain those."""
    from shared.babble_plan import make_plan

    commands = torch.as_tensor(make_plan(spec, n, seed=seed).commands, dtype=torch.float32)
    with torch.no_grad():
        target = freeze(selfmodel)(commands)  # (n, 468, 2) mm from the robot neutral
    coeffs = fit_coeffs_batch(retarget, target.numpy())
    return torch.as_tensor(coeffs, dtype=torch.float32), target


def train_inverse(selfmodel: SelfModel, retarget: Retargeter, spec: RobotSpec,
                  u_neutral: np.ndarray, cfg: InverseTrainConfig,
                  progress: bool = True, device: str | torch.device | None = "cpu",
                  reachable: tuple[torch.Tensor, torch.Tensor] | None = None,
                  reachable_share: float = 0.5) -> tuple[InverseNet, dict]:
    """The amortized network through the frozen self-model, on `device` (returned on the CPU).

    Each batch is sampled coefficient vectors with their retargeted targets (the service's case)
    and, with `reachable` (`reachable_pairs` of babbling samples), a `reachable_share` of rows
    that ask for poses the head has made: the net learns what the descent finds for them instead
    of only what the virtual face's shapes say, which a blendshape fit of a real pose leaves out.
    """
    from tqdm import tqdm

    from shared.device import resolve_device

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    if reachable_share + (cfg.imagined_share if cfg.imagined_poses else 0.0) >= 1.0:
        raise ValueError(f"reachable_share {reachable_share} + imagined_share "
                         f"{cfg.imagined_share} leave no sampled blendshape rows; keep them < 1")
    dev = resolve_device(device)
    sm = freeze(selfmodel).to(dev)
    net = InverseNet(spec.expression_ids, cfg.hidden, cfg.layers, u_neutral).to(dev)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    u_n = torch.as_tensor(u_neutral, dtype=torch.float32, device=dev)
    basis = retarget.displacement_t(torch.eye(NUM_BLENDSHAPES)).to(dev)  # (33, 468, 2)
    # Row pools besides the sampled blendshapes, each with its fixed number of rows per batch:
    # the imagined poses have their own share, so however many there are they do not dilute
    # the real ones (the speech poses among them are what the loop needs).
    pools = []
    if reachable is not None and reachable_share > 0:
        pools.append((*(t.to(dev) for t in reachable), int(round(cfg.batch * reachable_share))))
    if cfg.imagined_poses and cfg.imagined_share > 0:
        imagined = imagined_pairs(selfmodel, retarget, spec, cfg.imagined_poses, cfg.seed + 1)
        pools.append((*(t.to(dev) for t in imagined), int(round(cfg.batch * cfg.imagined_share))))
    n_sampled = cfg.batch - sum(n for *_, n in pools)
    with torch.no_grad():  # targets sit on the self-model's own rest face (see InverseCore)
        rest = sm(u_n.view(1, -1))  # (1, 468, 2)
    curve = {"step": [], "l1_mm": []}
    t0, run = time.perf_counter(), 0.0
    bar = tqdm(range(cfg.steps), desc="inverse", disable=not progress, unit="step",
               mininterval=1.0)
    for step in bar:
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg.steps, cfg.lr)
        c = sample_coeffs(n_sampled, cfg.active, gen).to(dev)
        target = rest + torch.einsum("bk,kld->bld", c, basis)  # (B, 468, 2)
        for pool_c, pool_y, n in pools:
            pick = torch.randint(0, len(pool_c), (n,), generator=gen).to(dev)
            c, target = torch.cat([c, pool_c[pick]]), torch.cat([target, pool_y[pick]])
        u = net(c)
        loss = (sm(u) - target).abs().mean()
        if cfg.smooth_prior > 0:
            loss = loss + cfg.smooth_prior * ((u - u_n) ** 2).sum(1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        run = float(loss.detach()) if step == 0 else 0.98 * run + 0.02 * float(loss.detach())
        if step % max(1, cfg.steps // 100) == 0 or step == cfg.steps - 1:
            curve["step"].append(step)
            curve["l1_mm"].append(run)
            bar.set_postfix(l1_mm=f"{run:.3f}")
    net.cpu().eval()
    sm.cpu()
    report = {"final_l1_mm": run, "device": str(dev), "n_reachable": 0 if reachable is None
              else len(reachable[0]),
              "reachable_share": reachable_share if reachable is not None else 0.0,
              "n_imagined": cfg.imagined_poses if cfg.imagined_share else 0,
              "imagined_share": cfg.imagined_share if cfg.imagined_poses else 0.0,
              "train_seconds": time.perf_counter() - t0, "curve": curve,
              "parameters": sum(p.numel() for p in net.parameters()), "config": asdict(cfg),
              "retarget": {"scale": retarget.scale,
                           "rotation_deg": math.degrees(math.atan2(retarget.rot[1, 0],
                                                                   retarget.rot[0, 0])),
                           "gain": retarget.gain}}
    return net, report
