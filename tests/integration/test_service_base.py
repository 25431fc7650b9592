"""The service base over a real in-process router, with the service in its own process."""
import signal
import threading
import time

import numpy as np
import pytest

from shared.keys import Keys
from shared.messages import BlendshapeFrame
from shared.service import query_status
from tests.support.fabric import (client_session, in_process_router, is_alive, spawn, stop,
                                  wait_alive)

K = Keys("testbot")
ECHO = ["-m", "tests.support.echo_service", "--robot-id", "testbot"]


@pytest.fixture
def fabric():
    with in_process_router() as endpoint, client_session(endpoint) as session:
        yield endpoint, session


def test_garbage_on_inputs_is_counted_and_the_service_keeps_serving(fabric):
    endpoint, session = fabric
    proc = spawn(ECHO, endpoint)
    try:
        wait_alive(session, K.alive("echo"), proc=proc)
        got = []
        done = threading.Event()

        def on_echo(sample):
            got.append(BlendshapeFrame.decode(sample.payload.to_bytes()))
            done.set()

        sub = session.declare_subscriber("morpheus/testbot/test/echo", on_echo)
        time.sleep(0.3)
        for junk in (b"", b"\xc1", b"not msgpack at all", b"\x81\xa1v\x01"):
            session.put(K.blendshapes, junk)
        session.put(K.blendshapes, BlendshapeFrame("u", 1, np.full(33, 0.5, np.float32)).encode())
        assert done.wait(5), "the service stopped serving after garbage"
        assert got[0].frame_index == 1001
        status = query_status(session, K, "echo")
        counters = status["counters"]
        assert counters["rejected"][K.blendshapes] == 4
        assert counters["received"][K.blendshapes] == 5
        assert counters["published"]["morpheus/testbot/test/echo"] == 1
        assert status["uptime_s"] > 0 and status["service"] == "echo"
        sub.undeclare()
    finally:
        stop(proc)


def test_sigterm_exits_cleanly_within_two_seconds(fabric):
    endpoint, session = fabric
    proc = spawn(ECHO, endpoint)
    wait_alive(session, K.alive("echo"), proc=proc)
    rc, out, seconds = stop(proc, signal.SIGTERM)
    assert rc == 0, out
    assert seconds < 2.0
    assert "echo: stopped" in out


def test_killing_a_service_removes_its_liveliness_token(fabric):
    endpoint, session = fabric
    proc = spawn(ECHO, endpoint)
    wait_alive(session, K.alive("echo"), proc=proc)
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 5
    while is_alive(session, K.alive("echo")) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not is_alive(session, K.alive("echo"))
