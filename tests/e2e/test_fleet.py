"""A fleet on one Zenoh network: three twin heads of two specs (the 33-motor head, the 16-motor head
and a second 16-motor head under another robot id), each with its own actuation, inverse and
recorder, and ONE audio2bs for all of them. Every head is given its own utterance at the same
time; each head's recording (one recorder per robot filter) shows its own motors moved for its own
utterance, and nothing of the others': no other utterance's frames or ticks, no other head's
motors."""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from morpheus.launcher import Launcher, ProcessSpec, free_port, service_spec
from morpheus.perform.pipeline import twin_stage_args
from morpheus.perform.session import load_session
from services.audio2bs import features as F
from services.audio2bs.say_cli import synthesize_utterance
from shared.keys import Keys
from shared.messages import ServoState, Utterance
from shared.robot_spec import ROBOTS_DIR, RobotSpec, load_spec
from tests.support.servo import carries_full_head, describe
from tests.support.wait import wait_until

pytestmark = pytest.mark.slow
SENTENCE = "Good morning, how are you?"
MOVED_RAW = 10.0  # an expression motor this far from its start while speaking has moved
READY_S = 120.0  # 13 processes starting on a loaded 2-core machine


@dataclass
class Head:
    spec: RobotSpec
    spec_path: Path
    models: list[str]  # inverse flags naming its self-model and inverse network ("" = shipped)
    utterance_id: str = ""


def _second_unit(spec_path: Path, robot_id: str, out: Path) -> Path:
    """A copy of a spec under another robot id (a second head built to the same design), with
    its twin face file beside it."""
    text = spec_path.read_text()
    old = f'id = "{load_spec(spec_path).robot_id}"'
    assert text.count(old) == 1, old
    copy = out / f"{robot_id}.toml"
    copy.write_text(text.replace(old, f'id = "{robot_id}"'))
    face = spec_path.with_suffix(".twin.toml").read_text()
    old = f'robot = "{load_spec(spec_path).robot_id}"'
    assert face.count(old) == 1, old
    copy.with_suffix(".twin.toml").write_text(face.replace(old, f'robot = "{robot_id}"'))
    return copy


def _tiny_models(specs: list[RobotSpec], out: Path) -> dict[str, list[str]]:
    """A small self-model and inverse network trained once for the 16-motor design and saved for
    each of its heads (their motors are the same; a checkpoint names its head's spec hash)."""
    from services.inverse.config import InverseTrainConfig, SelfModelTrainConfig
    from services.inverse.retarget import Retargeter
    from services.inverse.selfmodel import train_selfmodel
    from services.inverse.solvers import train_inverse
    from shared.virtual_face import default_rig
    from tests.inverse.twin_data import twin_dataset

    first = specs[0]
    ds, _ = twin_dataset(first, 800)
    model, _ = train_selfmodel(ds, first, SelfModelTrainConfig(hidden=64, epochs=60, kernel_centres=200),
                               progress=False)
    net, _ = train_inverse(model, Retargeter(default_rig(), model.neutral_mm.numpy()), first,
                           first.start_norm(first.expression_ids),
                           InverseTrainConfig(hidden=64, steps=600, batch=64, imagined_poses=0),
                           progress=False)
    flags = {}
    for spec in specs:
        sm, inv = out / f"{spec.robot_id}-selfmodel.pt", out / f"{spec.robot_id}-inverse.pt"
        model.save(sm, {"spec_hash": spec.spec_hash})
        net.save(inv, {"spec_hash": spec.spec_hash})
        flags[spec.robot_id] = ["--set", f"selfmodel={sm}", "--set", f"inverse={inv}"]
    return flags


class Ticks:
    """servo/state of one head, as the test sees it live (to know when its utterance played)."""

    def __init__(self, session, robot_id: str):
        self.raw: collections.deque = collections.deque()
        self.by_utterance: collections.Counter = collections.Counter()
        self.sub = session.declare_subscriber(Keys(robot_id).servo_state,
                                              lambda s: self.raw.append(s.payload.to_bytes()))

    def carrying(self, utterance_id: str) -> int:
        while self.raw:  # decoded here, off Zenoh's thread
            self.by_utterance[ServoState.decode(self.raw.popleft()).utterance_id] += 1
        return self.by_utterance[utterance_id]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    out = tmp_path_factory.mktemp("fleet")
    big, small = ROBOTS_DIR / "morpheus-33.toml", ROBOTS_DIR / "morpheus-16.toml"
    second = _second_unit(small, "morpheus16b", out)
    heads = [Head(load_spec(path), path, []) for path in (big, small, second)]
    assert len({h.spec.robot_id for h in heads}) == 3
    t = time.monotonic()
    flags = _tiny_models([h.spec for h in heads[1:]], out)
    for h in heads[1:]:
        h.models = flags[h.spec.robot_id]
    trained_s = time.monotonic() - t

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # Quiet: a process that fails is reported with its last lines by the launcher.
    launchers = [Launcher(h.spec.robot_id, endpoint, start_router=i == 0, echo=lambda _: None)
                 for i, h in enumerate(heads)]
    t = time.monotonic()
    try:
        for la in launchers:
            la.__enter__()
        # Every process of a phase is started before any is waited for: the waits overlap.
        phases = [["twin"], ["actuation", "inverse", "recorder"]]
        for phase in phases:
            for la, h in zip(launchers, heads):
                twin_dir = out / h.spec.robot_id
                twin_dir.mkdir(exist_ok=True)
                for stage in phase:
                    la.start(_stage(stage, h, twin_dir, out))
            if phase is phases[-1]:
                # The fleet's one audio2bs; its token (morpheus/*/alive/audio2bs) answers each.
                launchers[0].start(ProcessSpec("audio2bs", service_spec("audio2bs").argv,
                                               alive=False))
            for la in launchers:
                for run in list(la.running):
                    if run.spec.name in (*phase, "audio2bs"):
                        la.wait_alive(run)
        up_s = time.monotonic() - t
        yield heads, launchers, out, {"trained_s": trained_s, "up_s": up_s}
    finally:
        for la in reversed(launchers):  # the router (in the first) stops last
            la.stop_all()


