"""Speak a sentence with an emotion on the head, end to end, and leave the evidence in a folder:

    morpheus perform --text "Kids are sitting by the door." --emotion happy --out out/demo
    morpheus perform --wav speech.wav --emotion auto --connect tcp/10.0.0.5:7447

Locally it starts a router, the recorder, the twin, actuation, vision, inverse and audio2bs as
separate processes and stops them afterwards; with --connect it uses a running deployment (a real
head included) and starts nothing. It writes performance.mp4 (virtual face beside the robot, the
speech muxed in), session.mcap (every stream), motors.csv (servo commands per tick), report.json
and summary.txt (per-stage latency, frames dropped, achieved-vs-target error per region)."""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np

from shared import lifeline
from shared.emotions import EMOTION_CONTROLS
from shared.speech import SAMPLE_RATE

log = logging.getLogger("morpheus.perform")


def add_arguments(p) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--text", help="the sentence to speak (synthesized with the emotion's prosody)")
    src.add_argument("--wav", help="a speech recording to perform (any rate; resampled to 16 kHz)")
    p.add_argument("--emotion", default="neutral", choices=EMOTION_CONTROLS,
                   help="emotion control; auto recognises it from the audio")
    p.add_argument("--intensity", type=float, default=1.0, help="0..1, scales the expression")
    p.add_argument("--style", type=int, default=0, help="personal style id")
    p.add_argument("--voice", default="en-us+f3", help="espeak-ng voice for --text")
    p.add_argument("--out", default="out/perform", help="output folder")
    p.add_argument("--robot", default=None, help="robot spec TOML")
    p.add_argument("--connect", default=None,
                   help="endpoint of a running deployment (a real head included): start none of "
                        "its services, only a local recorder for this run's files")
    p.add_argument("--zenoh-config", default=None,
                   help="Zenoh config with credentials (the operator identity of `morpheus "
                        "deploy init`) for a deployment with access control")
    p.add_argument("--lead", type=float, default=1.5,
                   help="seconds between sending the utterance and its playback start")
    p.add_argument("--live", action="store_true",
                   help="stream the speech as PCM chunks in real time (as from a microphone): "
                        "the head moves while the speech is still arriving")
    p.add_argument("--no-video", action="store_true", help="skip performance.mp4")
    p.add_argument("--quiet", action="store_true", help="do not stream the services' logs")


def load_wav(path: str) -> tuple[np.ndarray, int]:
    import librosa

    try:
        audio, sr = librosa.load(path, sr=SAMPLE_RATE, mono=True)
    except Exception as e:  # librosa/soundfile raise many kinds for unreadable files
        raise ValueError(f"cannot read {path} as audio ({e}); give a wav/flac/ogg file") from e
    if audio.size == 0:
        raise ValueError(f"{path} holds no audio")
    return (np.clip(audio, -1, 1) * 32767).astype(np.int16), SAMPLE_RATE


def speech_for(args):
    from morpheus.perform.pipeline import Speech

    if args.wav:
        pcm, sr = load_wav(args.wav)
        return Speech(pcm, sr, "")
    from services.audio2bs.say_cli import synthesize_utterance

    # With --emotion auto the speech is spoken neutrally and audio2bs must hear the emotion.
    prosody_emotion = "neutral" if args.emotion == "auto" else args.emotion
    pcm, _ = synthesize_utterance(args.text, prosody_emotion, args.intensity, args.voice)
    return Speech(pcm, SAMPLE_RATE, args.text)


def mm_per_px_from_models(spec) -> float | None:
    """The camera calibration `spec`'s self-model was trained with (mm per pixel at the face)."""
    try:
        from services.inverse.config import InverseConfig
        from services.inverse.selfmodel import SelfModel
    except ImportError as e:  # a host without the inverse extra: report pixels only
        log.warning("no camera calibration (%s): achieved-vs-target error left out", e)
        return None
    path = InverseConfig().selfmodel_path(spec)
    if not path.exists():
        log.warning("no camera calibration: %s is missing, so the achieved-vs-target error is "
                    "left out (`morpheus babble` then `morpheus train selfmodel` make it)", path)
        return None
    _, meta = SelfModel.load(path, spec)
    return float(meta["mm_per_px"])


def run(args) -> int:
    lifeline.interrupt_on_signals()  # SIGTERM and SIGHUP stop the stages as Ctrl-C does

    from tqdm import tqdm

    from morpheus.perform.outputs import (
        PERFORMANCE_FILES,
        keep_earlier_performance,
        write_outputs,
    )
    from morpheus.perform.pipeline import Performer
    from morpheus.perform.session import load_session
    from shared.robot_spec import load_spec

    spec = load_spec(args.robot)
    out = Path(args.out)
    speech = speech_for(args)
    earlier = keep_earlier_performance(out)
    if earlier is not None:
        print(f"the performance already in {out}/ was moved to {earlier}/", flush=True)
    print(f"speech: {speech.duration_s:.2f} s, emotion {args.emotion}", flush=True)
    echo = (lambda line: None) if args.quiet else (lambda line: tqdm.write(line))
    t_start = time.monotonic()
    with Performer(spec, args.robot, out, connect=args.connect, echo=echo,
                   zenoh_config=args.zenoh_config) as performer:
        print(f"pipeline up in {time.monotonic() - t_start:.1f} s", flush=True)
        performer.wait_for_face()
        bar = tqdm(total=round(speech.duration_s, 1), unit="s", desc="performing",
                   mininterval=0.5)

        def progress(t, playing):
            bar.n = round(min(max(t, 0.0), speech.duration_s), 1)
            bar.set_postfix_str("playing" if playing else "waiting for the first frame",
                                refresh=False)
            bar.update(0)  # redraws at most every mininterval

        if args.live:
            result = performer.perform_live(speech, args.emotion, args.intensity, args.style,
                                            progress=progress)
        else:
            result = performer.perform(speech, args.emotion, args.intensity, args.style,
                                       lead_s=args.lead, progress=progress)
        bar.close()
    session = load_session(out / "session.mcap", spec.robot_id)
    report = write_outputs(out, session, spec, result.utterance_id, result.t0_ns, speech.pcm,
                           speech.sample_rate, args.emotion, mm_per_px_from_models(spec),
                           video=not args.no_video, head=result.head)
    print((out / "summary.txt").read_text(), end="")
    files = [name for name in PERFORMANCE_FILES if (out / name).exists()]
    print(f"wrote {out}/: {', '.join(files)} ({time.monotonic() - t_start:.0f} s in all)")
    if not report["head_ok"]:
        # Loud: a still face is a failed performance, whatever the stages upstream sent.
        print(f"morpheus perform: failed: {report['head_reason']}", file=sys.stderr)
        return 1
    return 0 if report["frames"]["motor_frames"] else 1
