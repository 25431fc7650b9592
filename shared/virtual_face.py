"""The virtual face rig: 33 blendshape coefficients -> MediaPipe-topology landmarks in millimetres.

A neutral face (468 landmarks, mm) plus one displacement field per blendshape (33, 468, 3), so

    landmarks = neutral + sum_k c_k * basis[k]        for coefficients c in [0, 1]^33

vectorised over any leading batch shape ((T, 33) -> (T, 468, 3)). How each field is defined is in
docs/virtual_face.md; the code below is the definition.

Frame (the neutral's and the displacements'): image-aligned, x to the image right (= the subject's
left, MediaPipe's "left"), y down, z MediaPipe's depth (smaller = nearer the camera), origin at the
midpoint between the eye centres, the eye line made horizontal. Millimetres, scaled by a stated
interpupillary distance (IPD_MM between the eye-contour centroids).

The neutral comes from one MediaPipe FaceMesh run on matplotlib's public-domain Grace Hopper
portrait (US Navy photograph), stored in shared/virtual_face_neutral.npz so that hosts without mediapipe (the
GPU host) can use the rig; `build_neutral()` remakes that file (`python -m shared.virtual_face`).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from shared.blendshapes import BLENDSHAPES, INDEX, NUM_BLENDSHAPES
from shared.face_regions import REGIONS
from shared.messages import NUM_LANDMARKS

NEUTRAL_PATH = Path(__file__).resolve().parent / "virtual_face_neutral.npz"
IPD_MM = 63.0  # adult mean interpupillary distance (about 61-64 mm in anthropometric surveys)

# Landmark index lists of the MediaPipe mesh (the FACEMESH_LIPS / _EYE contours, in order).
LIP_UPPER_OUTER = (61, 185, 40, 39, 37, 0, 267, 269, 270, 409, 291)
LIP_LOWER_OUTER = (61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291)
LIP_UPPER_INNER = (78, 191, 80, 81, 82, 13, 312, 311, 310, 415, 308)
LIP_LOWER_INNER = (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308)
MOUTH_CORNERS = {"right": (61, 78), "left": (291, 308)}  # subject's sides
EYE_UPPER = {"right": (246, 161, 160, 159, 158, 157, 173),
             "left": (466, 388, 387, 386, 385, 384, 398)}
EYE_LOWER = {"right": (33, 7, 163, 144, 145, 153, 154, 155, 133),
             "left": (263, 249, 390, 373, 374, 380, 381, 382, 362)}
BROW_INNER = {"right": 107, "left": 336}
BROW_OUTER = {"right": 70, "left": 300}
NOSE_ALA = {"right": 129, "left": 358}  # the wing of the nostril
CHIN = 152

SIDES = ("left", "right")


class RigError(ValueError):
    pass


# -- neutral --------------------------------------------------------------------------------

def build_neutral(path: Path = NEUTRAL_PATH, ipd_mm: float = IPD_MM) -> Path:
    """Detect the Grace Hopper portrait with MediaPipe FaceMesh once and store the neutral in mm."""
    import matplotlib.cbook as cbook  # heavy and optional: only needed to remake the data file
    import mediapipe as mp
    from PIL import Image

    with cbook.get_sample_data("grace_hopper.jpg") as f:
        img = np.asarray(Image.open(f).convert("RGB"))
    h, w = img.shape[:2]
    with mp.solutions.face_mesh.FaceMesh(static_image_mode=True, max_num_faces=1,
                                         refine_landmarks=False) as mesh:
        res = mesh.process(img)
    if not res.multi_face_landmarks:
        raise RigError("MediaPipe found no face in grace_hopper.jpg; check the mediapipe install "
                       "(0.10.21 with its bundled FaceMesh model)")
    lm = res.multi_face_landmarks[0].landmark
    px = np.array([[p.x * w, p.y * h, p.z * w] for p in lm[:NUM_LANDMARKS]])  # (468, 3) pixels
    el = px[list(REGIONS["eye_left"])].mean(0)
    er = px[list(REGIONS["eye_right"])].mean(0)
    mm_per_px = ipd_mm / float(np.linalg.norm((el - er)[:2]))
    ang = np.arctan2(el[1] - er[1], el[0] - er[0])  # roll of the eye line
    c, s = np.cos(-ang), np.sin(-ang)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    neutral = ((px - (el + er) / 2) @ rot.T) * mm_per_px  # (468, 3) mm
    meta = {"source": "matplotlib sample data grace_hopper.jpg (US Navy photograph, public "
                      "domain), mediapipe FaceMesh 0.10.21, refine_landmarks=False",
            "ipd_mm": ipd_mm, "mm_per_px": mm_per_px, "roll_removed_deg": float(np.degrees(ang)),
            "image_size": [w, h]}
    np.savez_compressed(path, neutral=neutral.astype(np.float32), meta=np.array(json.dumps(meta)))
    return path


def load_neutral(path: Path = NEUTRAL_PATH) -> tuple[np.ndarray, dict]:
    if not path.exists():
        raise RigError(f"no neutral face at {path}; remake it with `python -m shared.virtual_face` "
                       f"(needs mediapipe)")
    with np.load(path, allow_pickle=False) as z:
        return z["neutral"].astype(np.float64), json.loads(str(z["meta"]))


# -- building blocks for the displacement fields ------------------------------------------

def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


class _Geometry:
    """Named points and per-landmark masks of one neutral face, the vocabulary of the shapes."""

    def __init__(self, neutral: np.ndarray):
        self.p = neutral  # (468, 3) mm
        self.x, self.y = neutral[:, 0], neutral[:, 1]
        self.mid_x = float(neutral[[1, 4, 0, 17, CHIN], 0].mean())  # facial midline
        self.eye_c = {s: neutral[list(REGIONS[f"eye_{s}"])].mean(0) for s in SIDES}
        self.eye_y = float((self.eye_c["left"][1] + self.eye_c["right"][1]) / 2)
        self.mouth_c = neutral[[13, 14]].mean(0)
        self.corner = {s: neutral[list(MOUTH_CORNERS[s])].mean(0) for s in SIDES}
        self.mouth_w = float(self.corner["left"][0] - self.corner["right"][0])

    def side(self, side: str, soft_mm: float = 2.0) -> np.ndarray:
        """1 on the subject's `side`, 0 on the other, a soft step across the midline."""
        sign = 1.0 if side == "left" else -1.0
        return 1.0 / (1.0 + np.exp(-sign * (self.x - self.mid_x) / soft_mm))

    def gauss(self, centre: np.ndarray, radius_mm: float, dims: int = 2) -> np.ndarray:
        d2 = ((self.p[:, :dims] - np.asarray(centre)[:dims]) ** 2).sum(1)
        return np.exp(-d2 / (2 * radius_mm ** 2))

    def mask(self, *region_names: str, ids: tuple[int, ...] = ()) -> np.ndarray:
        m = np.zeros(NUM_LANDMARKS)
        for r in region_names:
            m[list(REGIONS[r])] = 1.0
        m[list(ids)] = 1.0
        return m

    def mouth_line_y(self) -> np.ndarray:
        """y of the line between the lips (corners -> centre, piecewise linear), per landmark x."""
        xs = [self.corner["right"][0], self.mouth_c[0], self.corner["left"][0]]
        ys = [self.corner["right"][1], self.mouth_c[1], self.corner["left"][1]]
        return np.interp(self.x, xs, ys)

    def lips(self) -> tuple[np.ndarray, np.ndarray]:
        """(upper-lip weight, lower-lip weight) over the mouth region; corners count half each."""
        mouth = self.mask("mouth")
        below = _smoothstep((self.y - self.mouth_line_y() + 0.6) / 1.2)
        corners = [i for s in SIDES for i in MOUTH_CORNERS[s]]
        upper, lower = mouth * (1 - below), mouth * below
        upper[corners] = lower[corners] = 0.5
        return upper, lower

    def _lid_curves(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """y of the upper and lower eyelid contours at each landmark's x (piecewise linear)."""
        up, lo = list(EYE_UPPER[side]), list(EYE_LOWER[side])
        ou, ol = np.argsort(self.x[up]), np.argsort(self.x[lo])
        return (np.interp(self.x, self.x[up][ou], self.y[up][ou]),
                np.interp(self.x, self.x[lo][ol], self.y[lo][ol]))

    def lid_gap(self, side: str) -> np.ndarray:
        """Per landmark, the downward distance from the upper to the lower eyelid at its x (mm)."""
        yu, yl = self._lid_curves(side)
        return np.clip(yl - yu, 0.0, None)

    def near_eye(self, side: str, above: bool, reach_mm: float) -> np.ndarray:
        """Weight 1 on one eyelid (upper or lower, from the eye centre line to its contour),
        fading to 0 over reach_mm beyond the contour, and beyond the eye's corners."""
        c = self.eye_c[side]
        yu, yl = self._lid_curves(side)
        into = c[1] - self.y if above else self.y - c[1]  # > 0 on this lid's side
        beyond = (yu - self.y) if above else (self.y - yl)  # > 0 past the contour
        half_w = 0.55 * float(np.ptp(self.x[list(REGIONS[f"eye_{side}"])]))
        lateral = 1.0 - _smoothstep((np.abs(self.x - c[0]) - half_w) / 4.0)
        on_lid = _smoothstep((into + 0.3) / 0.6)
        fade = 1.0 - _smoothstep((beyond - 0.2) / reach_mm)
        return lateral * on_lid * fade


def _vec(w: np.ndarray, d: tuple[float, float, float]) -> np.ndarray:
    return w[:, None] * np.asarray(d, dtype=np.float64)[None, :]


def _rotation_x(points: np.ndarray, pivot: np.ndarray, angle: float) -> np.ndarray:
    """Displacement of `points` rotated by `angle` (rad) about the x axis through `pivot`."""
    c, s = np.cos(angle), np.sin(angle)
    r = points - pivot
    y = c * r[:, 1] - s * r[:, 2]
    z = s * r[:, 1] + c * r[:, 2]
    out = np.zeros_like(points)
    out[:, 1], out[:, 2] = y - r[:, 1], z - r[:, 2]
    return out


# -- the 33 shapes ----------------------------------------------------------------------------
# Amplitudes (mm at coefficient 1) are chosen to be plausible for an adult face: brows move
# 4-6 mm, eyelids close the measured lid gap, the jaw opens ~14 mm at the chin, lip corners
# travel 5-7 mm. Every field is 0 far from its region.

def _shapes(g: _Geometry) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    upper_lip, lower_lip = g.lips()
    above_eyes = _smoothstep((g.eye_y - g.y - 2.0) / 4.0)  # brows and forehead, not the lids

    for s in SIDES:
        S = "Left" if s == "left" else "Right"
        toward_mid = -1.0 if s == "left" else 1.0  # x direction towards the midline
        outward = -toward_mid
        brow_c = np.mean([g.p[BROW_INNER[s]], g.p[BROW_OUTER[s]]], axis=0)
        brow = g.gauss(brow_c, 18.0) * g.side(s) * above_eyes
        lid_up = g.near_eye(s, above=True, reach_mm=6.0)
        lid_lo = g.near_eye(s, above=False, reach_mm=5.0)
        gap = g.lid_gap(s)

        # Brows lowered and drawn together (corrugator), the upper lid following a little.
        out[f"browDown{S}"] = _vec(brow, (1.5 * toward_mid, 4.0, 0.0)) + _vec(0.25 * lid_up,
                                                                               (0.0, 1.0, 0.0))
        # Outer brow raised (frontalis, lateral part).
        out[f"browOuterUp{S}"] = _vec(g.gauss(g.p[BROW_OUTER[s]], 14.0) * g.side(s) * above_eyes,
                                      (0.5 * outward, -5.0, 0.0))
        # Cheek raised under the eye (orbicularis, outer part), pushing the lower lid up.
        cheek_c = g.eye_c[s] + np.array([0.3 * outward * 20.0, 20.0, 0.0])
        cheek = g.gauss(cheek_c, 14.0) * g.side(s) * (1 - above_eyes) * (1 - g.mask("mouth"))
        out[f"cheekSquint{S}"] = _vec(cheek, (0.0, -3.0, -1.0)) + _vec(lid_lo, (0.0, -1.5, 0.0))
        # Blink: the upper lid travels down to the lower lid (90 % of the gap); the lower rises.
        out[f"eyeBlink{S}"] = (_vec(lid_up * gap, (0.0, 0.9, 0.0))
                               + _vec(lid_lo * gap, (0.0, -0.1, 0.0)))
        # Squint: lower lid up a third of the gap, upper lid down a sixth, cheek under the eye up.
        out[f"eyeSquint{S}"] = (_vec(lid_lo * gap, (0.0, -0.33, 0.0))
                                + _vec(lid_up * gap, (0.0, 0.17, 0.0))
                                + _vec(0.3 * cheek, (0.0, -1.0, 0.0)))
        # Wide: upper lid raised 2.5 mm, lower lid lowered 0.5 mm.
        out[f"eyeWide{S}"] = _vec(lid_up, (0.0, -2.5, 0.0)) + _vec(lid_lo, (0.0, 0.5, 0.0))

        corner = g.gauss(g.corner[s], 12.0) * g.side(s, soft_mm=4.0)
        corner_wide = g.gauss(g.corner[s], 22.0) * g.side(s, soft_mm=4.0)
        lower_face = (1 - above_eyes) * _smoothstep((g.y - g.eye_c[s][1] - 8.0) / 6.0)
        # Smile: corner up and out, the cheek bulging up and forward.
        out[f"mouthSmile{S}"] = (_vec(corner * lower_face, (4.5 * outward, -5.0, 1.0))
                                 + _vec(cheek, (0.0, -2.0, -1.5)))
        # Frown: corner down (depressor anguli oris), slightly out.
        out[f"mouthFrown{S}"] = _vec(corner * lower_face, (1.0 * outward, 4.0, 0.0))
        # Stretch: corner pulled out and a little down (risorius / platysma).
        out[f"mouthStretch{S}"] = _vec(corner_wide * lower_face * (1 - 0.5 * g.mask("nose")),
                                       (5.0 * outward, 1.5, 0.5))
        half = g.side(s, soft_mm=3.0)
        # Press: that half of the lips pressed together and thinned.
        out[f"mouthPress{S}"] = (_vec(upper_lip * half, (0.0, 1.2, 0.5))
                                 + _vec(lower_lip * half, (0.0, -1.2, 0.5)))
        # Lower lip of that side pulled down (depressor labii inferioris), chin a little.
        lip_half = g.gauss(g.corner[s] * 0.5 + g.mouth_c * 0.5, 14.0, dims=1) * half
        out[f"mouthLowerDown{S}"] = _vec(lower_lip * lip_half, (0.0, 3.5, -0.5))
        # Upper lip of that side raised (levator labii superioris).
        out[f"mouthUpperUp{S}"] = _vec(upper_lip * lip_half, (0.0, -3.0, -0.5))
        # Sneer: the nostril wing and the skin beside the nose raised, brow centre lowered a little.
        ala = g.gauss(g.p[NOSE_ALA[s]], 9.0) * g.side(s)
        out[f"noseSneer{S}"] = (_vec(ala, (0.3 * toward_mid, -3.0, -0.5))
                                + _vec(g.gauss(g.p[BROW_INNER[s]], 8.0) * g.side(s) * above_eyes,
                                       (0.0, 1.0, 0.0)))

    # Both inner brows raised (frontalis, medial part).
    inner = sum(g.gauss(g.p[BROW_INNER[s]], 13.0) for s in SIDES)
    out["browInnerUp"] = _vec(np.clip(inner, 0, 1) * above_eyes, (0.0, -5.0, 0.0))

    # Jaw: a rotation of the lower face about the temporomandibular axis (behind the face at the
    # height of the nose base), weighted 1 on the lower lip, chin and jaw and fading up to the
    # mouth line, so the chin drops ~14 mm and the lower lip ~9 mm.
    jaw_w = np.maximum(lower_lip, g.mask("jaw"))
    below_mouth = _smoothstep((g.y - g.mouth_line_y() + 2.0) / 10.0)
    lateral = 1.0 - _smoothstep((np.abs(g.x - g.mid_x) - 0.6 * g.mouth_w) / (0.7 * g.mouth_w))
    jaw_w = np.maximum(jaw_w, below_mouth * lateral * (1 - g.mask("nose")))
    pivot = np.array([g.mid_x, float(g.p[2, 1]), float(g.p[:, 2].max()) + 70.0])
    chin_rel = g.p[CHIN] - pivot
    angle = 14.0 / float(np.hypot(chin_rel[1], chin_rel[2]))  # ~14 mm of travel at the chin
    out["jawOpen"] = jaw_w[:, None] * _rotation_x(g.p, pivot, angle)
    out["jawLeft"] = _vec(jaw_w, (5.0, 0.0, 0.0))
    out["jawRight"] = _vec(jaw_w, (-5.0, 0.0, 0.0))
    # mouthClose: lips brought together against an open jaw: the lower lip rises, the upper drops.
    out["mouthClose"] = _vec(lower_lip, (0.0, -4.0, 0.0)) + _vec(upper_lip, (0.0, 1.0, 0.0))

    to_mid = np.sign(g.mid_x - g.x) * np.clip(np.abs(g.x - g.mid_x) / (g.mouth_w / 2), 0, 1)
    lips = upper_lip + lower_lip
    around = g.gauss(g.mouth_c, 0.45 * g.mouth_w) * (1 - g.mask("nose")) * (1 - above_eyes)
    opening = -upper_lip + lower_lip  # -1 upper, +1 lower: opens the lips vertically
    # Funnel: lips pushed forward and flared open, corners drawn in.
    out["mouthFunnel"] = (_vec(lips * to_mid, (3.5, 0.0, 0.0)) + _vec(lips, (0.0, 0.0, -4.0))
                          + _vec(opening, (0.0, 2.0, 0.0)) + _vec(around, (0.0, 0.0, -1.0)))
    # Pucker: lips pushed forward and gathered tightly, corners drawn in further.
    out["mouthPucker"] = (_vec(lips * to_mid, (6.0, 0.0, 0.0)) + _vec(lips, (0.0, 0.0, -6.0))
                          + _vec(-opening, (0.0, 0.5, 0.0)) + _vec(around * to_mid, (1.5, 0, -1.5)))
    missing = set(BLENDSHAPES) - set(out)
    assert not missing, f"rig lacks shapes {missing}"
    return out


@dataclass(frozen=True)
class VirtualFace:
    neutral: np.ndarray  # (468, 3) mm
    basis: np.ndarray  # (33, 468, 3) mm displacement per unit coefficient, BLENDSHAPES order
    meta: dict

    def landmarks(self, coeffs: np.ndarray) -> np.ndarray:
        """(..., 33) coefficients -> (..., 468, 3) landmarks in mm. Coefficients are clipped to
        [0, 1] (the range the rig is defined on)."""
        return self.neutral + self.displacement(coeffs)

    def displacement(self, coeffs: np.ndarray) -> np.ndarray:
        """(..., 33) -> (..., 468, 3) displacement from the neutral, in mm."""
        c = np.asarray(coeffs, dtype=np.float64)
        if c.shape[-1] != NUM_BLENDSHAPES:
            raise RigError(f"coefficients have {c.shape[-1]} columns, the rig has "
                           f"{NUM_BLENDSHAPES} (shared.blendshapes.BLENDSHAPES order)")
        c = np.clip(c, 0.0, 1.0)
        flat = c.reshape(-1, NUM_BLENDSHAPES) @ self.basis.reshape(NUM_BLENDSHAPES, -1)
        return flat.reshape(c.shape[:-1] + self.basis.shape[1:])

    def shape(self, name: str) -> np.ndarray:
        """The (468, 3) displacement of one blendshape at coefficient 1."""
        return self.basis[INDEX[name]]


def build_rig(neutral: np.ndarray, meta: dict | None = None) -> VirtualFace:
    neutral = np.asarray(neutral, dtype=np.float64)
    if neutral.shape != (NUM_LANDMARKS, 3):
        raise RigError(f"neutral must be ({NUM_LANDMARKS}, 3) mm, got {neutral.shape}")
    shapes = _shapes(_Geometry(neutral))
    basis = np.stack([shapes[n] for n in BLENDSHAPES])  # (33, 468, 3)
    basis.setflags(write=False)
    neutral = neutral.copy()
    neutral.setflags(write=False)
    return VirtualFace(neutral, basis, dict(meta or {}))


@lru_cache(maxsize=1)
def default_rig() -> VirtualFace:
    """The rig over the stored Grace Hopper neutral (built once per process, ~10 ms)."""
    neutral, meta = load_neutral()
    return build_rig(neutral, meta)


if __name__ == "__main__":  # remake the stored neutral
    p = build_neutral()
    print(f"wrote {p}: {load_neutral(p)[1]}")
