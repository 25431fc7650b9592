"""`morpheus bench actuation`: the 50 Hz loop's tick-period jitter under a 200 Hz frame flood.

It starts an in-process router, a virtual head (two boards on pseudo-terminals) and the actuation
service as its own process, floods live motor frames for `--seconds`, and reads the tick stamps the
service puts on every `servo/state` (taken at the start of each tick, at the source). The last line
is one JSON object: jitter_p50_ms, jitter_p99_ms, missed_ticks, bytes_per_frame (per board).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager


@contextmanager
def _router_and_client():
    """An in-process router on a free port and a client session on it."""
    from shared.zenoh_config import ZenohConfig, open_session

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    router = open_session(ZenohConfig.router(endpoint))
    try:
        client = open_session(ZenohConfig.client(endpoint))
        try:
            yield endpoint, client
        finally:
            client.close()
    finally:
        router.close()


def _wait_alive(session, key: str, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5)):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"the actuation service exited with {proc.returncode}:\n"
                               f"{proc.stdout.read()}")
        time.sleep(0.1)
    raise RuntimeError(f"the actuation service did not come up within {timeout:.0f} s")


def add_arguments(p) -> None:
    p.add_argument("--seconds", type=float, default=60.0, help="length of the flood (s)")
    p.add_argument("--flood-hz", type=float, default=200.0, help="live motor frames per second")
    p.add_argument("--robot", default=None, help="robot spec TOML (default: the 33-motor head)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--realtime-priority", type=int, default=0,
                   help="run the loop thread SCHED_FIFO at this priority (0: normal)")


def run(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from services.actuation.ticker import Ticker
    from shared.keys import Keys
    from shared.messages import MotorFrame, ServoState
    from shared.robot_spec import load_spec
    from shared.service import query_status
    from twin.servo_board import VirtualHead

    spec = load_spec(args.robot)
    keys = Keys(spec.robot_id)
    ids = np.array(spec.expression_ids, np.uint16)
    stamps: list[tuple[int, int]] = []
    recording = threading.Event()

    def on_state(sample) -> None:  # Zenoh thread: keep it to a decode and an append
        if recording.is_set():
            msg = ServoState.decode(sample.payload.to_bytes())
            stamps.append((msg.tick, msg.stamp_ns))

    with tempfile.TemporaryDirectory(prefix="morpheus-bench-") as tmp, \
            _router_and_client() as (endpoint, session), \
            VirtualHead(spec, f"{tmp}/ports", seed=args.seed) as head:
        ports = ",".join(f"{k}={v}" for k, v in head.ports.items())
        cmd = ["-m", "services.actuation", "--log-level", "WARNING", "--set", f"ports={ports}"]
        if args.robot:
            cmd += ["--robot", args.robot]
        if args.realtime_priority:
            cmd += ["--set", f"realtime_priority={args.realtime_priority}"]
        # A fresh interpreter (Zenoh sessions do not survive fork), like any deployed service.
        proc = subprocess.Popen([sys.executable, *cmd], env={**os.environ,
                                "MORPHEUS_ZENOH_CONNECT": endpoint, "PYTHONUNBUFFERED": "1"},
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        sub = session.declare_subscriber(keys.servo_state, on_state)
        try:
            _wait_alive(session, keys.alive("actuation"), proc)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                status = query_status(session, keys, "actuation")
                if status and status["actuation"]["running"]:
                    break
                time.sleep(0.1)
            else:
                raise RuntimeError("the actuation service never had every board running; see "
                                   "its log with --log-level DEBUG")
            missed_before = status["actuation"]["missed_ticks"]
            pub = session.declare_publisher(keys.motors)
            rng = np.random.default_rng(args.seed)
            phase = rng.uniform(0, 2 * np.pi, ids.size)
            flood = Ticker(args.flood_hz)
            n = int(args.seconds * args.flood_hz)
            recording.set()
            t_start = time.monotonic()
            for k in tqdm(range(n), desc="200 Hz frame flood" if args.flood_hz == 200 else
                          "frame flood", unit="frame", mininterval=1.0):
                flood.wait()
                t = time.monotonic() - t_start
                values = 0.5 + 0.4 * np.sin(2 * np.pi * 0.5 * t + phase)
                pub.put(MotorFrame("bench", k, ids, values.astype(np.float32),
                                   live=True).encode())
            recording.clear()
            pub.undeclare()
            status = query_status(session, keys, "actuation")["actuation"]
        finally:
            sub.undeclare()
            proc.send_signal(signal.SIGTERM)
            try:
                out, _ = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                out, _ = proc.communicate()
            rc = proc.returncode
        if rc != 0:
            raise RuntimeError(f"the actuation service exited with {rc}:\n{out[-2000:]}")

    ticks = np.array([t for t, _ in stamps])
    ns = np.array([s for _, s in stamps], dtype=np.int64)
    consecutive = np.diff(ticks) == 1  # a state dropped in transit leaves a gap: skip it
    period_ms = np.diff(ns)[consecutive] / 1e6
    dev = np.abs(period_ms - 1000.0 / status["rate_hz"])
    bpf = {name: b["bytes_per_frame"] for name, b in status["boards"].items()}
    print(f"ticks observed: {ticks.size} ({int((~consecutive).sum())} gaps in transit), "
          f"frames sent: {n}, accepted by actuation: {status['accepted']}, rejected: "
          f"{status['rejected_by_reason']}")
    print(f"tick period: mean {period_ms.mean():.4f} ms, max deviation {dev.max():.3f} ms; "
          f"worst-case bytes per frame {status['worst_bytes_per_frame']}")
    print(json.dumps({"jitter_p50_ms": round(float(np.percentile(dev, 50)), 4),
                      "jitter_p99_ms": round(float(np.percentile(dev, 99)), 4),
                      "missed_ticks": int(status["missed_ticks"] - missed_before),
                      "bytes_per_frame": bpf}))
    return 0
