"""Single-motor sweeps seen through the camera: for each expression motor, the landmarks at levels
from rest out to the end of its longer side, with every other motor at rest. Shared by the sweep
test, `morpheus plot sweeps`, and anyone checking a head (it only needs a render-and-detect or a
babbling dataset's sweep rows)."""
from __future__ import annotations

from typing import Callable

import numpy as np

from shared.face_regions import REGIONS
from shared.robot_spec import RobotSpec

# Where each motor of the paper's head shows, by module and side (regions of shared.face_regions),
# and the regions far from it that must stay put.
_FAR = {"upper": ("mouth", "jaw"), "mouth": ("brow_left", "brow_right", "forehead"),
        "cheek": ("forehead", "brow_left", "brow_right")}


def motor_regions(spec: RobotSpec, motor_id: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(its own regions, far-away regions) of an expression motor, from its module and name."""
    m = spec.motor(motor_id)
    name = m.name.lower()
    side = "left" if "left" in name and "left/right" not in name else (
        "right" if "right" in name and "left/right" not in name else None)
    if m.module == "eyebrow":
        return (f"brow_{side}",), _FAR["upper"]
    if m.module == "eye":
        return (f"eye_{side}",), _FAR["upper"]
    if m.module == "cheek-nose":
        own = ("nose", f"cheek_{side}") if "nose" in name else (f"cheek_{side}",)
        return own, _FAR["cheek"]
    if m.module == "mouth":
        return ("mouth", "jaw"), _FAR["mouth"]
    raise ValueError(f"motor {motor_id} ({m.name}, module {m.module}) has no known face region")


def sweep_levels(spec: RobotSpec, motor_id: int, levels: int = 5) -> np.ndarray:
    """Normalized commands from rest (first) to the end of the motor's longer side (last)."""
    m = spec.motor(motor_id)
    main = 0.0 if abs(m.lower - m.start) > abs(m.upper - m.start) else 1.0
    return np.linspace(m.start_norm, main, levels)


def region_response(xy: np.ndarray, regions: tuple[str, ...], top: int = 12) -> np.ndarray:
    """Response of a sweep (levels, 468, 2 px; rest first) in the motor's own regions, per level:
    the displacement from rest of the `top` landmarks of those regions that moved most at the last
    level, projected on their mean direction there (a motor drives a few landmarks of a region;
    the region's mean would dilute them with the ones it leaves alone)."""
    ids = np.array(sorted({i for r in regions for i in REGIONS[r]}))
    d = xy[:, ids] - xy[0, ids]  # (levels, n, 2)
    moved = ids[np.argsort(np.linalg.norm(d[-1], axis=1))[-top:]]
    dm = (xy[:, moved] - xy[0, moved]).mean(axis=1)  # (levels, 2)
    u = dm[-1] / (np.linalg.norm(dm[-1]) + 1e-9)
    return dm @ u


def region_shift(xy: np.ndarray, region: str) -> float:
    """How far a region's mean moved from rest (first level) at the last level, px."""
    ids = list(REGIONS[region])
    return float(np.linalg.norm((xy[-1, ids] - xy[0, ids]).mean(axis=0)))


def sweep_landmarks(spec: RobotSpec, motor_id: int, observe: Callable[[np.ndarray], np.ndarray],
                    levels: int = 5) -> np.ndarray:
    """(levels, 468, 2) landmarks from `observe(commands for spec.expression_ids)`."""
    ids = spec.expression_ids
    j = ids.index(motor_id)
    out = []
    for v in sweep_levels(spec, motor_id, levels):
        c = spec.start_norm(ids)
        c[j] = v
        out.append(observe(c))
    return np.array(out)
