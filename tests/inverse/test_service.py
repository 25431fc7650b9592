"""The inverse service in its own process, over a real in-process Zenoh router: blendshape frames
in, motor frames out on the same timeline; bad frames are counted, not fatal."""
import threading
import time

import numpy as np
import pytest

from services.inverse.config import InverseTrainConfig, SelfModelTrainConfig
from services.inverse.retarget import Retargeter
from services.inverse.selfmodel import train_selfmodel
from services.inverse.solvers import train_inverse
from shared.keys import Keys
from shared.messages import BlendshapeFrame, MotorFrame
from shared.robot_spec import ROBOTS_DIR, load_spec
from shared.service import query_status
from shared.virtual_face import default_rig
from tests.inverse.twin_data import twin_dataset
from tests.support.fabric import client_session, in_process_router, spawn, stop, wait_alive
from tests.support.wait import keep_sending, wait_until

SPEC_PATH = ROBOTS_DIR / "morpheus-16.toml"


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    d = tmp_path_factory.mktemp("inverse")
    spec = load_spec(SPEC_PATH)
    ds, _ = twin_dataset(spec, 400)
    model, _ = train_selfmodel(ds, spec, SelfModelTrainConfig(hidden=64, epochs=20, kernel_centres=200),
                               progress=False)
    model.save(d / "sm.pt", {"spec_hash": spec.spec_hash})
    net, _ = train_inverse(model, Retargeter(default_rig(), model.neutral_mm.numpy()), spec,
                           spec.start_norm(spec.expression_ids),
                           InverseTrainConfig(hidden=64, steps=50, batch=64, imagined_poses=0),
                           progress=False)
    net.save(d / "inv.pt", {"spec_hash": spec.spec_hash})
    return spec, d / "sm.pt", d / "inv.pt"


def test_frames_in_become_motor_frames_out_on_the_same_timeline(checkpoints):
    spec, sm, inv = checkpoints
    keys = Keys(spec.robot_id)
    with in_process_router() as endpoint, client_session(endpoint) as session:
        proc = spawn(["-m", "services.inverse", "--robot", str(SPEC_PATH), "--set",
                      f"selfmodel={sm}", "--set", f"inverse={inv}", "--set", "solver=refined"],
                     endpoint)
        try:
            wait_alive(session, keys.alive("inverse"), proc=proc)
            got: list[tuple[MotorFrame, float]] = []
            probed: list[MotorFrame] = []
            done = threading.Event()

            def on_motors(sample):
                m = MotorFrame.decode(sample.payload.to_bytes())
                if m.utterance_id != "utt-1":
                    probed.append(m)
                    return
                got.append((m, time.perf_counter()))
                if len(got) == 10:
                    done.set()

            sub = session.declare_subscriber(keys.motors, on_motors)
            t0 = 1_700_000_000_000_000_000
            # Our subscription reaches the inverse's publisher some time after we declare it:
            # probe with one-frame utterances until one comes back, and count from there.
            probes = keep_sending(
                lambda k: session.put(keys.blendshapes, BlendshapeFrame(
                    f"probe-{k}", 0, np.zeros(33, np.float32), t0_ns=t0, final=True).encode()),
                lambda: probed, 30, "the inverse never answered a probe frame")
            wait_until(lambda: query_status(session, keys, "inverse"), 10,
                       "the inverse did not solve every probe frame",
                       until=lambda st: st and st.get("solve_ms", {}).get("n") == probes)
            session.put(keys.blendshapes, b"\x93garbage")
            rng = np.random.default_rng(0)
            sent = {}
            for k in range(10):
                c = rng.uniform(0, 1, 33).astype(np.float32)
                sent[k] = time.perf_counter()
                session.put(keys.blendshapes, BlendshapeFrame("utt-1", k, c, t0_ns=t0, fps=30.0,
                                                              final=k == 9).encode())
                time.sleep(1 / 30)  # paces the frames at 30 fps (the stream, not a wait)
            if not done.wait(30):
                raise AssertionError(f"only frames {[m.frame_index for m, _ in got]} came back; "
                                     f"status {query_status(session, keys, 'inverse')}")
            frames = [m for m, _ in got]
            assert [m.frame_index for m in frames] == list(range(10))
            for m in frames:
                assert m.utterance_id == "utt-1" and m.t0_ns == t0 and m.fps == 30.0
                assert m.motor_ids.tolist() == list(spec.expression_ids)
                assert m.targets.min() >= 0 and m.targets.max() <= 1
            assert frames[-1].final and not frames[0].final
            latency_ms = [(t - sent[m.frame_index]) * 1e3 for m, t in got]
            # Loose: the suite shares 2 cores; `morpheus bench inverse` measures the real figure.
            assert np.median(latency_ms) < 200, latency_ms
            status = query_status(session, keys, "inverse")
            assert status["counters"]["rejected"][keys.blendshapes] == 1
            assert status["solver"] == "refined" and status["solve_ms"]["n"] == probes + 10
            sub.undeclare()
        finally:
            rc, out, _ = stop(proc)
        assert rc == 0, out


def test_missing_checkpoint_fails_at_start_with_the_command_that_makes_one(tmp_path):
    proc = spawn(["-m", "services.inverse", "--set", f"selfmodel={tmp_path / 'none.pt'}"])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "morpheus train selfmodel" in out
