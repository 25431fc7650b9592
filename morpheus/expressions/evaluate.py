"""`morpheus eval expressions`: the paper's recognition test. Does a classifier trained on human
faces read the robot's expression as the one it was asked for?

Each sentence is spoken with each of happy, angry, disgust, fear and neutral (the control) and
performed as `morpheus perform` does it, through the real services (audio2bs -> inverse ->
actuation -> twin boards -> twin camera -> vision), in one deployment and one recording. The two
halves of each performance's video are scored: the robot (the camera frame the video shows, without
the landmarks drawn over it) and the virtual face (the rig's render, without its caption), at
`--frames` instants spread over the utterance, by an independent classifier
(morpheus/expressions/classifier.py: face-api's expression network, MIT, weights in its npm package).

A frame counts as recognised when the classifier's most probable label is the asked emotion; a
frame in which it finds no face counts as not recognised. The last line is one JSON object:
robot_accuracy and virtual_accuracy (per emotion and `mean` over the paper's four), neutral_read_as
(the label most often given to the neutral performances, with its share), and confusion (per
asked emotion, the share of frames given each label).
"""
from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from morpheus.expressions.classifier import LABELS, Reading
from morpheus.perform.loop_eval import SENTENCES, Utterance
from shared.speech import FPS

FOUR = ("happy", "angry", "disgust", "fear")  # the paper's four
EMOTIONS = (*FOUR, "neutral")
# The first and last 0.3 s of an utterance are the face leaving and returning to rest.
EDGE_S = 0.3


def add_arguments(p) -> None:
    from morpheus.perform.loop_eval import add_arguments as loop_arguments

    loop_arguments(p)  # the same performances as `morpheus eval loop`: emotions, sentences, head
    p.set_defaults(out="out/eval-expressions", sentences=2)
    p.add_argument("--frames", type=int, default=12,
                   help="frames scored per utterance and half (spread evenly over it)")
    p.add_argument("--twin-identity", default=None,
                   help="the twin's face (`[twin] identity`); default: its neutral identity "
                        "(twin.face.NEUTRAL_IDENTITY, hopper), the control's rest face reading "
                        "neutral; the twin's default (astronaut) smiles at rest")
    p.add_argument("--twin-folds", type=float, default=None,
                   help="the twin's skin folds (`[twin] folds`, 0..2; default: the twin's own, "
                        "off): 1 shows folds where the face model compresses the skin")


# -- scoring (pure: readings in, figures out) -----------------------------------------------------

def frame_labels(readings: list[Reading]) -> list[str]:
    """Each frame's label; `no_face` where the classifier found none."""
    return [r.label if r.face else "no_face" for r in readings]


def score_readings(labels: dict[str, list[str]]) -> dict:
    """Figures from the labels given to each asked emotion's frames (`labels[emotion]`):
    accuracy per emotion (share of its frames labelled as asked), `mean` over the paper's four
    that were asked, the confusion (per asked emotion, the share of frames per label) and what
    neutral was read as."""
    accuracy, confusion = {}, {}
    for emotion, got in labels.items():
        if not got:
            continue
        counts = Counter(got)
        accuracy[emotion] = round(counts[emotion] / len(got), 3)
        confusion[emotion] = {lab: round(n / len(got), 3) for lab, n in counts.most_common()}
    four = [accuracy[e] for e in FOUR if e in accuracy]
    accuracy["mean"] = round(float(np.mean(four)), 3) if four else None
    neutral = None
    if labels.get("neutral"):
        lab, n = Counter(labels["neutral"]).most_common(1)[0]
        neutral = {"label": lab, "share": round(n / len(labels["neutral"]), 3)}
    return {"accuracy": accuracy, "confusion": confusion, "neutral_read_as": neutral}


def scored_instants(n_frames: int, count: int) -> list[int]:
    """`count` blendshape frame indices spread evenly over an utterance of `n_frames`, without its
    first and last EDGE_S."""
    edge = int(round(EDGE_S * FPS))
    lo, hi = (edge, n_frames - 1 - edge) if n_frames > 2 * edge + 1 else (0, n_frames - 1)
    return sorted(set(np.linspace(lo, hi, count).round().astype(int).tolist()))


