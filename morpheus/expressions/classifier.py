"""An independent facial-expression classifier, trained on human faces, that we did not train:
face-api's expression network (npm `@vladmandic/face-api` 1.7.15, MIT licence; its weights ship
inside the package) behind the same package's SSD MobileNet face detector, run by Node.js on
TensorFlow.js's WebAssembly backend (`tools/js/read-expressions.cjs`). Nothing is downloaded at
run time; `make install` installs it (tools/setup-system.sh runs `npm ci` in tools/js).

It names seven expressions; ours are named after the paper's (fear, disgust), so its labels are
mapped: fearful -> fear, disgusted -> disgust."""
from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
JS_DIR = ROOT / "tools" / "js"
SCRIPT = JS_DIR / "read-expressions.cjs"
PACKAGE = JS_DIR / "node_modules" / "@vladmandic" / "face-api"
WASM = JS_DIR / "node_modules" / "@tensorflow" / "tfjs-backend-wasm"
# The classifier's labels, in our names (the paper's fear and disgust).
LABELS = ("neutral", "happy", "sad", "angry", "fear", "disgust", "surprised")
_THEIRS = {"fearful": "fear", "disgusted": "disgust"}
# Frames per Node process: one process loads the models once (~1 s) and reads the frames from a
# file, so a batch costs the file (480x480x3 = 0.7 MB a frame) and the models' start once.
BATCH = 200


class ClassifierMissing(RuntimeError):
    """The classifier is not installed; the message says how to install it."""


@dataclass(frozen=True)
class Reading:
    """What the classifier saw in one frame: no face, or a probability per label."""
    face: bool
    probs: dict[str, float] | None = None
    box: tuple[int, int, int, int] | None = None

    @property
    def label(self) -> str | None:
        return max(self.probs, key=self.probs.get) if self.probs else None


def missing_reason() -> str | None:
    """Why the classifier cannot run here, or None when it can."""
    if shutil.which("node") is None:
        return ("node is not installed: the expression classifier (tools/js) needs Node.js >= 18 "
                "(apt-get install nodejs npm, then make install)")
    for package in (PACKAGE, WASM):
        if not package.is_dir():
            return (f"tools/js/node_modules/{package.parent.name}/{package.name} is missing: run "
                    f"`npm ci` in tools/js (make install does it where npm exists)")
    return None


def parse_line(line: str) -> Reading:
    """One line of read-expressions.cjs's output as a Reading, in our label names."""
    d = json.loads(line)
    if not d.get("face"):
        return Reading(False)
    probs = {_THEIRS.get(k, k): float(v) for k, v in d["expressions"].items()}
    if set(probs) != set(LABELS):
        raise ValueError(f"the classifier answered labels {sorted(probs)}, expected {LABELS}")
    return Reading(True, probs, tuple(d["box"]))


def read_expressions(frames_bgr: list[np.ndarray], timeout_s: float = 600.0) -> list[Reading]:
    """The classifier's reading of each BGR frame (all of one size), in order."""
    reason = missing_reason()
    if reason:
        raise ClassifierMissing(reason)
    if not frames_bgr:
        return []
    h, w = frames_bgr[0].shape[:2]
    out: list[Reading] = []
    for start in range(0, len(frames_bgr), BATCH):
        batch = frames_bgr[start:start + BATCH]
        with tempfile.NamedTemporaryFile(suffix=".rgb") as f:
            for im in batch:
                if im.shape[:2] != (h, w):
                    raise ValueError(f"frame of {im.shape[1]}x{im.shape[0]} among {w}x{h} frames")
                f.write(np.ascontiguousarray(im[..., ::-1], np.uint8).tobytes())  # BGR -> RGB
            f.flush()
            res = subprocess.run(["node", str(SCRIPT), f.name, str(w), str(h)], cwd=JS_DIR,
                                 capture_output=True, text=True, timeout=timeout_s)
        if res.returncode != 0:
            raise RuntimeError(f"the expression classifier failed (exit {res.returncode}): "
                               f"{res.stderr.strip()[-800:]}")
        lines = [ln for ln in res.stdout.splitlines() if ln.startswith("{")]
        readings = [parse_line(ln) for ln in lines if '"done"' not in ln]
        if len(readings) != len(batch):
            raise RuntimeError(f"the expression classifier answered {len(readings)} of "
                               f"{len(batch)} frames: {res.stderr.strip()[-400:]}")
        out += readings
    return out