def _stage(stage: str, h: Head, twin_dir: Path, out: Path) -> ProcessSpec:
    args = twin_stage_args(stage, str(h.spec_path), twin_dir)
    if stage == "twin":
        args += ["--set", "fps=2"]  # nobody watches the camera here: keep the cores for the rest
    elif stage == "inverse":
        args += h.models
    elif stage == "recorder":
        robot = h.spec.robot_id
        args = ["--output", str(out / f"{robot}.mcap"), "--robot-id", robot,
                "--filter", f"morpheus/{robot}/**"]
    return ProcessSpec(stage, service_spec(stage, args).argv, alive=False, ready_timeout=READY_S)


def test_each_head_plays_its_own_utterance_and_records_nothing_of_the_others(fleet):
    heads, launchers, out, times = fleet
    pcm, _ = synthesize_utterance(SENTENCE, "happy", 1.0, "en-us+f3")
    session = launchers[0].session
    ticks = [Ticks(session, h.spec.robot_id) for h in heads]
    # Where the speech got to, for a failure's message: frames seen per robot and stream.
    seen: collections.Counter = collections.Counter()
    watch = [session.declare_subscriber(Keys(h.spec.robot_id).stream(suffix),
                                        lambda _, k=(h.spec.robot_id, suffix): seen.update([k]))
             for h in heads for suffix in ("face/blendshapes", "face/motors")]
    # t0 0: each head plays its utterance as soon as the one audio2bs has decoded it. A common
    # t0 would have to leave room for all three decodes in a row (one audio2bs serves them one
    # after another), which a loaded machine does not always give.
    for h in heads:
        h.utterance_id = f"fleet-{h.spec.robot_id}"
        # BLOCK: three ~45 KB puts in a row overflow the session's queue within its default
        # DROP wait on a loaded machine (seen: the third never reached audio2bs).
        session.put(Keys(h.spec.robot_id).utterance,
                    Utterance(h.utterance_id, 16000, pcm, emotion="happy", t0_ns=0).encode(),
                    congestion_control=zenoh.CongestionControl.BLOCK)

    def played() -> dict[str, int]:
        return {h.spec.robot_id: t.carrying(h.utterance_id) for t, h in zip(ticks, heads)}

    def audio2bs_log(_) -> str:
        tail = next(r.tail for r in launchers[0].running if r.spec.name == "audio2bs")
        return f"ticks {played()}, frames {dict(seen)}; audio2bs said:\n" + "\n".join(tail)

    wait_until(lambda: all(played().values()), 30, "not every head started its utterance",
               every=0.2, show=audio2bs_log)
    # Played to the end: no tick has carried the utterances for half a second.
    last, quiet_since = played(), time.monotonic()
    while time.monotonic() - quiet_since < 0.5:
        time.sleep(0.1)
        if played() != last:
            last, quiet_since = played(), time.monotonic()
    decode_ms = [line for line in audio2bs_log(None).splitlines() if "frames" in line]
    for sub in [*watch, *(t.sub for t in ticks)]:
        sub.undeclare()
    for la in reversed(launchers):
        la.stop_all()  # the recorders finish their files
    n_frames = F.num_frames(len(pcm))
    others = {h.utterance_id for h in heads}
    print(f"models trained in {times['trained_s']:.1f} s, fleet up in {times['up_s']:.1f} s")
    print("\n".join(decode_ms))
    for h in heads:
        spec, mine = h.spec, h.utterance_id
        own = set(spec.motor_ids)
        rec = load_session(out / f"{spec.robot_id}.mcap", spec.robot_id)
        frames = [s.msg for s in rec.blendshapes]
        assert {f.utterance_id for f in frames} == {mine}, spec.robot_id
        assert len(frames) == n_frames, (spec.robot_id, len(frames), n_frames)
        motors = [s.msg for s in rec.motors]
        assert {f.utterance_id for f in motors} == {mine}, spec.robot_id
        assert all(f.motor_ids.tolist() == list(spec.expression_ids) for f in motors)
        states = [s.msg for s in rec.servo]
        # Its own motors, and only its own (a tick leaves out a board that is not up yet).
        strays = [describe(st) for st in states if not set(st.motor_ids.tolist()) <= own]
        assert not strays, f"{spec.robot_id} recorded motors of another head: {strays[:3]}"
        assert not {st.utterance_id for st in states} & (others - {mine}), spec.robot_id
        playing = [st for st in states if st.utterance_id == mine]
        assert playing, f"{spec.robot_id} never played {mine}"
        # While it spoke, every motor of its head was driven: the 33-motor head's ticks are not
        # a 16-motor head's.
        partial = [describe(st) for st in playing if not carries_full_head(st, spec)]
        assert not partial, f"{spec.robot_id} played on part of its head: {partial[:3]}"
        expr = [spec.motor_ids.index(i) for i in spec.expression_ids]
        start = np.array([spec.motor(i).start for i in spec.motor_ids], np.float64)[expr]
        moved = max(float(np.abs(st.raw[expr] - start).max()) for st in playing)
        print(f"{spec.robot_id}: {len(frames)} frames, {len(playing)} ticks playing, expression "
              f"motors up to {moved:.0f} raw from start")
        assert moved > MOVED_RAW, f"{spec.robot_id}'s motors did not move ({moved:.1f} raw)"