# -- the run ----------------------------------------------------------------------------------------

def _perform_all(spec, args, emotions, sentences, out: Path) -> list[Utterance]:
    from tqdm import tqdm

    from morpheus.perform.pipeline import Performer, Speech
    from services.audio2bs.say_cli import synthesize_utterance
    from shared.speech import SAMPLE_RATE

    twin = ["--set", f"identity={args.twin_identity}"]
    if args.twin_folds is not None:
        twin += ["--set", f"folds={args.twin_folds}"]
    stage_args = {} if args.connect else {"twin": twin}
    done = []
    with Performer(spec, args.robot, out, connect=args.connect, stage_args=stage_args,
                   echo=lambda line: None, zenoh_config=args.zenoh_config) as pf:
        pf.wait_for_face()
        for emotion, sentence in tqdm([(e, s) for s in sentences for e in emotions],
                                      desc="eval expressions", unit="utterance"):
            pcm, _ = synthesize_utterance(sentence, emotion, 1.0, args.voice)
            run = pf.perform(Speech(pcm, SAMPLE_RATE, sentence), emotion)
            done.append(Utterance(emotion, sentence, run.utterance_id, run.t0_ns, run.head.ok,
                                  run.head.reason))
    return done


def video_halves(session, u: Utterance, count: int, renderer=None) -> tuple[list, list]:
    """(virtual, robot) frames at `count` instants of utterance `u`, paired as performance.mp4
    pairs them: the rig's render of frame k (by `renderer`, default performance.mp4's) and the
    camera frame nearest its due time."""
    import cv2

    from morpheus.perform.outputs import camera_frames, virtual_renderer
    from morpheus.perform.session import blendshape_matrix

    coeffs = blendshape_matrix(session.for_utterance(u.utterance_id))
    if not len(coeffs):
        raise RuntimeError(f"utterance {u.utterance_id} ({u.emotion}) has no blendshape frames")
    renderer = renderer or virtual_renderer(480)
    cams, stamps = camera_frames(session)
    virtual, robot = [], []
    for k in scored_instants(len(coeffs), count):
        virtual.append(renderer.render(coeffs[k]))
        cam = cams[int(np.argmin(np.abs(stamps - (u.t0_ns + int(k / FPS * 1e9)))))]
        robot.append(cv2.resize(cam.image(), (480, 480)))
    return virtual, robot


