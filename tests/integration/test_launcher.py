"""The launcher starts a router and services as separate processes and stops them cleanly."""
import threading
import time

import numpy as np
import pytest

from shared.launcher import Launcher, LaunchError, ProcessSpec
from shared.messages import BlendshapeFrame
from tests.support.fabric import free_port

ECHO = ProcessSpec("echo", ["-m", "tests.support.echo_service", "--robot-id", "testbot"])


def test_launcher_starts_router_and_service_streams_logs_and_stops_all():
    lines = []
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Launcher("testbot", endpoint, echo=lines.append) as launcher:
        launcher.start(ECHO)
        got = threading.Event()
        sub = launcher.session.declare_subscriber("morpheus/testbot/test/echo",
                                                  lambda s: got.set())
        time.sleep(0.3)
        launcher.session.put("morpheus/testbot/face/blendshapes",
                             BlendshapeFrame("u", 0, np.zeros(33, np.float32)).encode())
        assert got.wait(5)
        sub.undeclare()
        codes = launcher.stop_all()
    assert codes == {"echo": 0, "router": 0}
    assert any(l.startswith("[echo] ") and "running for robot 'testbot'" in l for l in lines)
    assert any(l.startswith("[router] router ready") for l in lines)


def test_a_service_that_dies_at_start_is_reported_with_its_last_lines():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bad = ProcessSpec("broken", ["-c", "import sys; print('cannot open /dev/ttyACM0'); sys.exit(3)"])
    with Launcher("testbot", endpoint, echo=lambda _: None) as launcher:
        with pytest.raises(LaunchError, match=r"(?s)broken exited with code 3.*cannot open"):
            launcher.start(bad)
