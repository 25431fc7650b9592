"""The twin's camera: renders the face by warping a real photograph with the face model's
landmark displacements, fast enough for 30 fps.

The warp is built once: a triangulation of the rest landmarks (plus fixed points on the image
border) and, for every pixel of a 1/`grid_step` grid, its triangle and barycentric weights as one
sparse (grid x 468) matrix. A frame is then one sparse product (468 displacements -> the grid), one
fixed-point step that turns the forward displacement field into a backward one, an upscale and one
`cv2.remap`. Appearance follows geometry: a dark mouth cavity with a strip of upper teeth opens
between the inner lips, and a Lambert shading ratio (deformed vs rest mesh normals) is multiplied in.

Two identities, both public-domain portraits shipped inside installed packages (no download):
`hopper` (US Navy photograph of Grace Hopper, in matplotlib: closed mouth, calm face) and
`astronaut` (NASA portrait in scikit-image; she smiles with teeth showing, so her rest face is made
neutral first: inner lips closed onto each other, mouth corners lowered).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy import sparse
from scipy.spatial import Delaunay

from shared.messages import NUM_LANDMARKS
from twin.face_model import (
    FACE_OVAL,
    LEFT_EYE_LOWER,
    LEFT_EYE_UPPER,
    LOWER_LIP_INNER,
    LOWER_LIP_OUTER,
    RIGHT_EYE_LOWER,
    RIGHT_EYE_UPPER,
    UPPER_LIP_INNER,
    UPPER_LIP_OUTER,
)
from twin.head_pose import IRIS_MM, Pose, find_iris, head_mask, iris_shift_px, pivot_px, turn

ASSETS = Path(__file__).resolve().parent / "assets"
# Pairs across the mouth: upper inner lip point -> the lower inner lip point facing it.
LIP_PAIRS = tuple(zip(UPPER_LIP_INNER, (78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308)))
# Each eye's opening as a closed ring: the upper lid corner to corner, then the lower lid back.
EYE_RINGS = (RIGHT_EYE_UPPER + RIGHT_EYE_LOWER[-2:0:-1], LEFT_EYE_UPPER + LEFT_EYE_LOWER[-2:0:-1])
# Skin folds (TwinCamera(folds=...), _fold_shading): the compression (1 - the smaller principal
# stretch) at which the skin starts to buckle, the further compression that makes a full fold,
# how much darker a full fold's floor is, the scale the strain is smoothed over (the skin's
# bending length: it does not fold sharper than this), the width within which one fold forms at
# the squeeze's crest, and the soft tissue's thickness.
FOLD_ONSET = 0.04
FOLD_FULL = 0.35
FOLD_DARKEN = 0.35
FOLD_BLUR_MM = 1.5
FOLD_WIDTH_MM = 6.0  # the squeeze's crest over this width is where the skin folds
SKIN_THICKNESS_MM = 4.0
# How far past its rest opening a lid may open over a still eyeball (TwinCamera(rigid_eyes=True)).
EYEBALL_MARGIN_MM = 4.0


@dataclass(frozen=True)
class Identity:
    name: str
    crop: tuple[int, int, int]  # x0, y0, side of the square cut from the photo (pixels)
    neutralize: bool  # the photo is not a neutral face: close the lips, lower the smile first
    source: str


IDENTITIES = {
    "hopper": Identity("hopper", (72, 40, 384), False,
                       "matplotlib sample data grace_hopper.jpg (US Navy photograph, public domain)"),
    "astronaut": Identity("astronaut", (125, 26, 200), True,
                          "skimage.data.astronaut() (NASA portrait of Eileen Collins, public domain)"),
}


def load_photo(identity: Identity) -> np.ndarray:
    """The identity's photograph as BGR uint8."""
    if identity.name == "astronaut":
        from skimage import data

        rgb = data.astronaut()
    elif identity.name == "hopper":
        import matplotlib.cbook as cbook
        import matplotlib.image as mimage

        with cbook.get_sample_data("grace_hopper.jpg") as f:
            rgb = mimage.imread(f, format="jpg")
    else:
        raise ValueError(f"unknown twin identity {identity.name!r}; known: {sorted(IDENTITIES)}")
    return np.ascontiguousarray(rgb[..., :3][..., ::-1])


