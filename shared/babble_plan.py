"""The babbling plan: the commands that cover a head's expression space (FACTS: better coverage
than uniform noise): neutral repeats spread through the run (the rest face, and a check on drift),
single-motor sweeps at several levels (what each motor does on its own, for the sweep plots and
tests), random combinations within one module (eyebrow, eye, mouth, cheek-nose), and random
combinations across the whole face. Every command is a normalized value in [0, 1] of the spec's
own range, so nothing leaves the spec's limits.

Shared because two stand on it: the babbler plays it (services.babble), and the inverse network
imagines poses from it through the frozen self-model (services.inverse.solvers.imagined_pairs).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.robot_spec import RobotSpec


@dataclass(frozen=True)
class PlanMix:
    """Shares of the plan; the sweeps take what they need first, cross-face combinations the
    rest."""
    neutral: float = 0.05  # rest-face repeats, spread evenly through the run
    sweep_levels: int = 9  # levels per single-motor sweep (rest to each end of the range)
    sweep_share_max: float = 0.3  # sweeps never take more than this share of a small plan
    region: float = 0.35  # one module's motors at random, the others at rest
    sparse_cross: float = 0.15  # a random few motors anywhere on the face, the rest at rest

    def __post_init__(self):
        if not 0 <= self.neutral < 1 or not 0 <= self.region < 1 or not 0 <= self.sparse_cross < 1:
            raise ValueError("PlanMix shares must be in [0, 1)")
        if self.neutral + self.region + self.sparse_cross + self.sweep_share_max > 1:
            raise ValueError("PlanMix shares add up to more than the whole plan; lower region or "
                             "sparse_cross")
        if self.sweep_levels < 2:
            raise ValueError("sweep_levels must be at least 2")


@dataclass
class BabblePlan:
    motor_ids: tuple[int, ...]
    commands: np.ndarray  # (N, M) normalized
    kinds: np.ndarray  # (N,) str
    seed: int = 0

    def __len__(self) -> int:
        return len(self.commands)


def sweep_values(rest: float, levels: int) -> np.ndarray:
    """Levels from rest out to 0 and to 1 (whichever sides the range has), rest excluded."""
    sides = []
    for end in (0.0, 1.0):
        if abs(end - rest) > 1e-9:
            sides.append(end)
    if not sides:
        return np.array([])
    per = max(1, levels // len(sides))
    vals = [rest + (end - rest) * k / per for end in sides for k in range(1, per + 1)]
    return np.clip(np.array(vals), 0.0, 1.0)


def make_plan(spec: RobotSpec, n: int, seed: int = 0, mix: PlanMix = PlanMix()) -> BabblePlan:
    """`n` commands for the spec's expression motors, shuffled, neutral repeats spread evenly."""
    if n < 2:
        raise ValueError("a babbling plan needs at least 2 samples (one neutral, one pose)")
    rng = np.random.default_rng(seed)
    ids = spec.expression_ids
    rest = spec.start_norm(ids)
    m = len(ids)
    n_neutral = max(1, int(round(n * mix.neutral)))
    rows: list[np.ndarray] = []
    kinds: list[str] = []
    # Sweeps: every motor, every level (fewer levels when the plan is small).
    levels = mix.sweep_levels
    while levels > 2 and m * levels > n * mix.sweep_share_max:
        levels -= 1
    for j, mid in enumerate(ids):
        for v in sweep_values(rest[j], levels):
            c = rest.copy()
            c[j] = v
            rows.append(c)
            kinds.append(f"sweep:{mid}")
    rows, kinds = rows[:max(0, n - n_neutral)], kinds[:max(0, n - n_neutral)]
    left = n - n_neutral - len(rows)
    n_region = min(int(round(n * mix.region)), left)
    n_sparse = min(int(round(n * mix.sparse_cross)), left - n_region)
    modules = sorted({mm.module for mm in spec.expression_motors})
    for _ in range(n_region):
        mod = modules[rng.integers(len(modules))]
        c = rest.copy()
        sel = [j for j, mid in enumerate(ids) if spec.motor(mid).module == mod]
        c[sel] = rng.uniform(0, 1, len(sel))
        rows.append(c)
        kinds.append(f"region:{mod}")
    for _ in range(n_sparse):
        c = rest.copy()
        k = int(rng.integers(2, min(6, m) + 1)) if m >= 2 else 1
        sel = rng.choice(m, size=k, replace=False)
        c[sel] = rng.uniform(0, 1, k)
        rows.append(c)
        kinds.append("cross:sparse")
    for _ in range(n - n_neutral - len(rows)):
        rows.append(rng.uniform(0, 1, m))
        kinds.append("cross")
    order = rng.permutation(len(rows))
    rows = [rows[i] for i in order]
    kinds = [kinds[i] for i in order]
    # Neutral repeats at even intervals, the first sample included.
    at = set(np.linspace(0, n - 1, n_neutral).round().astype(int).tolist())
    cmds, ks, it, placed = [], [], iter(zip(rows, kinds)), 0
    for i in range(n):
        if i in at or placed >= len(rows):  # a running count: a plan of 60,000 stays linear
            cmds.append(rest.copy())
            ks.append("neutral")
        else:
            c, k = next(it)
            cmds.append(c)
            ks.append(k)
            placed += 1
    return BabblePlan(tuple(ids), np.clip(np.array(cmds, np.float64), 0, 1), np.array(ks), seed)
