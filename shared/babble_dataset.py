"""Motor-babbling datasets: what the head was commanded, and what the camera saw.

Written by `morpheus babble` (on the twin or a real head) and read by the self-model training.
One `.npz` file: arrays plus a JSON `meta` string, so it loads without pickle.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from shared.messages import NUM_LANDMARKS

FORMAT_VERSION = 1


class DatasetError(ValueError):
    pass


@dataclass(eq=False)
class BabbleDataset:
    motor_ids: np.ndarray  # (M,) int: the expression motors commanded, in spec order
    commands: np.ndarray  # (N, M) float32 normalized commands in [0, 1]
    landmarks_px: np.ndarray  # (N, 468, 2) float32 detected landmarks, pixels
    landmarks_z: np.ndarray  # (N, 468) float32 MediaPipe z (relative depth, pixel-scaled)
    face_present: np.ndarray  # (N,) bool: False where the detector found no face (rows are NaN)
    kinds: np.ndarray  # (N,) str: plan entry ("neutral", "sweep:3", "region:mouth", "cross", ...)
    mm_per_px: float  # camera calibration: millimetres per pixel at the face
    image_size: tuple[int, int]  # (width, height) of the camera frames
    robot_id: str
    spec_hash: str  # RobotSpec.spec_hash of the head that made it
    seed: int
    meta: dict = field(default_factory=dict)  # anything else: source (twin/robot), settle time...

    def __post_init__(self):
        n, m = self.commands.shape
        if self.motor_ids.shape != (m,):
            raise DatasetError(f"{m} command columns but {self.motor_ids.shape} motor ids")
        if self.landmarks_px.shape != (n, NUM_LANDMARKS, 2):
            raise DatasetError(f"landmarks_px shape {self.landmarks_px.shape}, expected "
                               f"({n}, {NUM_LANDMARKS}, 2)")
        if self.landmarks_z.shape != (n, NUM_LANDMARKS) or self.face_present.shape != (n,):
            raise DatasetError("landmarks_z / face_present do not match the number of samples")
        if self.kinds.shape != (n,):
            raise DatasetError("kinds does not match the number of samples")
        if not (np.all(self.commands >= 0) and np.all(self.commands <= 1)):
            raise DatasetError("commands must be normalized to [0, 1]")
        if not self.mm_per_px > 0:
            raise DatasetError("mm_per_px must be positive (the camera calibration)")

    def __len__(self) -> int:
        return len(self.commands)

    @property
    def landmarks_mm(self) -> np.ndarray:
        """(N, 468, 2) landmarks in millimetres (pixel coordinates scaled by the calibration)."""
        return self.landmarks_px * self.mm_per_px

    def neutral_px(self) -> np.ndarray:
        """Mean landmarks over the neutral repeats (the head's own rest face)."""
        sel = (self.kinds == "neutral") & self.face_present
        if not sel.any():
            raise DatasetError("dataset has no detected neutral samples")
        return self.landmarks_px[sel].mean(axis=0)

    def valid(self) -> "BabbleDataset":
        """Only the samples where a face was detected."""
        return self.subset(np.flatnonzero(self.face_present))

    def subset(self, idx: np.ndarray) -> "BabbleDataset":
        return BabbleDataset(self.motor_ids, self.commands[idx], self.landmarks_px[idx],
                             self.landmarks_z[idx], self.face_present[idx], self.kinds[idx],
                             self.mm_per_px, self.image_size, self.robot_id, self.spec_hash,
                             self.seed, dict(self.meta))

    def split(self, holdout: float = 0.1, seed: int = 0) -> tuple["BabbleDataset", "BabbleDataset"]:
        """(train, held-out), shuffled with a fixed seed."""
        idx = np.random.default_rng(seed).permutation(len(self))
        k = max(1, int(round(len(self) * holdout)))
        return self.subset(np.sort(idx[k:])), self.subset(np.sort(idx[:k]))

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {"format": FORMAT_VERSION, "mm_per_px": self.mm_per_px,
                "image_size": list(self.image_size), "robot_id": self.robot_id,
                "spec_hash": self.spec_hash, "seed": self.seed, **self.meta}
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, motor_ids=self.motor_ids.astype(np.int32),
                            commands=self.commands.astype(np.float32),
                            landmarks_px=self.landmarks_px.astype(np.float32),
                            landmarks_z=self.landmarks_z.astype(np.float32),
                            face_present=self.face_present.astype(bool),
                            kinds=self.kinds.astype(str), meta=np.array(json.dumps(meta)))
        tmp.replace(path)  # never leave a half-written dataset under the real name
        return path

    @classmethod
    def load(cls, path: str | Path, expect_spec_hash: str | None = None) -> "BabbleDataset":
        path = Path(path)
        if not path.exists():
            raise DatasetError(f"no dataset at {path}; make one with `morpheus babble --out {path}`")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != FORMAT_VERSION:
                raise DatasetError(f"{path}: dataset format {meta.get('format')} is not "
                                   f"{FORMAT_VERSION}")
            known = {"format", "mm_per_px", "image_size", "robot_id", "spec_hash", "seed"}
            ds = cls(motor_ids=z["motor_ids"], commands=z["commands"],
                     landmarks_px=z["landmarks_px"], landmarks_z=z["landmarks_z"],
                     face_present=z["face_present"], kinds=z["kinds"],
                     mm_per_px=float(meta["mm_per_px"]), image_size=tuple(meta["image_size"]),
                     robot_id=meta["robot_id"], spec_hash=meta["spec_hash"],
                     seed=int(meta["seed"]), meta={k: v for k, v in meta.items() if k not in known})
        if expect_spec_hash and ds.spec_hash != expect_spec_hash:
            raise DatasetError(f"{path} was collected on a head with spec hash {ds.spec_hash}, "
                               f"not {expect_spec_hash}: babble again on this head")
        return ds