def picture(path: Path, rows: dict[str, tuple[np.ndarray, np.ndarray, str, str]]) -> Path:
    """One row per emotion: the virtual face and the robot at the utterance's middle instant,
    each captioned with what the classifier read."""
    import cv2

    lines = []
    for emotion, (virtual, robot, v_label, r_label) in rows.items():
        tiles = []
        for img, who, lab in ((virtual, "virtual", v_label), (robot, "robot", r_label)):
            tile = cv2.resize(img, (240, 240))
            cv2.rectangle(tile, (0, 216), (240, 240), (0, 0, 0), -1)
            cv2.putText(tile, f"{emotion}: {who} read {lab}", (4, 233), cv2.FONT_HERSHEY_SIMPLEX,
                        0.42, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
        lines.append(np.hstack(tiles))
    cv2.imwrite(str(path), np.vstack(lines))
    return path


def run(args) -> int:
    from morpheus.expressions.classifier import missing_reason, read_expressions
    from morpheus.perform.session import load_session
    from shared.robot_spec import load_spec

    reason = missing_reason()
    if reason:  # before minutes of performing, not after
        raise RuntimeError(f"the expression classifier cannot run: {reason}")
    emotions = [e.strip() for e in args.emotions.split(",") if e.strip()]
    if not emotions or any(e not in EMOTIONS for e in emotions):
        raise ValueError(f"--emotions {args.emotions!r}: use some of {','.join(EMOTIONS)}")
    if not 1 <= args.sentences <= len(SENTENCES):
        raise ValueError(f"--sentences must be in 1..{len(SENTENCES)}")
    if not 1 <= args.frames <= 100:
        raise ValueError("--frames must be in 1..100")
    if args.twin_identity is None:
        from twin.face import NEUTRAL_IDENTITY

        args.twin_identity = NEUTRAL_IDENTITY
    spec = load_spec(args.robot)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    performed = _perform_all(spec, args, emotions, SENTENCES[:args.sentences], out)
    t_performed = time.monotonic()
    for u in performed:
        if not u.head_ok:
            print(f"not scored: {u.emotion} {u.sentence!r}: {u.head_reason}", file=sys.stderr)
    played = [u for u in performed if u.head_ok]
    if not played:
        raise RuntimeError("the head played none of the utterances: nothing to score")
    session = load_session(out / "session.mcap", spec.robot_id)
    from morpheus.perform.outputs import virtual_renderer

    renderer = virtual_renderer(480)  # built once: it loads the photo and its warp
    halves = [(u, *video_halves(session, u, args.frames, renderer)) for u in played]
    frames = [f for _, v, r in halves for f in (*v, *r)]
    readings = iter(read_expressions(frames))
    labels = {"virtual": {e: [] for e in emotions}, "robot": {e: [] for e in emotions}}
    rows, runs = {}, []
    for u, virtual, robot in halves:
        got = {"virtual": frame_labels([next(readings) for _ in virtual]),
               "robot": frame_labels([next(readings) for _ in robot])}
        for half in labels:
            labels[half][u.emotion] += got[half]
        runs.append({"emotion": u.emotion, "sentence": u.sentence, **got})
        if u.emotion not in rows:
            mid = len(robot) // 2
            rows[u.emotion] = (virtual[mid], robot[mid], got["virtual"][mid], got["robot"][mid])
    robot_fig, virtual_fig = score_readings(labels["robot"]), score_readings(labels["virtual"])
    figures = {"robot_accuracy": robot_fig["accuracy"],
               "virtual_accuracy": virtual_fig["accuracy"],
               "neutral_read_as": robot_fig["neutral_read_as"],
               "virtual_neutral_read_as": virtual_fig["neutral_read_as"],
               "confusion": robot_fig["confusion"],
               "virtual_confusion": virtual_fig["confusion"],
               "face": "a head" if args.connect else f"twin {args.twin_identity}",
               "twin_folds": None if args.connect else args.twin_folds,
               "utterances": len(performed), "utterances_played": len(played),
               "frames_per_half": args.frames, "labels": list(LABELS)}
    seconds = {"perform": round(t_performed - t_start, 1),
               "score": round(time.monotonic() - t_performed, 1)}
    pic = picture(out / "expressions.png", rows)
    (out / "report.json").write_text(json.dumps({"figures": figures, "runs": runs,
                                                 "seconds": seconds, "picture": str(pic)},
                                                indent=2))
    print(_table(figures))
    print(f"wrote {out}/: session.mcap, report.json, {pic.name} "
          f"({seconds['perform']:.0f} s performing, {seconds['score']:.0f} s scoring)")
    print(json.dumps({**{k: figures[k] for k in ("robot_accuracy", "virtual_accuracy",
                                                  "neutral_read_as", "confusion")},
                      "seconds": seconds}))
    return 1 if len(played) < len(performed) else 0


def _table(f: dict) -> str:
    lines = ["| asked | robot | virtual | robot read as |", "|---|---|---|---|"]
    for e, conf in f["confusion"].items():
        top = ", ".join(f"{lab} {share * 100:.0f} %" for lab, share in list(conf.items())[:3])
        v = f["virtual_accuracy"].get(e)
        lines.append(f"| {e} | {f['robot_accuracy'][e] * 100:.0f} % | "
                     f"{'-' if v is None else f'{v * 100:.0f} %'} | {top} |")
    r, v = f["robot_accuracy"]["mean"], f["virtual_accuracy"]["mean"]
    if r is not None:
        lines.append(f"mean over the four: robot {r * 100:.0f} %, virtual {v * 100:.0f} % "
                     f"(the paper's robot: 80 %)")
    return "\n".join(lines)


EVAL = {"expressions": ("the paper's recognition test: an independent classifier trained on human "
                        "faces reads each emotion's performance on the twin (robot and virtual "
                        "halves)", add_arguments, run)}
