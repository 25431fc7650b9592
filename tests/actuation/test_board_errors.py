"""A Maestro that reports an error has sent its servos home (its guide, "Errors"): actuation says
so, counts it, reports it in its status, and resumes from where the board says the servos are,
through the start-up hold and ramp, never by jumping back. On the twin's boards, through real
pseudo-terminals."""
import logging
import os

import numpy as np
import pytest

from services.actuation.driver import make_driver_factory
from services.actuation.supervisor import RECOVERING, RUNNING, STARTUP, BoardLink
from shared.keys import Keys
from shared.robot_spec import load_spec
from shared.service import query_status
from tests.support.fabric import client_session, in_process_router, spawn, stop, wait_alive
from tests.support.wait import wait_until
from twin.servo_board import VirtualBoard, VirtualHead

SPEC = load_spec()
K = Keys(SPEC.robot_id)
LOG = "morpheus.actuation.supervisor"
STRAY = b"\x05"  # a data byte with no command: the Maestro flags a serial protocol error


def write_stray_byte(port: str) -> None:
    """A second writer on the board's line. A plain write-only fd: opening it with pyserial
    would flush the tty's input queue (and with it an answer on its way to actuation)."""
    fd = os.open(port, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, STRAY)
    finally:
        os.close(fd)


def _board_at(path):
    board = SPEC.board("maestro12")
    return board.__class__(**{**board.__dict__, "port": str(path)})


def test_a_board_error_is_counted_and_the_link_resumes_from_the_boards_home(tmp_path, caplog):
    caplog.set_level(logging.INFO, logger=LOG)
    board = _board_at(tmp_path / "b")
    with VirtualBoard(board, str(tmp_path / "b")) as vb:
        vb.sim.home_us[1] = 1200.0  # channel 1's home is a position (Control Center setting)
        link = BoardLink(board, [0, 1, 2], make_driver_factory(timeout_s=0.2),
                         startup_hold_s=0.05, health_period_s=0.05, health_answer_s=0.3,
                         health_lost_s=3.0, reconnect_min_s=0.02, reconnect_max_s=0.05)
        link.start()
        try:
            def poll(cond):
                return lambda: link.poll() is not None or cond()

            wait_until(poll(lambda: link.state == RUNNING), 10, "the link never ran",
                       every=0.01, show=lambda _: link.status())
            link.send({0: 1000.0, 1: 1000.0, 2: 1000.0})
            wait_until(lambda: vb.settled() and vb.targets_raw()[1] == 1000.0, 5,
                       "the board never took the frame")
            write_stray_byte(board.port)
            # The board went home at once: channel 1 to its home, the others off.
            wait_until(lambda: vb.targets_raw()[1] == 700.0, 5, "the board never went home")
            assert np.isnan(vb.targets_raw()[0])
            states, holding = set(), {}

            def resumed():
                got = link.poll()
                states.add(link.state)
                if got is not None:
                    holding.update(got)
                    return True
                return False

            wait_until(resumed, 10, "the link never resumed", every=0.01,
                       show=lambda _: link.status())
            assert RECOVERING in states and link.state == STARTUP
            assert holding == {1: 700.0}  # where the board says its servos are
            status = link.status()
            assert status["board_errors"] == 1 and status["losses"] == 0
            assert "serial protocol error" in status["last_board_error"]
            said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
            assert any("maestro12" in s and "servos home" in s for s in said), said
        finally:
            link.stop()


def test_actuation_reports_a_board_error_and_drives_the_head_back(tmp_path):
    with in_process_router() as ep, client_session(ep) as session, \
            VirtualHead(SPEC, tmp_path / "ports", seed=3) as head:
        ports = ",".join(f"{k}={v}" for k, v in head.ports.items())
        proc = spawn(["-m", "services.actuation", "--set", f"ports={ports}",
                      "--set", "health_period_s=0.1"], ep)
        try:
            wait_alive(session, K.alive("actuation"), proc=proc)

            def boards():
                return query_status(session, K, "actuation")["actuation"]["boards"]

            wait_until(boards, 15, "the boards never ran",
                       until=lambda b: {s["state"] for s in b.values()} == {"running"})
            # maestro12's face motors (25-30) rest at the start pose (idle life moves gaze,
            # neck and lids, so those are left out).
            face12 = [SPEC.motor_ids.index(i) for i in (25, 27, 28, 29, 30)]
            start = np.array([SPEC.motor(i).start for i in (25, 27, 28, 29, 30)], float)

            def at_start():
                return head.settled() and np.allclose(head.motor_targets_raw()[face12], start,
                                                      atol=1.0)

            wait_until(at_start, 10, "the head never settled at its start pose")
            write_stray_byte(head.ports["maestro12"])
            got = wait_until(boards, 10, "actuation never reported the board's error",
                             until=lambda b: b["maestro12"]["board_errors"] >= 1
                             and b["maestro12"]["state"] == "running")
            m12 = got["maestro12"]
            assert m12["board_errors"] == 1 and m12["losses"] == 0
            assert "serial protocol error" in m12["last_board_error"]
            assert got["maestro24"]["board_errors"] == 0  # the other board was not touched
            wait_until(at_start, 10, "the head never went back to its start pose",
                       show=lambda _: f"targets {head.motor_targets_raw()[face12]}")
        finally:
            rc, out, _ = stop(proc)
        assert rc == 0, out


def test_a_port_whose_pty_vanished_mid_health_check_is_a_lost_board_not_a_crash():
    """pyserial lets termios.error (not an OSError) out of reset_input_buffer when the other end
    of a pty closed (seen when a twin stopped under actuation's health check: actuation exited 1)."""
    import termios

    from services.actuation.driver import BoardLost, ServoDriver
    from shared.robot_spec import load_spec

    class VanishedPort:
        in_waiting = 0

        def write(self, data):
            return len(data)

        def read(self, size=1):
            return b""

        def reset_input_buffer(self):
            raise termios.error(5, "Input/output error")

        def close(self):
            pass

    board = load_spec().boards[0]
    driver = ServoDriver(board, VanishedPort())
    with pytest.raises(BoardLost, match="port failed"):
        driver.start_health_check([0])
    assert driver.line.broken  # the next connect opens the port afresh
