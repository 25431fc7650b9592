"""The twin's rest face per identity, captioned with what the independent classifier reads in it
(docs/expressions-rest.jpg):

    python -m morpheus.expressions.rest_picture [--out docs/expressions-rest.jpg]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def rest_faces_picture(out: Path, identities: tuple[str, ...] = ("astronaut", "hopper")) -> dict:
    import cv2

    from morpheus.expressions.classifier import read_expressions
    from shared.robot_spec import load_spec
    from twin.face import DEFAULT_IDENTITY, NEUTRAL_IDENTITY, TwinFace

    spec = load_spec()
    faces = [TwinFace(spec, name, seed=0) for name in identities]
    frames = [f.render(f.rest_raw) for f in faces]
    readings = read_expressions(frames)
    tiles, figures = [], {}
    for name, img, r in zip(identities, frames, readings):
        top = sorted(r.probs.items(), key=lambda kv: -kv[1])[:2] if r.face else []
        figures[name] = dict(top)
        tile = img.copy()
        cv2.rectangle(tile, (0, 430), (480, 480), (0, 0, 0), -1)
        role = "the default" if name == DEFAULT_IDENTITY else \
            "the neutral identity" if name == NEUTRAL_IDENTITY else "another"
        cv2.putText(tile, f"{name} at rest ({role})", (8, 450), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (255, 255, 255), 1, cv2.LINE_AA)
        text = ", ".join(f"{k} {v:.2f}" for k, v in top) if top else "no face found"
        cv2.putText(tile, f"classifier: {text}", (8, 472), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), np.hstack(tiles))
    return figures


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/expressions-rest.jpg"))
    args = p.parse_args()
    print(rest_faces_picture(args.out))


if __name__ == "__main__":
    main()
