"""The twin as a process: virtual boards on pseudo-terminals that move the rendered face when real
Maestro bytes arrive, and camera/frame at 30 fps."""
import threading
import time

import numpy as np
import serial

from shared.keys import Keys
from shared.messages import CameraFrame
from shared.robot_spec import load_spec
from tests.support.fabric import client_session, in_process_router, spawn, stop, wait_alive

SPEC = load_spec()
K = Keys(SPEC.robot_id)


def maestro_set_target(channel: int, raw: float) -> bytes:
    qus = int(round((500 + raw) * 4))
    return bytes([0x84, channel, qus & 0x7F, (qus >> 7) & 0x7F])


def test_twin_serves_ports_and_frames_that_follow_the_servo_bytes(tmp_path):
    links, ports_file = tmp_path / "links", tmp_path / "ports.toml"
    with in_process_router() as endpoint, client_session(endpoint) as session:
        proc = spawn(["-m", "twin", "--set", f"link_dir={links}", "--set",
                      f"ports_file={ports_file}"], endpoint)
        try:
            wait_alive(session, K.alive("twin"), timeout=60, proc=proc)
            text = ports_file.read_text()
            for b in SPEC.boards:
                assert f'{b.name} = "{links / b.name}"' in text
            frames, lock = [], threading.Lock()

            def on_frame(sample):
                with lock:
                    frames.append(CameraFrame.decode(sample.payload.to_bytes()))

            sub = session.declare_subscriber(K.camera_frame, on_frame)
            time.sleep(2.0)
            with lock:
                n = len(frames)
                rest = frames[-1].image()
            assert 40 <= n <= 70, f"{n} frames in 2 s, expected ~60 at 30 fps"
            assert rest.shape == (480, 480, 3)
            jaw = SPEC.motor(23)
            with serial.Serial(str(links / jaw.board), timeout=0.5) as port:
                port.write(maestro_set_target(jaw.channel, jaw.lower))  # mouth open
                port.flush()
                time.sleep(0.5)
            with lock:
                opened = frames[-1].image()
            sub.undeclare()
            diff = np.abs(opened.astype(int) - rest.astype(int)).mean(axis=2)
            ys, xs = np.nonzero(diff > 40)
            assert len(ys) > 300, "the jaw command did not change the picture"
            assert ys.mean() > 240, "the change is not in the lower face"
        finally:
            rc, out, _ = stop(proc)
        assert rc == 0, out
        assert "twin ports maestro24=" in out
