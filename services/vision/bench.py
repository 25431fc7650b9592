"""`morpheus bench vision`: the twin camera's render time and the vision pipeline's frame rate on
480x480 twin frames of babbling poses, and how often MediaPipe finds the face in them.

Render and vision run in this one process, pinned to one core (`--cores all` to lift that), one
after the other per frame: render (face model + warp), JPEG encode (the twin's wire format), JPEG
decode + FaceMesh (what the vision service does per frame). The last line is one JSON object:
{"render_ms", "vision_fps", "detect_rate"}."""
from __future__ import annotations

import json
import os
import time


def add_arguments(p) -> None:
    p.add_argument("--samples", type=int, default=1000, help="babbling poses (default 1000)")
    p.add_argument("--identity", default="astronaut", help="twin identity: astronaut or hopper")
    p.add_argument("--seed", type=int, default=0, help="twin unit and plan seed")
    p.add_argument("--size", type=int, default=480, help="frame side in pixels (default 480)")
    p.add_argument("--cores", default="one", choices=("one", "all"),
                   help="pin the benchmark to one core (default), or use all")
    p.add_argument("--tracking", action="store_true",
                   help="MediaPipe tracking mode instead of static-image mode (the vision service's"
                        " default: the detector on every frame)")
    p.add_argument("--robot", default=None, help="robot spec TOML")


def run(args) -> int:
    import cv2
    import numpy as np
    from tqdm import tqdm

    from services.vision.babble import make_plan
    from services.vision.core import FaceMeshDetector
    from shared.messages import CameraFrame
    from shared.robot_spec import load_spec
    from twin.face import TwinFace

    if args.cores == "one" and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        cv2.setNumThreads(1)
    spec = load_spec(args.robot)
    face = TwinFace(spec, args.identity, args.seed, args.size)
    plan = make_plan(spec, args.samples, args.seed)
    cols = [spec.motor_ids.index(i) for i in plan.motor_ids]
    detector = FaceMeshDetector(static_image_mode=not args.tracking)
    render_s = vision_s = 0.0
    found = 0
    err = []
    for i in tqdm(range(len(plan)), desc="bench vision", unit="frame", mininterval=2.0):
        raw = face.rest_raw.copy()
        raw[cols] = spec.to_raw(plan.motor_ids, plan.commands[i])
        t = time.perf_counter()
        img = face.render(raw)
        render_s += time.perf_counter() - t
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        msg = CameraFrame(i, args.size, args.size, "jpeg", buf.tobytes())
        t = time.perf_counter()
        det = detector.detect(msg.image())
        vision_s += time.perf_counter() - t
        if det.face_present:
            found += 1
            err.append(np.linalg.norm(det.xy_px - face.expected_landmarks_px(raw), axis=1).mean())
    detector.close()
    n = len(plan)
    print(f"{n} babbling poses of the {args.identity} twin (seed {args.seed}), {args.size}x"
          f"{args.size}, {'one core' if args.cores == 'one' else 'all cores'}, MediaPipe "
          f"{'tracking' if args.tracking else 'static-image'} mode")
    if err:
        print(f"detected vs true landmark position: mean {np.mean(err) * face.mm_per_px:.2f} mm "
              f"({np.mean(err):.2f} px)")
    print(json.dumps({"render_ms": round(render_s / n * 1000, 3),
                      "vision_fps": round(n / vision_s, 1),
                      "detect_rate": round(found / n, 4)}))
    return 0