def crop_photo(bgr: np.ndarray, identity: Identity, size: int) -> np.ndarray:
    x0, y0, side = identity.crop
    if y0 + side > bgr.shape[0] or x0 + side > bgr.shape[1]:
        raise ValueError(f"identity {identity.name}: crop {identity.crop} leaves the photo "
                         f"{bgr.shape[1]}x{bgr.shape[0]}")
    return cv2.resize(bgr[y0:y0 + side, x0:x0 + side], (size, size),
                      interpolation=cv2.INTER_CUBIC)


class TwinCamera:
    """Renders `image` (the rest face, BGR) deformed by per-landmark displacements in mm."""

    def __init__(self, image: np.ndarray, rest_px: np.ndarray, mm_per_px: float,
                 grid_step: int = 4, light: tuple[float, float, float] = (-0.35, -0.5, 1.0),
                 shading: float = 1.0, folds: float = 0.0, hold: float = 0.0,
                 rigid_eyes: bool = False):
        """`shading`: strength of the Lambert shading of the deformed mesh; `folds`: of the skin's
        folds and bulges where it is compressed (_fold_shading); `hold`: when > 1, a ring of
        fixed points at that multiple of the face outline's size (about its centre) holds the
        warp in place, so the face's motion stays on the face and a little around it (hair,
        neck and clothes do not follow the chin); 0: only the image border holds it;
        `rigid_eyes`: the eyeballs stay still while the lids and the skin around them move, so a
        lid raised past its rest shows more sclera instead of a stretched eye (_eyeball_layer;
        with the head turned, the eyes follow the warp as without it)."""
        if rest_px.shape != (NUM_LANDMARKS, 3):
            raise ValueError(f"rest_px must be (468, 3) (x, y, z in pixels), got {rest_px.shape}")
        h, w = image.shape[:2]
        if h % grid_step or w % grid_step:
            raise ValueError(f"image size {w}x{h} must be a multiple of grid_step={grid_step}")
        self.image, self.rest_px = np.ascontiguousarray(image), rest_px.astype(np.float64)
        self.mm_per_px, self.step, self.shading = float(mm_per_px), grid_step, shading
        self.folds = folds
        if hold and hold <= 1.0:
            raise ValueError(f"hold={hold}: use 0 (off) or a ring outside the face (> 1, e.g. 1.3)")
        self._hold = hold
        self.size = (w, h)
        # Fixed points: the image border (and with `hold`, a ring around the face) hold the warp
        # in place.
        gh, gw = h // grid_step, w // grid_step
        gy, gx = np.mgrid[0:gh, 0:gw]
        self._grid = np.stack([gx * grid_step + (grid_step - 1) / 2,
                               gy * grid_step + (grid_step - 1) / 2], -1).reshape(-1, 2)
        tri, self._W = self._interpolation(self.rest_px[:, :2])
        self._gshape = (gh, gw)
        self._coarse = np.stack([gx, gy], -1).astype(np.float32)  # grid index coordinates
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        self._xx, self._yy = xx, yy
        # Triangles among the landmarks only, for normals and shading.
        faces = tri.simplices[(tri.simplices < NUM_LANDMARKS).all(1)]
        self._faces = faces
        self._light = np.asarray(light, np.float64) / np.linalg.norm(light)
        self._rest_xyz = self._xyz(np.zeros((NUM_LANDMARKS, 3)))
        self._rest_lambert = self._lambert(self._rest_xyz)
        # Two layers: skin (the photo with the eye openings painted over from the lids around
        # them) warps with the face; the eyes show only through the deformed lid openings, so a
        # closing lid covers the eye instead of squashing it.
        openings = np.zeros((h, w), np.uint8)
        for ring in EYE_RINGS:
            cv2.fillPoly(openings, [np.round(self.rest_px[list(ring), :2]).astype(np.int32)], 255)
        self.skin = cv2.inpaint(self.image, cv2.dilate(openings, np.ones((3, 3), np.uint8)), 5,
                                cv2.INPAINT_TELEA)
        self._look: _LookLayers | None = None  # built by prepare_look for a head that looks
        self._eyeball = self._eyeball_layer() if rigid_eyes else None
        # Where the rest grid is skin: not the eye openings or the mouth between the inner lips
        # (a closing lid or mouth squeezes the opening, not skin: it does not fold).
        holes = np.zeros(self._gshape, np.uint8)
        mouth = [u for u, _ in LIP_PAIRS] + [lo for _, lo in LIP_PAIRS][::-1]
        for ring in (*EYE_RINGS, mouth):
            pts = (self.rest_px[list(ring), :2] - (grid_step - 1) / 2) / grid_step
            cv2.fillPoly(holes, [np.round(pts * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
        self._skin_grid = 1.0 - cv2.dilate(holes, np.ones((3, 3), np.uint8)).astype(np.float32)
        side = 2 * int(round(FOLD_WIDTH_MM / 2 * self.px_per_mm / grid_step)) + 1  # grid cells
        self._fold_width = np.ones((side, side), np.uint8)

    def _interpolation(self, moving: np.ndarray) -> tuple[Delaunay, sparse.csr_matrix]:
        """Triangulation of `moving` points (N, 2) and the image border, and the sparse (grid x N)
        barycentric weights of every grid pixel on the moving points (the border never moves)."""
        w, h = self.size
        fixed = [_border_points(w, h, 12)]
        if self._hold:
            oval = self.rest_px[list(FACE_OVAL), :2]
            centre = oval.mean(0)
            ring = centre + self._hold * (oval - centre)
            ring = np.vstack([ring, (ring + np.roll(ring, -1, axis=0)) / 2])  # twice as dense
            fixed.append(ring[(ring >= 0).all(1) & (ring[:, 0] <= w - 1) & (ring[:, 1] <= h - 1)])
        pts = np.vstack([moving, *fixed])
        tri = Delaunay(pts)
        simplex = tri.find_simplex(self._grid)
        inside = simplex >= 0
        tr = tri.transform[simplex[inside]]  # (G, 3, 2)
        b = np.einsum("gij,gj->gi", tr[:, :2], self._grid[inside] - tr[:, 2])
        bary = np.column_stack([b, 1 - b.sum(1)])  # (G, 3)
        verts = tri.simplices[simplex[inside]]  # (G, 3)
        rows = np.repeat(np.flatnonzero(inside), 3)
        cols, vals = verts.ravel(), bary.ravel()
        keep = cols < len(moving)
        return tri, sparse.csr_matrix((vals[keep], (rows[keep], cols[keep])),
                                      shape=(len(self._grid), len(moving)))

    def prepare_look(self) -> None:
        """Build what turning the eyes and the head needs (once; a head without gaze or neck
        motors never pays for it): where the head is (what turns with it) and each eye's iris,
        found in the photo, cut out over a sclera-coloured eyeball."""
        if self._look is not None:
            return
        rest = self._xyz(np.zeros((NUM_LANDMARKS, 3)))
        w, h = self.size
        mask = head_mask(rest, self._grid.reshape(*self._gshape, 2), (w, h))
        gray = cv2.cvtColor(self.image, cv2.COLOR_BGR2GRAY)
        radius = IRIS_MM * self.px_per_mm
        sclera = self.image.copy()
        alpha = np.zeros(gray.shape, np.float32)
        centres = []
        for ring_ids in EYE_RINGS:
            opening = self.rest_px[list(ring_ids), :2]
            c = find_iris(gray, opening, radius)
            centres.append(c)
            disc = np.zeros(gray.shape, np.uint8)
            cv2.circle(disc, tuple(int(v) for v in np.round(c)), int(round(radius)), 255, -1)
            inside = np.zeros(gray.shape, np.uint8)
            cv2.fillPoly(inside, [np.round(opening).astype(np.int32)], 255)
            white = (inside > 0) & (disc == 0)
            bright = self.image[white]
            keep = bright.sum(1) >= np.percentile(bright.sum(1), 60)
            # The eyeball behind the iris: filled from the white beside it (the lids around the
            # opening count as white, so the fill does not take their skin colour).
            src = np.where((cv2.dilate(inside, np.ones((5, 5), np.uint8)) > 0)[..., None],
                           self.image, np.median(bright[keep], 0).astype(np.uint8))
            hole = cv2.dilate(disc, np.ones((3, 3), np.uint8))
            filled = cv2.inpaint(np.ascontiguousarray(src), hole, 4, cv2.INPAINT_TELEA)
            sclera[hole > 0] = filled[hole > 0]
            alpha = np.maximum(alpha, cv2.GaussianBlur(disc, (3, 3), 0).astype(np.float32) / 255)
        oval = np.column_stack([rest[list(FACE_OVAL), :2], np.ones(len(FACE_OVAL))])
        self._look = _LookLayers(pivot_px(rest, self.px_per_mm), mask.astype(np.float32),
                                 np.linalg.pinv(oval), tuple(centres), sclera, alpha)

    @property
    def px_per_mm(self) -> float:
        return 1.0 / self.mm_per_px

    def _xyz(self, disp_mm: np.ndarray) -> np.ndarray:
        """Mesh in pixels with z towards the camera (MediaPipe's z grows away from it)."""
        xyz = self.rest_px * np.array([1.0, 1.0, -1.0])
        return xyz + disp_mm * self.px_per_mm

    def _eyeball_layer(self) -> np.ndarray:
        """The eyes as still balls behind the lids: the photo inside each rest opening and,
        beyond it as far as a lid may open (EYEBALL_MARGIN_MM), what the lids hid at rest: the
        sclera's colour, the iris's where the iris's disc reaches."""
        out = self.image.copy()
        gray = cv2.cvtColor(self.image, cv2.COLOR_BGR2GRAY)
        radius = IRIS_MM * self.px_per_mm
        reach = max(1, int(round(EYEBALL_MARGIN_MM * self.px_per_mm)))
        grow = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1))
        for ring in EYE_RINGS:
            opening = self.rest_px[list(ring), :2]
            inside = np.zeros(gray.shape, np.uint8)
            cv2.fillPoly(inside, [np.round(opening).astype(np.int32)], 255)
            disc = np.zeros(gray.shape, np.uint8)
            centre = find_iris(gray, opening, radius)
            cv2.circle(disc, tuple(int(v) for v in np.round(centre)), int(round(radius)), 255, -1)
            white = self.image[(inside > 0) & (disc == 0)]
            if not len(white):
                continue
            bright = white.sum(1) >= np.percentile(white.sum(1), 60)
            sclera = np.median(white[bright], 0)
            seen_iris = self.image[(inside > 0) & (disc > 0)]
            iris = np.median(seen_iris, 0) if len(seen_iris) else sclera
            hidden = (cv2.dilate(inside, grow) > 0) & (inside == 0)
            out[hidden & (disc > 0)] = iris.astype(np.uint8)
            out[hidden & (disc == 0)] = sclera.astype(np.uint8)
        return out

    def _fold_shading(self, fwd: np.ndarray) -> np.ndarray:
        """Brightness change (gh, gw), on the rest grid, from how the skin is strained by the
        forward field `fwd` (gh, gw, 2 px): zero where the skin is not deformed.

        Two effects of a soft, incompressible skin over the face (docs/expressions.md):
        - it thickens where its area shrinks (volume kept: height = thickness x (1/J - 1), J the
          warp's area ratio), and the bulge's slopes take the light like any surface: lit on the
          side facing the light, shaded on the other;
        - squeezed along one direction past a small strain it buckles into a fold (brow furrow,
          nasolabial fold, crow's feet), whose floor the light does not reach: darker with the
          compression (1 - the smaller principal stretch) past the onset."""
        g = fwd / self.step  # displacement in grid cells per grid cell
        dudy, dudx = np.gradient(g[..., 0])
        dvdy, dvdx = np.gradient(g[..., 1])
        a, b, c, d = 1.0 + dudx, dudy, dvdx, 1.0 + dvdy  # deformation gradient F
        det = a * d - b * c
        e = a * a + b * b + c * c + d * d
        s_max = np.sqrt((e + np.sqrt(np.maximum(e * e - 4.0 * det * det, 0.0))) / 2.0)
        squeeze = np.maximum(1.0 - det / s_max, 0.0) * self._skin_grid  # 1 - smaller stretch
        sig = FOLD_BLUR_MM * self.px_per_mm / self.step
        squeeze = cv2.GaussianBlur(squeeze.astype(np.float32), (0, 0), sig)
        # A fold is a line, not a patch: the skin buckles where it is squeezed most, so the
        # darkening is kept to the squeeze's crest (its share of the most within a fold's width).
        crest = squeeze / (cv2.dilate(squeeze, self._fold_width) + 1e-6)
        fold = -FOLD_DARKEN * np.clip((squeeze - FOLD_ONSET) / FOLD_FULL, 0.0, 1.0) * crest ** 4
        # The bulge: height in px, its slope per grid cell, lit by the camera's light.
        thick = SKIN_THICKNESS_MM * self.px_per_mm
        h = thick * (1.0 / np.maximum(det, 0.3) - 1.0) * self._skin_grid
        h = cv2.GaussianBlur(h.astype(np.float32), (0, 0), sig)
        hy, hx = np.gradient(h / self.step)
        lx, ly, lz = self._light
        bulge = (lz - lx * hx - ly * hy) / np.sqrt(1.0 + hx * hx + hy * hy) / lz - 1.0
        return (self.folds * (fold + np.clip(bulge, -0.15, 0.15))).astype(np.float32)

    def _lambert(self, xyz: np.ndarray) -> np.ndarray:
        a, b, c = (xyz[self._faces[:, k]] for k in range(3))
        fn = np.cross(b - a, c - a)
        fn *= np.sign(fn[:, 2:3] + 1e-9)  # every face towards the camera
        vn = np.zeros_like(xyz)
        for k in range(3):
            np.add.at(vn, self._faces[:, k], fn)
        vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-9
        return np.clip(vn @ self._light, 0.05, 1.0)

    def landmarks_px(self, disp_mm: np.ndarray, pose: Pose | None = None,
                     fit: tuple | None = None) -> np.ndarray:
        """Where the displaced landmarks land in the image, (468, 2) pixels, with the head turned
        by `pose` (as rendered: see `_head_fit`; `fit`: its result when already at hand)."""
        pos = self.rest_px[:, :2] + disp_mm[:, :2] * self.px_per_mm
        if pose is not None and pose.head_moved:
            lin, shift, parallax = fit or self._head_fit(pose)
            return (pos + parallax) @ lin.T + shift
        return pos

    def iris_centres_px(self, pose: Pose) -> np.ndarray:
        """Where each eye's iris centre is drawn in the head's frame (before the head turns),
        (2, 2) px, eyes in EYE_RINGS order."""
        shift, _ = iris_shift_px(pose, self.px_per_mm)
        return np.array(self._looks().iris) + shift

    def _looks(self) -> _LookLayers:
        self.prepare_look()
        return self._look

    def _head_fit(self, pose: Pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The head turn split in two: (lin (2, 2), shift (2,)), the affine map that fits the
        turn of the face's outline best (the landmarks turned in 3D about the neck's pivot and
        projected), which the whole head takes (the hair and the ears move with the outline);
        and each landmark's remainder (468, 2 px, in the face's frame before the turn): the
        parallax of a turning 3D face (the nose moves more than the cheeks), zero on the outline,
        which moves with the landmarks like an expression does."""
        look = self._looks()
        turned = turn(self._rest_xyz, pose, look.pivot)[:, :2]
        oval = list(FACE_OVAL)
        aff = look.oval_pinv @ turned[oval]  # (3, 2), least squares: turned ~ [x, y, 1] @ aff
        lin = aff[:2].T
        (a, b), (c, d) = lin
        inv = np.array([[d, -b], [-c, a]]) / (a * d - b * c)  # 2x2 by hand: no LAPACK per frame
        parallax = (turned - self._rest_xyz[:, :2] @ aff[:2] - aff[2]) @ inv.T
        parallax[oval] = 0.0
        return lin, aff[2], parallax

    def _head_back(self, lin: np.ndarray, shift: np.ndarray) -> np.ndarray:
        """The head turn's backward field on the grid (px): the pixel shown at p comes from
        p - B(p) of the face before the turn; the affine map in full on the head, fading out
        below the chin and around the hair (the neck, shoulders and background stay)."""
        grid = self._grid.reshape(*self._gshape, 2)
        fwd = ((grid @ lin.T + shift - grid) * self._looks().head_mask[..., None])
        fwd = fwd.astype(np.float32)
        # A fixed point, within a pixel after three steps for turns of tens of pixels: the
        # field is smooth (the mask fades over more than half the face's width).
        back = fwd
        for _ in range(3):
            probe = self._coarse - back / self.step
            back = cv2.remap(fwd, probe[..., 0], probe[..., 1], cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REPLICATE)
        return back

    def render(self, disp_mm: np.ndarray, pose: Pose | None = None) -> np.ndarray:
        """One BGR frame of the face with the landmarks displaced by `disp_mm` (468, 3), the eyes
        and the head turned by `pose` (None or all zero: exactly the face without a pose)."""
        disp_mm = np.asarray(disp_mm, np.float64)
        if pose is not None and not (pose.eyes_moved or pose.head_moved):
            pose = None
        w, h = self.size
        gh, gw = self._gshape
        d_px = disp_mm[:, :2] * self.px_per_mm
        turned = pose is not None and pose.head_moved
        fit = None
        if turned:
            fit = lin, shift, parallax = self._head_fit(pose)
            head = self._head_back(lin, shift)
            d_px = d_px + parallax
        fwd = (self._W @ d_px).reshape(gh, gw, 2).astype(np.float32)  # forward field on the grid
        # Backward field: the pixel shown at p comes from q with q + D(q) = p; one fixed-point
        # step q = p - D(p - D(p)) is within a pixel for displacements of a few grid cells.
        probe = self._coarse - fwd / self.step
        back = cv2.remap(fwd, probe[..., 0], probe[..., 1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        if turned:
            # The turn acts on the expressed face: p shows q = p - B(p) of it, which shows
            # q - back(q) of the rest photo.
            q = self._coarse - head / self.step
            back = head + cv2.remap(back, q[..., 0], q[..., 1], cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE)
            probe = cv2.remap(probe, q[..., 0], q[..., 1], cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)
        full = cv2.resize(back, (w, h), interpolation=cv2.INTER_LINEAR)
        map_x, map_y = self._xx - full[..., 0], self._yy - full[..., 1]
        out = cv2.remap(self.skin, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        pos = self.landmarks_px(disp_mm, pose, fit)
        self._eyes(out, pos, map_x, map_y, pose)
        if self.shading or self.folds:
            r = np.zeros((gh, gw), np.float32)  # brightness change on the rest grid
            if self.shading:
                xyz = self._xyz(disp_mm)
                if turned:  # the light falls on the turned face
                    xyz = turn(xyz, pose, self._looks().pivot)
                ratio = self._lambert(xyz) / self._rest_lambert - 1.0
                ratio = np.clip(ratio * self.shading, -0.25, 0.25)
                r += (self._W @ ratio).reshape(gh, gw).astype(np.float32)
            if self.folds:
                # The skin's own deformation, without the head turn's parallax.
                skin = (self._W @ (disp_mm[:, :2] * self.px_per_mm)).reshape(gh, gw, 2) \
                    if turned else fwd
                r += self._fold_shading(skin)
            r = cv2.remap(r, probe[..., 0], probe[..., 1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
            r = cv2.resize(r, (w, h), interpolation=cv2.INTER_LINEAR)
            r += 1.0
            # uint8 x float32 gain, rounded and saturated (numpy's float product: ~5x slower).
            out = cv2.multiply(out, cv2.cvtColor(r, cv2.COLOR_GRAY2BGR), dtype=cv2.CV_8U)
        self._mouth(out, pos)
        return out

    def _eyes(self, out: np.ndarray, pos: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
              pose: Pose | None) -> None:
        """Show the eyes through the deformed lid openings (in place), turned by `pose`."""
        hh, ww = out.shape[:2]
        for k, ring in enumerate(EYE_RINGS):
            pts = pos[list(ring)]
            x0, y0 = np.maximum(np.floor(pts.min(0)).astype(int) - 2, 0)
            x1, y1 = np.ceil(pts.max(0)).astype(int) + 3
            x1, y1 = min(x1, ww), min(y1, hh)
            if x1 <= x0 or y1 <= y0:
                continue
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            cv2.fillPoly(mask, [np.round((pts - [x0, y0]) * 256).astype(np.int32)], 255,
                         cv2.LINE_AA, 8)
            mx, my = map_x[y0:y1, x0:x1], map_y[y0:y1, x0:x1]
            if pose is not None and pose.eyes_moved:
                eye = self._turned_eye(k, mx, my, pose)
            elif self._eyeball is not None and (pose is None or not pose.head_moved):
                eye = self._eyeball[y0:y1, x0:x1]  # the ball stays; the lids move over it
            else:
                eye = cv2.remap(self.image, mx, my, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REFLECT)
            a = mask.astype(np.float32)[..., None] / 255.0
            roi = out[y0:y1, x0:x1].astype(np.float32)
            out[y0:y1, x0:x1] = (roi * (1 - a) + eye.astype(np.float32) * a).astype(np.uint8)

    def _turned_eye(self, k: int, mx: np.ndarray, my: np.ndarray, pose: Pose) -> np.ndarray:
        """Eye `k` seen at rest-photo points (mx, my) with the eyeball turned: the iris moved by
        the eyeball's radius times the sine of each angle, narrowed by the cosine, over the
        sclera (the eye layer is shown only through the lid opening, so the lids clip it)."""
        look = self._looks()
        shift, squash = iris_shift_px(pose, self.px_per_mm)
        cx, cy = look.iris[k]
        ix = (cx + (mx - cx - shift[0]) / squash[0]).astype(np.float32)
        iy = (cy + (my - cy - shift[1]) / squash[1]).astype(np.float32)
        ball = cv2.remap(look.sclera, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        iris = cv2.remap(self.image, ix, iy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        a = cv2.remap(look.iris_alpha, ix, iy, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT)[..., None]
        return (ball * (1 - a) + iris * a).astype(np.uint8)

    def _mouth(self, out: np.ndarray, pos: np.ndarray) -> None:
        """Paint the opening between the inner lips: dark cavity, upper teeth (in place), with
        the landmarks at `pos` (468, 2 px)."""
        up_i, lo_i = [p[0] for p in LIP_PAIRS], [p[1] for p in LIP_PAIRS]
        rest = self.rest_px[:, :2]
        upper = pos[up_i]
        # The opening beyond the rest gap (a closed mouth at rest has lips touching).
        lower = pos[lo_i] - (rest[lo_i] - rest[up_i])
        lower[:, 1] = np.maximum(lower[:, 1], upper[:, 1])
        gap = lower[:, 1] - upper[:, 1]
        if gap.max() < 0.75:
            return
        x0, y0 = np.floor(np.minimum(upper.min(0), lower.min(0))).astype(int) - 3
        x1, y1 = np.ceil(np.maximum(upper.max(0), lower.max(0))).astype(int) + 4
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, out.shape[1]), min(y1, out.shape[0])
        if x1 <= x0 or y1 <= y0:
            return
        off = np.array([x0, y0])
        shift = 8  # sub-pixel polygon coordinates for fillPoly
        ring = np.vstack([upper, lower[::-1]]) - off
        cav = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillPoly(cav, [np.round(ring * (1 << shift)).astype(np.int32)], 255, cv2.LINE_AA,
                     shift)
        teeth_h = np.minimum(gap * 0.45, 3.0 * self.px_per_mm)
        band = np.vstack([upper, (upper + np.column_stack([np.zeros(len(gap)), teeth_h]))[::-1]])
        teeth = np.zeros_like(cav)
        cv2.fillPoly(teeth, [np.round((band - off) * (1 << shift)).astype(np.int32)], 255,
                     cv2.LINE_AA, shift)
        teeth = np.minimum(teeth, cav)
        a = cv2.GaussianBlur(cav, (3, 3), 0).astype(np.float32)[..., None] / 255.0
        t = teeth.astype(np.float32)[..., None] / 255.0
        color = (1 - t) * np.array([28, 22, 40], np.float32) + t * np.array([200, 208, 214],
                                                                            np.float32)
        roi = out[y0:y1, x0:x1].astype(np.float32)
        out[y0:y1, x0:x1] = (roi * (1 - a) + color * a).astype(np.uint8)


@dataclass(frozen=True)
class _LookLayers:
    pivot: np.ndarray  # (3,) px: the neck's pivot
    head_mask: np.ndarray  # (grid h, grid w) 0..1: how much of the head turn each grid pixel has
    oval_pinv: np.ndarray  # (3, 36): least squares of an affine map on the rest face's outline
    iris: tuple[np.ndarray, ...]  # per eye ring: the iris centre in the rest photo (px)
    sclera: np.ndarray  # the rest photo with the irises painted over in sclera colour
    iris_alpha: np.ndarray  # where the irises are in the rest photo, 0..1 (float32)


def _border_points(w: int, h: int, n: int) -> np.ndarray:
    t = np.linspace(0, 1, n, endpoint=False)
    top = np.column_stack([t * (w - 1), np.zeros(n)])
    right = np.column_stack([np.full(n, w - 1), t * (h - 1)])
    bottom = np.column_stack([(1 - t) * (w - 1), np.full(n, h - 1)])
    left = np.column_stack([np.zeros(n), (1 - t) * (h - 1)])
    return np.vstack([top, right, bottom, left])


# -- building an identity's rest face ---------------------------------------------------------

def neutralizing_displacement(lm_px: np.ndarray) -> np.ndarray:
    """Pixel displacements (468, 2) that close a smiling, open mouth: the inner lips meet half way,
    the lips follow, the mouth corners come in and down, the chin follows the lower lip."""
    d = np.zeros((NUM_LANDMARKS, 2))
    xy = lm_px[:, :2]
    for u, lo in LIP_PAIRS:
        mid = (xy[u] + xy[lo]) / 2
        d[u] = mid - xy[u]
        d[lo] = mid - xy[lo]
    lower_shift = d[[lo for _, lo in LIP_PAIRS], 1].mean()
    upper_shift = d[[u for u, _ in LIP_PAIRS], 1].mean()
    for i in LOWER_LIP_OUTER[1:-1]:
        d[i, 1] = lower_shift
    for i in UPPER_LIP_OUTER[1:-1]:
        d[i, 1] = upper_shift
    width = np.linalg.norm(xy[61] - xy[291])
    centre = (xy[61] + xy[291]) / 2
    for c in (61, 291, 78, 308):
        d[c] += (centre - xy[c]) * 0.06 + np.array([0.0, 0.035 * width])
    moved = np.flatnonzero(np.abs(d).sum(1) > 0)
    # The rest of the lower face follows with a falloff (skin between lip and chin stretches).
    chin_y = xy[152, 1]
    for i in range(NUM_LANDMARKS):
        if i in moved or xy[i, 1] < xy[13, 1]:
            continue
        dist = np.linalg.norm(xy[moved] - xy[i], axis=1)
        k = np.exp(-0.5 * (dist / (0.12 * width * 3)) ** 2)
        if k.sum() > 1e-6 and xy[i, 1] <= chin_y:
            d[i] = (k[:, None] * d[moved]).sum(0) / (k.sum() + 1.0)
    return d


def neutral_photo(img: np.ndarray, lm_px: np.ndarray) -> np.ndarray:
    """A smiling, open-mouthed photo made neutral: the teeth between the inner lips painted over
    from the lips around them, then the lips closed and the corners lowered by a warp."""
    ring = np.array([lm_px[i, :2] for i in UPPER_LIP_INNER + LOWER_LIP_INNER[1:-1]])
    mask = np.zeros(img.shape[:2], np.uint8)
    cv2.fillPoly(mask, [np.round(ring).astype(np.int32)], 255)
    mask = cv2.dilate(mask, np.ones((5, 5), np.uint8))
    filled = cv2.inpaint(img, mask, 7, cv2.INPAINT_TELEA)
    d = neutralizing_displacement(lm_px)
    return TwinCamera(filled, lm_px, 1.0, shading=0.0).render(
        np.column_stack([d, np.zeros(NUM_LANDMARKS)]))


def detect_landmarks(bgr: np.ndarray) -> np.ndarray | None:
    """(468, 3) x, y, z in pixels from MediaPipe FaceMesh on one image, or None (twin assets only:
    the vision service has its own detector)."""
    import mediapipe as mp

    with mp.solutions.face_mesh.FaceMesh(static_image_mode=True, max_num_faces=1,
                                         refine_landmarks=False) as fm:
        res = fm.process(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    if not res.multi_face_landmarks:
        return None
    h, w = bgr.shape[:2]
    return np.array([(p.x * w, p.y * h, p.z * w) for p in res.multi_face_landmarks[0].landmark])


def build_rest_face(identity: Identity, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(rest image BGR, rest landmarks (468, 3) px) of an identity at `size`x`size`."""
    img = crop_photo(load_photo(identity), identity, size)
    lm = detect_landmarks(img)
    if lm is None:
        raise RuntimeError(f"MediaPipe finds no face in the {identity.name} crop {identity.crop}")
    if identity.neutralize:
        img = neutral_photo(img, lm)
        lm2 = detect_landmarks(img)
        if lm2 is None:
            raise RuntimeError(f"MediaPipe finds no face in the neutralized {identity.name}")
        lm = lm2
    return img, lm


