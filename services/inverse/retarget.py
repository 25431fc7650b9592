"""Retargeting: the virtual face's displacement from its neutral, carried onto the robot's neutral.

The virtual neutral (shared.virtual_face, 3-D mm) is aligned to the robot's neutral landmarks (2-D
mm, image axes, from its babbling dataset) by a similarity transform (scale, rotation, translation;
least squares over all 468 landmarks, no reflection). The 33 displacement fields are mapped through
the same scale and rotation, so a virtual smile asks the robot for its own smile, sized to its face:

    target(c) = robot_neutral + gain * sum_k c_k * (s R) basis_k[:, :2]
"""
from __future__ import annotations

import numpy as np
import torch

from shared.blendshapes import NUM_BLENDSHAPES
from shared.messages import NUM_LANDMARKS
from shared.virtual_face import VirtualFace


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising ||s R src + t - dst||^2 over points (N, 2) (Umeyama, no reflection)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = float(np.trace(np.diag(sig) @ d) / (a ** 2).sum(1).mean())
    return scale, rot, mu_d - scale * rot @ mu_s


class Retargeter:
    def __init__(self, rig: VirtualFace, robot_neutral_mm: np.ndarray, gain: float = 1.0):
        robot_neutral_mm = np.asarray(robot_neutral_mm, dtype=np.float64)
        if robot_neutral_mm.shape != (NUM_LANDMARKS, 2):
            raise ValueError(f"robot neutral must be ({NUM_LANDMARKS}, 2) mm, got "
                             f"{robot_neutral_mm.shape}")
        self.scale, self.rot, self.shift = similarity(rig.neutral[:, :2], robot_neutral_mm)
        self.gain = float(gain)
        self.robot_neutral = robot_neutral_mm
        a = self.gain * self.scale * self.rot  # (2, 2)
        self.basis = rig.basis[:, :, :2] @ a.T  # (33, 468, 2) robot-frame mm per coefficient
        self._basis_t = torch.as_tensor(self.basis.reshape(NUM_BLENDSHAPES, -1),
                                        dtype=torch.float32)  # (33, 936)

    def displacement(self, coeffs: np.ndarray) -> np.ndarray:
        """(..., 33) -> (..., 468, 2) target displacement from the robot's neutral, mm."""
        c = np.clip(np.asarray(coeffs, dtype=np.float64), 0.0, 1.0)
        return np.tensordot(c, self.basis, axes=(-1, 0))

    def targets_mm(self, coeffs: np.ndarray) -> np.ndarray:
        return self.robot_neutral + self.displacement(coeffs)

    def displacement_t(self, coeffs: torch.Tensor) -> torch.Tensor:
        """Torch version for batches: (B, 33) -> (B, 468, 2)."""
        return (coeffs.clamp(0, 1) @ self._basis_t).view(-1, NUM_LANDMARKS, 2)

    def fit_coeffs(self, disp_mm: np.ndarray) -> np.ndarray:
        """The coefficients in [0, 1] whose retargeted displacement is closest (least squares) to
        a robot displacement (468, 2): how a landmark target is put to a blendshape solver."""
        from scipy.optimize import lsq_linear

        a = self.basis.reshape(NUM_BLENDSHAPES, -1).T  # (936, 33)
        return lsq_linear(a, np.asarray(disp_mm, np.float64).ravel(), bounds=(0.0, 1.0)).x

    def aligned_virtual_neutral(self, rig: VirtualFace) -> np.ndarray:
        """The virtual neutral in the robot frame (how well the two faces line up)."""
        return self.scale * rig.neutral[:, :2] @ self.rot.T + self.shift
