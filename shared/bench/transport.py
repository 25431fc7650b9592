"""`morpheus bench transport`: what the fabric costs, across processes, through a router.

The router runs in this process (as `morpheus router` would); the publisher and the subscriber
are two more fresh interpreters. Latency: each payload carries the publisher's CLOCK_MONOTONIC
time (system-wide on Linux, so comparable across processes on one host), and the subscriber's
callback subtracts it on arrival; messages are paced (default 500/s) so that the figure is latency,
not queueing. Throughput: 200-byte messages as fast as the publisher can put them, BLOCK
congestion control (nothing dropped), counted from the first to the last arrival.
Publishers use the same settings as the service base (BLOCK, not express).
"""
from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import threading
import time

KEY = "morpheus/bench/transport"
STAMP = struct.Struct("<qq")  # sequence number, CLOCK_MONOTONIC ns at put


def add_arguments(p) -> None:
    p.add_argument("--count", type=int, default=3000, help="latency messages per size")
    p.add_argument("--warmup", type=int, default=300, help="latency messages discarded first")
    p.add_argument("--rate", type=float, default=500.0, help="latency messages per second")
    p.add_argument("--throughput-count", type=int, default=200_000,
                   help="200-byte messages for the throughput run")
    p.add_argument("--express", action="store_true",
                   help="publish with express=True (no batching) instead of the service default")


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    if not s:
        return float("nan")
    k = (len(s) - 1) * q
    lo = int(k)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


# -- the two child roles -------------------------------------------------------------------------
def _subscriber(connect: str, mode: str, count: int, warmup: int) -> None:
    from shared.zenoh_config import ZenohConfig, open_session

    session = open_session(ZenohConfig.client(connect))
    lat_us: list[float] = []
    arrivals = {"n": 0, "first": 0, "last": 0}
    done = threading.Event()
    expected = count + warmup if mode == "latency" else count

    def on_latency(sample):
        now = time.monotonic_ns()
        seq, sent = STAMP.unpack_from(sample.payload.to_bytes())
        if seq >= warmup:
            lat_us.append((now - sent) / 1e3)
        arrivals["n"] += 1
        if arrivals["n"] >= expected:
            done.set()

    def on_count(sample):
        now = time.monotonic_ns()
        if arrivals["n"] == 0:
            arrivals["first"] = now
        arrivals["n"] += 1
        arrivals["last"] = now
        if arrivals["n"] >= expected:
            done.set()

    try:
        sub = session.declare_subscriber(KEY, on_latency if mode == "latency" else on_count)
        print("ready", flush=True)
        last_n, idle_since = -1, time.monotonic()
        while not done.wait(0.2):  # give up after 3 s without progress
            if arrivals["n"] != last_n:
                last_n, idle_since = arrivals["n"], time.monotonic()
            elif time.monotonic() - idle_since > 3.0:
                break
        sub.undeclare()
    finally:
        session.close()
    span = (arrivals["last"] - arrivals["first"]) / 1e9
    print(json.dumps({"received": arrivals["n"], "expected": expected, "latency_us": lat_us,
                      "msgs_per_s": (arrivals["n"] - 1) / span if span > 0 else 0.0}), flush=True)


def _publisher(connect: str, size: int, count: int, rate: float, express: bool) -> None:
    import zenoh

    from shared.zenoh_config import ZenohConfig, open_session

    session = open_session(ZenohConfig.client(connect))
    try:
        pub = session.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK,
                                        express=express)
        deadline = time.monotonic() + 10
        while not pub.matching_status.matching:
            if time.monotonic() > deadline:
                sys.exit("bench publisher: no subscriber matched within 10 s")
            time.sleep(0.01)
        time.sleep(0.2)  # routes settle
        buf = bytearray(max(size, STAMP.size))
        if rate > 0:
            t0 = time.monotonic()
            for i in range(count):
                due = t0 + i / rate
                while (delay := due - time.monotonic()) > 0:
                    time.sleep(delay)  # no spinning: the 2 cores are shared with the router
                STAMP.pack_into(buf, 0, i, time.monotonic_ns())
                pub.put(bytes(buf))
        else:
            payload = bytes(buf)
            for _ in range(count):
                pub.put(payload)
        time.sleep(0.5)  # let the last batches leave before the session closes
        pub.undeclare()
    finally:
        session.close()


