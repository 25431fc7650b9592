"""`morpheus eval loop`: does the face show what it is asked? Measured through the real services.

Each emotion (the paper's four and neutral) speaks each sentence through audio2bs -> inverse ->
actuation -> twin (or a real head, with --connect) -> camera -> vision, in one deployment and one
recording. Per utterance, what was asked (the virtual displacement retargeted onto the head's own
rest face, as `morpheus perform` reports it) is compared with what the camera saw, per region:

- asked motion: mean distance of the asked landmarks from rest (mm);
- achieved error: mean distance of the seen landmarks from the asked ones (mm);
- closed: 1 - error / asked (1: on target, 0: no better than holding rest, < 0: worse).

The camera sees a motion some time after it was due (actuation, servo travel, camera, vision): that
lag is measured once for the whole run, as the shift that best lines up the asked and seen motion
over all utterances, and compensated before any error is computed. A picture per emotion shows
the virtual target, the robot as seen, and both sets of landmarks over the camera image.

The last line is one JSON object: closed_fraction (all regions, weighted by their asked motion),
closed_<region>, worse_than_rest_regions (regions whose error exceeded their asked motion, counted
over every utterance), lag_ms; and, from the head's self-model on the same frames
(loop_budget.py: where the loss is), believed_closed_fraction (what it says the commands sent
show) and ceiling_closed_fraction (the best it knows how to do).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.face_regions import REPORT_REGIONS
from shared.speech import FPS

EMOTIONS = ("happy", "angry", "fear", "disgust", "neutral")
SENTENCES = ("Look at the sky.",
             "Kids are sitting by the door, waiting for the rain to stop.",
             "I never thought we would see each other here again.")
# The lags searched: longer than any a working head has (servo travel is ~0.1-0.2 s), and a
# little negative, since actuation may send a frame ahead of its time to cover the servos' travel.
MIN_LAG_S, MAX_LAG_S = -0.2, 0.6
LAG_STEP_S = 0.01


@dataclass
class Utterance:
    """One performed utterance and what it needs for scoring."""
    emotion: str
    sentence: str
    utterance_id: str
    t0_ns: int
    head_ok: bool
    head_reason: str


def add_arguments(p) -> None:
    p.add_argument("--emotions", default=",".join(EMOTIONS),
                   help=f"comma-separated emotions (default {','.join(EMOTIONS)})")
    p.add_argument("--sentences", type=int, default=len(SENTENCES),
                   help=f"how many of the built-in sentences (1-{len(SENTENCES)})")
    p.add_argument("--out", default="out/eval-loop", help="folder for session.mcap, pictures, "
                                                          "report.json")
    p.add_argument("--robot", default=None, help="robot spec TOML")
    p.add_argument("--connect", default=None, help="endpoint of a running deployment (a real head)")
    p.add_argument("--zenoh-config", default=None, help="Zenoh config with credentials")
    p.add_argument("--voice", default="en-us+f3", help="espeak-ng voice")
    p.add_argument("--inverse-set", action="append", default=[], metavar="KEY=VALUE",
                   help="an inverse service setting for this run (solver, retarget, steps, ...; "
                        "repeatable): compare objectives on the same sentences")


# -- scoring (pure: arrays in, figures out) -------------------------------------------------------

def motion_trace(landmarks: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """(T,) mean distance from rest per frame; NaN where the frame has no face."""
    return np.linalg.norm(landmarks - rest, axis=-1).mean(axis=-1)


def best_lag(asked: list[np.ndarray], seen_at_lag: list[list[np.ndarray]],
             lags_s: np.ndarray) -> tuple[float, float]:
    """The lag whose seen motion correlates best with the asked motion, pooled over utterances
    (each trace z-scored on its own, so a loud utterance does not decide alone).
    `asked[i]` is utterance i's asked trace, `seen_at_lag[i][j]` its seen trace sampled
    `lags_s[j]` later. Returns (lag_s, correlation)."""
    def z(x):
        s = np.nanstd(x)
        return (x - np.nanmean(x)) / s if s > 1e-9 else np.zeros_like(x)

    scores = []
    for j in range(len(lags_s)):
        a = np.concatenate([z(x) for x in asked])
        b = np.concatenate([z(runs[j]) for runs in seen_at_lag])
        ok = np.isfinite(a) & np.isfinite(b)
        scores.append(float(np.mean(a[ok] * b[ok])) if ok.sum() > 10 else -np.inf)
    j = int(np.argmax(scores))
    return float(lags_s[j]), scores[j]


def closed_figures(asked_mm: dict[str, float], error_mm: dict[str, float]) -> dict:
    """closed_<region> = 1 - error/asked; closed_fraction weighted by the asked motion."""
    out = {}
    for r in REPORT_REGIONS:
        a, e = asked_mm[r], error_mm[r]
        out[f"closed_{r}"] = round(1.0 - e / a, 3) if a > 1e-9 else None
    total_asked = sum(asked_mm[r] for r in REPORT_REGIONS)
    out["closed_fraction"] = round(
        sum(asked_mm[r] - error_mm[r] for r in REPORT_REGIONS) / total_asked, 3) \
        if total_asked > 1e-9 else None
    return out


def worse_than_rest(asked_mm: dict[str, float], error_mm: dict[str, float]) -> list[str]:
    return [r for r in REPORT_REGIONS if error_mm[r] > asked_mm[r]]


# -- the run ----------------------------------------------------------------------------------------

def _perform_all(spec, args, emotions, sentences, out: Path) -> list[Utterance]:
    from tqdm import tqdm

    from morpheus.perform.pipeline import Performer, Speech
    from services.audio2bs.say_cli import synthesize_utterance
    from shared.speech import SAMPLE_RATE

    done = []
    stage_args = {"inverse": [a for kv in args.inverse_set for a in ("--set", kv)]}
    with Performer(spec, args.robot, out, connect=args.connect, echo=lambda line: None,
                   zenoh_config=args.zenoh_config, stage_args=stage_args) as performer:
        performer.wait_for_face()
        jobs = [(e, s) for s in sentences for e in emotions]
        for emotion, sentence in tqdm(jobs, desc="eval loop", unit="utterance"):
            pcm, _ = synthesize_utterance(sentence, emotion, 1.0, args.voice)
            run = performer.perform(Speech(pcm, SAMPLE_RATE, sentence), emotion)
            done.append(Utterance(emotion, sentence, run.utterance_id, run.t0_ns, run.head.ok,
                                  run.head.reason))
    return done


def _mm_per_px(spec) -> float:
    from morpheus.perform.cli import mm_per_px_from_models

    mm = mm_per_px_from_models(spec)
    if not mm:
        raise RuntimeError("no camera calibration: the self-model checkpoint is missing "
                           "(`morpheus train selfmodel`)")
    return mm


def _selfmodel(spec, inverse_set: list[str] | None = None):
    """The self-model the inverse service runs with (the head's own, or the one --inverse-set
    names), for the report's model view; None (with a warning) when the checkpoint cannot be
    read, since the measurement itself does not need it."""
    from services.inverse.config import InverseConfig
    from services.inverse.selfmodel import CheckpointError, SelfModel
    from shared.config import load_config, parse_sets

    path = load_config(InverseConfig, overrides=parse_sets(inverse_set)).selfmodel_path(spec)
    try:
        model, _ = SelfModel.load(path, spec)
    except (OSError, CheckpointError, ValueError) as e:
        print(f"eval loop: no self-model view ({path}: {e})", file=sys.stderr)
        return None
    return model.eval()


def score(session, utterances: list[Utterance], mm_per_px: float, selfmodel=None,
          rest_commands: np.ndarray | None = None) -> dict:
    """The loop's figures from a recording. With the head's `selfmodel` (and its rest commands)
    the report adds what that model believes of the same frames (loop_budget.py)."""
    from morpheus.perform.loop_budget import RegionTally, budget, motor_matrix
    from morpheus.perform.outputs import detected_track
    from morpheus.perform.session import blendshape_matrix
    from services.inverse.retarget import Retargeter
    from shared.virtual_face import default_rig

    rig = default_rig()
    lags = np.round(np.arange(MIN_LAG_S, MAX_LAG_S + 1e-9, LAG_STEP_S), 3)
    played = [u for u in utterances if u.head_ok]
    if not played:
        raise RuntimeError("the head played none of the utterances: nothing to measure "
                           f"({utterances[0].head_reason if utterances else 'none performed'})")
    per = []  # (utterance, targets_mm, rest_px, tracks at each lag)
    for u in played:
        coeffs = blendshape_matrix(session.for_utterance(u.utterance_id))
        if not len(coeffs):
            raise RuntimeError(f"utterance {u.utterance_id} ({u.emotion}) has no blendshape "
                               f"frames in the recording")
        _, rest_px = detected_track(session, u.t0_ns, len(coeffs))
        targets = Retargeter(rig, rest_px * mm_per_px).targets_mm(coeffs)
        tracks = [detected_track(session, u.t0_ns + int(lag * 1e9), len(coeffs))[0]
                  for lag in lags]
        per.append((u, targets, rest_px, tracks))
    asked_traces = [motion_trace(t, rest * mm_per_px) for _, t, rest, _ in per]
    seen_traces = [[motion_trace(tr * mm_per_px, rest * mm_per_px) for tr in tracks]
                   for _, _, rest, tracks in per]
    lag_s, corr = best_lag(asked_traces, seen_traces, lags)
    j = int(np.argmin(np.abs(lags - lag_s)))
    seen = RegionTally()
    worse, runs, believed = 0, [], []
    for (u, targets, rest, tracks) in per:
        track = tracks[j]
        ok = ~np.isnan(track).any(axis=(1, 2))
        if not ok.any():
            runs.append({"emotion": u.emotion, "sentence": u.sentence, "frames": 0})
            continue
        if selfmodel is not None:
            sent = motor_matrix([s.msg for s in session.for_utterance(u.utterance_id).motors],
                                selfmodel.motor_ids, rest_commands, len(targets))
            believed.append((targets[ok] - rest * mm_per_px, sent[ok]))
        asked, err = seen.add(track[ok] * mm_per_px, targets[ok], rest * mm_per_px)
        bad = worse_than_rest(asked, err)
        worse += len(bad)
        n = int(ok.sum())
        runs.append({"emotion": u.emotion, "sentence": u.sentence, "frames": n,
                     "asked_motion_mm": {k: round(v, 3) for k, v in asked.items()},
                     "error_mm": {k: round(v, 3) for k, v in err.items()},
                     "worse_than_rest": bad, **closed_figures(asked, err)})
    if not seen.frames:
        raise RuntimeError("vision saw no face during any utterance: nothing to compare")
    asked_mm, error_mm = seen.means()
    figures = closed_figures(asked_mm, error_mm)
    model_view = {}
    for name, tally in (budget(selfmodel, believed, rest_commands) if believed else {}).items():
        model_view[name] = {**closed_figures(*tally.means()),
                            "error_mm": {r: round(v, 3) for r, v in tally.means()[1].items()}}
        figures[f"{name}_closed_fraction"] = model_view[name]["closed_fraction"]
    return {"figures": {**figures,
                        "closed_all_landmarks": round(1 - error_mm["all"] / asked_mm["all"], 3),
                        "worse_than_rest_regions": worse, "lag_ms": round(lag_s * 1000),
                        "lag_correlation": round(corr, 3), "utterances": len(utterances),
                        "utterances_played": len(played), "frames": seen.frames},
            "asked_motion_mm": {k: round(v, 3) for k, v in asked_mm.items()},
            "error_mm": {k: round(v, 3) for k, v in error_mm.items()},
            "self_model_view": model_view, "runs": runs, "_per": per, "_lag_index": j}


def picture(path: Path, session, u: Utterance, targets_mm: np.ndarray, rest_px: np.ndarray,
            track_px: np.ndarray, lag_s: float, mm_per_px: float) -> Path:
    """Virtual target | robot as seen, with its landmarks | both sets over the camera image
    (green asked, red seen), at the frame where the most motion was asked."""
    import cv2

    from morpheus.perform.outputs import virtual_renderer
    from shared.face_render import draw_landmarks

    asked = motion_trace(targets_mm, rest_px * mm_per_px)
    k = int(np.argmax(asked))
    coeffs = _coeffs_at(session, u, k)
    # the same virtual face as performance.mp4's left half (the target on the neutral's photo)
    left = virtual_renderer(480).render(coeffs, f"virtual target  {u.emotion}")
    cams = [x.msg for x in session.camera]
    stamps = np.array([c.stamp_ns for c in cams])
    t = u.t0_ns + int((k / FPS + lag_s) * 1e9)
    cam = cams[int(np.argmin(np.abs(stamps - t)))]
    img = cam.image()
    scale = 480.0 / cam.width
    img = cv2.resize(img, (480, 480))
    seen = track_px[k]
    middle = draw_landmarks(img.copy(), None if np.isnan(seen).any() else seen * scale,
                            f"robot as seen  +{lag_s * 1000:.0f} ms")
    overlay = (img * 0.6).astype(np.uint8)
    for xy, colour in ((targets_mm[k] / mm_per_px * scale, (60, 220, 60)),
                       (None if np.isnan(seen).any() else seen * scale, (60, 60, 230))):
        if xy is None:
            continue
        for x, y in xy:
            cv2.circle(overlay, (int(round(x)), int(round(y))), 1, colour, -1, cv2.LINE_AA)
    cv2.putText(overlay, "asked (green) vs seen (red)", (10, 470), cv2.FONT_HERSHEY_SIMPLEX,
                0.5, (255, 255, 255), 1, cv2.LINE_AA)
    cv2.imwrite(str(path), np.hstack([left, middle, overlay]))
    return path


def _coeffs_at(session, u: Utterance, k: int) -> np.ndarray:
    from morpheus.perform.session import blendshape_matrix

    coeffs = blendshape_matrix(session.for_utterance(u.utterance_id))
    return coeffs[min(k, len(coeffs) - 1)]


def run(args) -> int:
    from morpheus.perform.session import load_session
    from shared.robot_spec import load_spec

    emotions = [e.strip() for e in args.emotions.split(",") if e.strip()]
    unknown = [e for e in emotions if e not in EMOTIONS]
    if unknown or not emotions:
        raise ValueError(f"--emotions {args.emotions!r}: use some of {','.join(EMOTIONS)}")
    if args.connect and args.inverse_set:
        raise ValueError("--inverse-set configures the inverse service this command starts; with "
                         "--connect, set it on the running head's inverse service instead")
    if not 1 <= args.sentences <= len(SENTENCES):
        raise ValueError(f"--sentences must be in 1..{len(SENTENCES)}")
    spec = load_spec(args.robot)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mm_per_px = _mm_per_px(spec)
    t_start = time.monotonic()
    utterances = _perform_all(spec, args, emotions, SENTENCES[:args.sentences], out)
    failed = [u for u in utterances if not u.head_ok]
    for u in failed:
        print(f"not scored: {u.emotion} {u.sentence!r}: {u.head_reason}", file=sys.stderr)
    session = load_session(out / "session.mcap", spec.robot_id)
    selfmodel = _selfmodel(spec, args.inverse_set)
    result = score(session, utterances, mm_per_px, selfmodel,
                   spec.start_norm(selfmodel.motor_ids) if selfmodel is not None else None)
    per, j = result.pop("_per"), result.pop("_lag_index")
    lag_s = result["figures"]["lag_ms"] / 1000
    pictures = {}
    for emotion in emotions:
        first = next(((u, t, r, tr) for u, t, r, tr in per if u.emotion == emotion), None)
        if first is not None:
            u, targets, rest, tracks = first
            pictures[emotion] = str(picture(out / f"loop-{emotion}.png", session, u, targets,
                                            rest, tracks[j], lag_s, mm_per_px))
    result["pictures"] = pictures
    result["seconds"] = round(time.monotonic() - t_start, 1)
    (out / "report.json").write_text(json.dumps(result, indent=2))
    print(_table(result))
    print(f"wrote {out}/: session.mcap, report.json, {len(pictures)} pictures "
          f"({result['seconds']:.0f} s)")
    print(json.dumps(result["figures"]))
    return 1 if failed else 0


def _table(result: dict) -> str:
    lines = ["| region | asked motion (mm) | achieved error (mm) | closed |", "|---|---|---|---|"]
    f = result["figures"]
    for r in (*REPORT_REGIONS, "all"):
        a, e = result["asked_motion_mm"][r], result["error_mm"][r]
        closed = f.get(f"closed_{r}") if r != "all" else f["closed_all_landmarks"]
        lines.append(f"| {r} | {a:.2f} | {e:.2f} | "
                     f"{'-' if closed is None else f'{closed * 100:.0f} %'} |")
    lines.append(f"lag {f['lag_ms']} ms (correlation {f['lag_correlation']}), "
                 f"{f['worse_than_rest_regions']} region(s) worse than rest over "
                 f"{f['utterances_played']} utterances")
    view = result.get("self_model_view") or {}
    if view:
        def pct(x):
            return "-" if x is None else f"{x * 100:.0f} %"

        lines += ["", "closed, seen against the self-model's view of the same frames:",
                  "| region | seen | believed (commands sent) | ceiling (best it knows) |",
                  "|---|---|---|---|"]
        for r in (*REPORT_REGIONS, "fraction"):
            key = f"closed_{r}"
            lines.append(f"| {r} | {pct(f.get(key))} | {pct(view['believed'].get(key))} | "
                         f"{pct(view['ceiling'].get(key))} |")
    return "\n".join(lines)


EVAL = {"loop": ("the face against what it was asked, per region, through the real services "
                 "on the twin (or a head)", add_arguments, run)}
