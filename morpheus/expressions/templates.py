"""`morpheus eval templates`: can a person read the emotion templates themselves, before any
model or motor is involved?

Each emotion's expression template at intensity 1 is put on the rig (shared/virtual_face.py) and
drawn as the virtual face is drawn in performance.mp4 (the rig's neutral photograph deformed by
it, morpheus/perform/virtual_render.py), twice: still, and speaking (with a mid-vowel mouth, the
viseme "@"). The independent classifier (morpheus/expressions/classifier.py) reads each picture.
This is the ceiling of `morpheus eval expressions`' virtual half: a template that does not read
here cannot read in a performance.

    morpheus eval templates [--templates shipped|facs] [--rig-gain 1.5]
                            [--out docs/expressions-templates.jpg]

`--templates shipped` are the ground truth's (groundtruth.TEMPLATES, what audio2bs learns);
`facs` the FACS prototypes proposed on 22 Dec 2026 (groundtruth.FACS_TEMPLATES, not trained on).
`--rig-gain G` draws the expression shapes (EXPRESSION_SHAPES below: brows, the upper lid's
raise, cheeks, nose, lip corners, the upper lip's raise, the lips' press) at G times the rig's
amplitude; the speech shapes keep theirs. Last line, one JSON object: `template_accuracy` (the
share of the paper's four emotions x two poses read as asked), `per_emotion`, `read` (per emotion
and pose: the label and its probability), `neutral_read_as` (still and speaking).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from morpheus.expressions.evaluate import FOUR, frame_labels

if TYPE_CHECKING:
    from morpheus.expressions.classifier import Reading

SHOWN = ("neutral", *FOUR, "sad", "surprise")
POSES = ("still", "speaking")
SPEAKING_VISEME = "@"  # a mid vowel: jaw 0.28, lower lip 0.1


def add_arguments(p) -> None:
    p.add_argument("--templates", choices=("shipped", "facs"), default="shipped",
                   help="the ground truth's templates (shipped) or the proposed FACS prototypes")
    p.add_argument("--rig-gain", type=float, default=1.0,
                   help="the expression shapes' amplitude as a multiple of the rig's (0, 3]")
    p.add_argument("--out", type=Path, default=Path("docs/expressions-templates.jpg"),
                   help="the picture: each emotion still and speaking, with what was read")


def scaled_rig(rig_gain: float):
    """The default rig with its expression shapes' displacement fields times `rig_gain`."""
    from shared.blendshapes import EXPRESSION_SHAPES, INDEX
    from shared.virtual_face import VirtualFace, default_rig

    if not 0.0 < rig_gain <= 3.0:
        raise ValueError(f"--rig-gain {rig_gain} must be in (0, 3]")
    rig = default_rig()
    basis = rig.basis.copy()
    basis[[INDEX[n] for n in EXPRESSION_SHAPES]] *= rig_gain
    return VirtualFace(rig.neutral, basis, {**rig.meta, "expression_gain": rig_gain})


def template_poses(templates: str = "shipped") -> dict[tuple[str, str], np.ndarray]:
    """(emotion, pose) -> the (33,) coefficients drawn: the template, plus the vowel when
    speaking, clipped to the rig's [0, 1]."""
    from services.audio2bs.groundtruth import FACS_TEMPLATES, template_vector, viseme_vector

    table = {"shipped": None, "facs": FACS_TEMPLATES}[templates]
    mouth = viseme_vector(SPEAKING_VISEME)
    out = {}
    for emotion in SHOWN:
        t = template_vector(emotion, table)
        for pose in POSES:
            c = t + (mouth if pose == "speaking" else 0.0)
            out[(emotion, pose)] = np.clip(c, 0.0, 1.0).astype(np.float32)
    return out


def score(readings: dict[tuple[str, str], Reading]) -> dict:
    """The figures from the classifier's readings of `template_poses`."""
    read = {}
    labels = frame_labels(list(readings.values()))
    for ((emotion, pose), r), label in zip(readings.items(), labels):
        p = float(r.probs[label]) if r.face else 0.0
        read.setdefault(emotion, {})[pose] = {"label": label, "p": round(p, 3)}
    hits = [read[e][pose]["label"] == e for e in FOUR for pose in POSES]
    return {"template_accuracy": round(float(np.mean(hits)), 3),
            "per_emotion": {e: float(np.mean([read[e][p]["label"] == e for p in POSES]))
                            for e in FOUR},
            "neutral_read_as": {pose: read["neutral"][pose]["label"] for pose in POSES},
            "read": read}


def _picture(path: Path, frames: dict, figures: dict) -> None:
    import cv2

    rows = []
    for emotion in SHOWN:
        tiles = []
        for pose in POSES:
            tile = cv2.resize(frames[(emotion, pose)], (240, 240))
            got = figures["read"][emotion][pose]
            cv2.rectangle(tile, (0, 216), (240, 240), (0, 0, 0), -1)
            cv2.putText(tile, f"{emotion} {pose}: {got['label']} {got['p']:.2f}", (4, 233),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        rows.append(np.hstack(tiles))
    grid = np.vstack(rows)
    half = len(rows) // 2 + 1  # two columns of emotions: a picture wider than tall
    top, bottom = grid[:240 * half], grid[240 * half:]
    bottom = np.vstack([bottom, np.zeros((top.shape[0] - bottom.shape[0], *grid.shape[1:]),
                                         grid.dtype)])
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.hstack([top, bottom]), [cv2.IMWRITE_JPEG_QUALITY, 80])


def run(args) -> int:
    from morpheus.expressions.classifier import missing_reason, read_expressions
    from morpheus.perform.virtual_render import PhotoVirtualFace

    reason = missing_reason()
    if reason:
        print(f"morpheus eval templates: {reason}", file=sys.stderr)
        return 2
    poses = template_poses(args.templates)
    face = PhotoVirtualFace(rig=scaled_rig(args.rig_gain))
    frames = {k: face.render(c) for k, c in poses.items()}
    readings = dict(zip(frames, read_expressions(list(frames.values()))))
    figures = score(readings)
    _picture(args.out, frames, figures)
    for emotion in SHOWN:
        cells = "  ".join(f"{pose} {figures['read'][emotion][pose]['label']:>8} "
                          f"{figures['read'][emotion][pose]['p']:.2f}" for pose in POSES)
        print(f"{emotion:>9}: {cells}")
    print(f"picture: {args.out}")
    print(json.dumps({"templates": args.templates, "rig_gain": args.rig_gain, **figures}))
    return 0


EVAL = {"templates": ("each emotion's template on the virtual face, read by the independent "
                      "classifier (the ceiling of the expression test's virtual half)",
                      add_arguments, run)}
