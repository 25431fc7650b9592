"""The project's own test hosts: Linux network namespaces joined by veth pairs.

Addresses live only inside namespaces this test creates (10.231.0.0/24), so nothing leaves the
machine. Needs root and `ip` (iproute2); `available()` says why not where it is missing.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field


def available() -> tuple[bool, str]:
    if shutil.which("ip") is None:
        return False, "iproute2's `ip` is not installed"
    if os.geteuid() != 0:
        return False, "network namespaces need root"
    name = f"mprobe{uuid.uuid4().hex[:6]}"
    probe = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if probe.returncode != 0:
        return False, f"`ip netns add` is not permitted here: {probe.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return True, ""


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")


@dataclass
class Hosts:
    names: dict[str, str]  # logical host -> namespace name
    addresses: dict[str, str] = field(default_factory=dict)  # "<host>@<peer>" -> address

    def prefix(self, host: str) -> list[str]:
        """Command prefix that runs a program on `host`."""
        return ["ip", "netns", "exec", self.names[host]]


@contextmanager
def hosts(links: list[tuple[str, str]]):
    """Create one namespace per host named in `links`, and a veth pair (a /30 subnet) per link.

    `Hosts.addresses["a@b"]` is a's address on its link to b."""
    tag = uuid.uuid4().hex[:5]
    names = {h: f"m{tag}{h[:6]}" for pair in links for h in pair}
    created: list[str] = []
    try:
        for ns in names.values():
            _ip("netns", "add", ns)
            created.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        h = Hosts(names)
        for k, (a, b) in enumerate(links):
            va, vb = f"v{tag}{k}a", f"v{tag}{k}b"
            _ip("link", "add", va, "type", "veth", "peer", "name", vb)
            _ip("link", "set", va, "netns", names[a])
            _ip("link", "set", vb, "netns", names[b])
            addr_a, addr_b = f"10.231.0.{4 * k + 1}", f"10.231.0.{4 * k + 2}"
            _ip("-n", names[a], "addr", "add", f"{addr_a}/30", "dev", va)
            _ip("-n", names[b], "addr", "add", f"{addr_b}/30", "dev", vb)
            _ip("-n", names[a], "link", "set", va, "up")
            _ip("-n", names[b], "link", "set", vb, "up")
            h.addresses[f"{a}@{b}"], h.addresses[f"{b}@{a}"] = addr_a, addr_b
        yield h
    finally:
        for ns in created:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