def rest_face(identity: str | Identity, size: int = 480) -> tuple[np.ndarray, np.ndarray]:
    """The identity's rest image and landmarks; the landmarks are cached under twin/assets/ (the
    detection is deterministic, and the twin then runs without MediaPipe)."""
    ident = IDENTITIES[identity] if isinstance(identity, str) else identity
    path = ASSETS / f"{ident.name}-{size}.npz"
    if path.exists():
        with np.load(path) as z:
            lm, photo_lm = z["rest_px"], z["photo_px"]
        img = crop_photo(load_photo(ident), ident, size)
        if ident.neutralize:
            img = neutral_photo(img, photo_lm)
        return img, lm
    img0 = crop_photo(load_photo(ident), ident, size)
    photo_lm = detect_landmarks(img0)
    img, lm = build_rest_face(ident, size)
    ASSETS.mkdir(exist_ok=True)
    np.savez(path, rest_px=lm.astype(np.float64), photo_px=photo_lm.astype(np.float64))
    return img, lm


def time_render(cam: TwinCamera, disps: list[np.ndarray]) -> float:
    """Mean ms per rendered frame over `disps`."""
    t = time.perf_counter()
    for d in disps:
        cam.render(d)
    return (time.perf_counter() - t) * 1000 / len(disps)
