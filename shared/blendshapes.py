"""The 33 blendshape coefficients the pipeline speaks, defined once, and the ARKit 52 mapping.

Names follow Apple ARKit, so data in the 52-name layout (3D-ETF, LiveLink Face) maps by name.
Values are in [0, 1].
"""
from __future__ import annotations

import numpy as np

BLENDSHAPES: tuple[str, ...] = (
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekSquintLeft", "cheekSquintRight",
    "eyeBlinkLeft", "eyeBlinkRight", "eyeSquintLeft", "eyeSquintRight", "eyeWideLeft",
    "eyeWideRight",
    "jawOpen", "jawLeft", "jawRight",
    "mouthClose", "mouthFunnel", "mouthPucker",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthStretchLeft", "mouthStretchRight", "mouthPressLeft", "mouthPressRight",
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight",
    "noseSneerLeft", "noseSneerRight",
)
NUM_BLENDSHAPES = len(BLENDSHAPES)
INDEX = {name: i for i, name in enumerate(BLENDSHAPES)}

# The ARKit face-tracking layout, in Apple's documented order (as 3D-ETF and LiveLink store it).
ARKIT_52: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)
ARKIT_INDEX = {name: i for i, name in enumerate(ARKIT_52)}
# For each of our 33, its column in the 52 layout.
FROM_ARKIT = np.array([ARKIT_INDEX[n] for n in BLENDSHAPES], dtype=np.int64)

# Face regions of the coefficients (for per-region reports and emotion templates).
UPPER_FACE = tuple(n for n in BLENDSHAPES if n.startswith(("brow", "eye")))
LOWER_FACE = tuple(n for n in BLENDSHAPES if n not in UPPER_FACE)
# The shapes of expression rather than of speech (the emotion templates' action units): brows,
# lid raise, cheek raise, sneer and the mouth corners; not the jaw, lids closing, or the lips'
# speech shapes (close, funnel, pucker, lower down).
EXPRESSION_SHAPES = tuple(n for n in BLENDSHAPES if n.startswith((
    "browDown", "browInnerUp", "browOuterUp", "eyeWide", "cheekSquint", "noseSneer", "mouthSmile",
    "mouthFrown", "mouthStretch", "mouthPress", "mouthUpperUp")))


def from_arkit(frames52: np.ndarray, names: list[str] | tuple[str, ...] = ARKIT_52) -> np.ndarray:
    """(T, 52) ARKit coefficients (columns named by `names`) -> (T, 33) in our order."""
    frames52 = np.asarray(frames52)
    col = {n: i for i, n in enumerate(names)}
    missing = [n for n in BLENDSHAPES if n not in col]
    if missing:
        raise ValueError(f"ARKit data lacks columns {missing}")
    return np.clip(frames52[..., [col[n] for n in BLENDSHAPES]], 0.0, 1.0)


def to_arkit(frames33: np.ndarray) -> np.ndarray:
    """(T, 33) -> (T, 52) in ARKit order; the 19 shapes we do not drive are 0."""
    frames33 = np.asarray(frames33)
    out = np.zeros(frames33.shape[:-1] + (len(ARKIT_52),), dtype=frames33.dtype)
    out[..., FROM_ARKIT] = frames33
    return out


def lip_closure(frames):
    """(...,) how closed the lips are: mouthClose + the mean of the two mouthPress coefficients
    (the /p b m/ viseme's shapes). Indexing only, so numpy arrays and torch tensors both work."""
    return frames[..., INDEX["mouthClose"]] + 0.5 * (frames[..., INDEX["mouthPressLeft"]]
                                                     + frames[..., INDEX["mouthPressRight"]])
