"""`morpheus say "text" --emotion happy`: speak with that emotion's prosody and send it to audio2bs.

The text is synthesized by espeak-ng with the corpus's prosody for the emotion (pitch level and
range, rate, loudness, pauses, blended with neutral by --intensity), resampled to 16 kHz and
published as one Utterance on speech/utterance. With --wait it listens for the face/blendshapes
frames of that utterance and reports them; with --wav it also writes the audio (for playback in
step with the face).
"""
from __future__ import annotations

import argparse
import json
import uuid
from pathlib import Path

from shared.emotions import EMOTIONS
from shared.speech import SAMPLE_RATE
from shared.zenoh_config import add_zenoh_args, zenoh_config_from_args


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("text", help="what to say")
    p.add_argument("--emotion", default="neutral", choices=EMOTIONS,
                   help="prosody to speak with; audio2bs is told the same label")
    p.add_argument("--recognise", action="store_true",
                   help="send emotion 'auto': let audio2bs hear the emotion instead")
    p.add_argument("--intensity", type=float, default=1.0)
    p.add_argument("--voice", default="en-us+f2", help="espeak-ng voice, e.g. en-us+m3, en+f1")
    p.add_argument("--style", type=int, default=0)
    p.add_argument("--robot-id", default=None, help="default: the robot spec's id")
    p.add_argument("--robot", default=None, help="robot spec TOML (for its id)")
    p.add_argument("--wav", type=Path, default=None, help="also write the speech here")
    p.add_argument("--delay", type=float, default=0.5,
                   help="playback starts this many seconds from now (t0 of the utterance)")
    p.add_argument("--wait", type=float, default=0.0,
                   help="seconds to wait for the blendshape frames (0: send and exit)")
    add_zenoh_args(p)


def synthesize_utterance(text: str, emotion: str, intensity: float, voice: str):
    """(pcm int16 at 16 kHz, the prosody used)."""
    import numpy as np

    from services.audio2bs import features
    from services.audio2bs.corpus import prosody_for, word_timings
    from services.audio2bs.espeak import synthesize

    if not 0 <= intensity <= 1:
        raise ValueError(f"--intensity {intensity} must be in [0, 1]")
    prosody = prosody_for(voice, 0, emotion, intensity)
    # the emotion's word-by-word timing, as the training corpus speaks it (fixed seed: the same
    # text and emotion always sound the same)
    words = word_timings(text.split(), emotion, intensity, np.random.default_rng(0))
    speech = synthesize(text, prosody, words)
    pcm = features.resample(speech.pcm, speech.sample_rate)
    return np.round(np.clip(pcm, -1, 1) * 32767).astype(np.int16), prosody


def run(args: argparse.Namespace) -> int:
    import threading
    import time

    import zenoh

    from shared.keys import Keys
    from shared.messages import BlendshapeFrame, Utterance
    from shared.robot_spec import load_spec
    from shared.wire import now_ns
    from shared.zenoh_config import open_session

    pcm, prosody = synthesize_utterance(args.text, args.emotion, args.intensity, args.voice)
    if args.wav:
        import soundfile as sf

        sf.write(str(args.wav), pcm, SAMPLE_RATE)
    robot_id = args.robot_id or load_spec(args.robot).robot_id
    keys = Keys(robot_id)
    uid = f"say-{uuid.uuid4().hex[:8]}"
    msg = Utterance(uid, SAMPLE_RATE, pcm, emotion="auto" if args.recognise else args.emotion,
                    intensity=args.intensity, style=args.style,
                    t0_ns=now_ns() + int(args.delay * 1e9), text=args.text[:4096])
    frames, done = [], threading.Event()

    def on_frame(sample):  # Zenoh thread: decode and hand off only
        try:
            f = BlendshapeFrame.decode(sample.payload.to_bytes())
        except ValueError:
            return
        if f.utterance_id == uid:
            frames.append(f)
            if f.final:
                done.set()

    with open_session(zenoh_config_from_args(args)) as session:
        sub = session.declare_subscriber(keys.blendshapes, on_frame) if args.wait > 0 else None
        if sub is not None:
            time.sleep(0.2)  # let the subscription reach the router before the utterance
        session.put(keys.utterance, msg.encode(), congestion_control=zenoh.CongestionControl.BLOCK)
        if sub is not None:
            done.wait(args.wait)
            sub.undeclare()
    report = {"utterance_id": uid, "seconds": round(len(pcm) / SAMPLE_RATE, 3),
              "emotion": args.emotion, "voice": prosody.voice, "rate": prosody.rate,
              "pitch": prosody.pitch}
    if args.wait > 0:
        report["frames"] = len(frames)
        report["recognised"] = frames[-1].emotion if frames else None
        if not done.is_set():
            print(json.dumps(report))
            raise RuntimeError(f"no final blendshape frame within {args.wait} s: is audio2bs "
                               f"running (`morpheus audio2bs`) on robot {robot_id!r}?")
    print(json.dumps(report))
    return 0