# -- the coordinator -----------------------------------------------------------------------------
def _spawn(*argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "shared.bench.transport", *argv],
                            stdout=subprocess.PIPE, text=True)


def _case(endpoint: str, mode: str, size: int, count: int, warmup: int, rate: float,
          express: bool) -> dict:
    sub = _spawn("--role", "sub", "--connect", endpoint, "--mode", mode, "--count", str(count),
                 "--warmup", str(warmup))
    try:
        line = sub.stdout.readline().strip()
        if line != "ready":
            raise RuntimeError(f"bench subscriber failed to start (said {line!r})")
        pub = _spawn("--role", "pub", "--connect", endpoint, "--size", str(size), "--count",
                     str(count + warmup), "--rate", str(rate), *(["--express"] if express else []))
        out, _ = sub.communicate(timeout=300)
        pub.wait(timeout=60)
        if pub.returncode != 0:
            raise RuntimeError(f"bench publisher exited with {pub.returncode}")
    finally:
        for proc in (sub,):
            if proc.poll() is None:
                proc.kill()
    return json.loads(out.strip().splitlines()[-1])


def run(args) -> int:
    from tqdm import tqdm

    with _free_port_router() as (endpoint, _session):
        figures, notes = {}, []
        cases = [("4k", 4096), ("50k", 50 * 1024)]
        for label, size in tqdm(cases, desc="latency", unit="size"):
            r = _case(endpoint, "latency", size, args.count, args.warmup, args.rate, args.express)
            lat = r["latency_us"]
            figures[f"p50_us_{label}"] = round(_percentile(lat, 0.50), 1)
            figures[f"p99_us_{label}"] = round(_percentile(lat, 0.99), 1)
            notes.append(f"{size} B x {len(lat)} at {args.rate:g}/s: p50 "
                         f"{figures[f'p50_us_{label}']} us, p99 {figures[f'p99_us_{label}']} us, "
                         f"max {max(lat):.0f} us, received {r['received']}/{r['expected']}")
        r = _case(endpoint, "throughput", 200, args.throughput_count, 0, 0.0, args.express)
        figures["msgs_per_s_200b"] = round(r["msgs_per_s"])
        notes.append(f"200 B x {args.throughput_count} as fast as possible: "
                     f"{figures['msgs_per_s_200b']} msg/s, received {r['received']}/{r['expected']}")
    for n in notes:
        print(n)
    print(json.dumps(figures))
    return 0


class _free_port_router:
    """An in-process router on a free local port (what `morpheus router` runs)."""

    def __enter__(self):
        import socket

        from shared.zenoh_config import ZenohConfig, open_session

        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.session = open_session(ZenohConfig.router(self.endpoint))
        return self.endpoint, self.session

    def __exit__(self, *exc):
        self.session.close()


def _child_main() -> None:
    p = argparse.ArgumentParser(prog="python -m shared.bench.transport")
    p.add_argument("--role", choices=("pub", "sub"), required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--mode", choices=("latency", "throughput"), default="latency")
    p.add_argument("--size", type=int, default=4096)
    p.add_argument("--count", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=0)
    p.add_argument("--rate", type=float, default=0.0)
    p.add_argument("--express", action="store_true")
    a = p.parse_args()
    if a.role == "sub":
        _subscriber(a.connect, a.mode, a.count, a.warmup)
    else:
        _publisher(a.connect, a.size, a.count, a.rate, a.express)


if __name__ == "__main__":
    _child_main()
