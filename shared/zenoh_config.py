"""One typed Zenoh configuration for every program: from a file, the environment, or flags.

Precedence: command-line flags > MORPHEUS_ZENOH_* environment > the JSON5 file's own values >
defaults. Multicast scouting is off unless asked for: it fails silently in containers and CI, and
explicit endpoints say exactly which router a service talks to.
"""
from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
MODES = ("client", "peer", "router")
ENV_PREFIX = "MORPHEUS_ZENOH_"


class ZenohConfigError(ValueError):
    pass


def _endpoints(value: str | list | tuple) -> tuple[str, ...]:
    items = value.split(",") if isinstance(value, str) else list(value)
    out = tuple(s.strip() for s in items if s.strip())
    for ep in out:
        proto, sep, rest = ep.partition("/")
        if not sep or proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not rest:
            raise ZenohConfigError(f"bad Zenoh endpoint {ep!r}: expected e.g. tcp/127.0.0.1:7447")
    return out


@dataclass(frozen=True)
class ZenohConfig:
    # client: talk through a router (the default: a service never needs to find its peers);
    # peer: also talk directly to other peers; router: route for others (`morpheus router`).
    mode: str = "client"
    # Where to connect. A client with no endpoint cannot find anything with scouting off.
    connect: tuple[str, ...] = (DEFAULT_ROUTER,)
    # Where to listen (routers; peers that others connect to).
    listen: tuple[str, ...] = ()
    # Multicast discovery. Off: explicit endpoints are predictable across hosts and in containers.
    multicast_scouting: bool = False
    # A JSON5 Zenoh config applied first (access control, TLS, tuning); our fields then override.
    config_file: str | None = None
    # Free-form JSON5 overrides, "path=value" (e.g. 'transport/link/tx/lease=3000').
    extra: tuple[tuple[str, str], ...] = field(default=())

    def __post_init__(self):
        if self.mode not in MODES:
            raise ZenohConfigError(f"Zenoh mode {self.mode!r} is not one of {MODES}")
        _endpoints(self.connect)
        _endpoints(self.listen)
        if self.mode == "client" and not self.connect:
            raise ZenohConfigError("a Zenoh client needs --connect (e.g. tcp/127.0.0.1:7447)")
        if self.mode == "router" and not self.listen:
            raise ZenohConfigError("a Zenoh router needs --listen (e.g. tcp/127.0.0.1:7447)")
        if self.config_file and not Path(self.config_file).is_file():
            raise ZenohConfigError(f"Zenoh config file {self.config_file} does not exist")

    @classmethod
    def router(cls, listen: str | tuple[str, ...] = DEFAULT_ROUTER, **kw) -> "ZenohConfig":
        return cls(mode="router", connect=(), listen=_endpoints(listen), **kw)

    @classmethod
    def client(cls, connect: str | tuple[str, ...] = DEFAULT_ROUTER, **kw) -> "ZenohConfig":
        return cls(mode="client", connect=_endpoints(connect), **kw)

    @classmethod
    def from_file(cls, path: str | Path) -> "ZenohConfig":
        """Mode, endpoints and scouting exactly as a JSON5 Zenoh config file sets them."""
        if not Path(path).is_file():
            raise ZenohConfigError(f"Zenoh config file {path} does not exist")
        values = _file_base(str(path))
        if values.get("mode", "client") == "client":
            values.setdefault("connect", (DEFAULT_ROUTER,))
        return cls(config_file=str(path), **values)

    def with_env(self, env: dict[str, str] | None = None) -> "ZenohConfig":
        env = os.environ if env is None else env
        changes: dict = {}
        if env.get(ENV_PREFIX + "MODE"):
            changes["mode"] = env[ENV_PREFIX + "MODE"]
        if env.get(ENV_PREFIX + "CONNECT") is not None and ENV_PREFIX + "CONNECT" in env:
            changes["connect"] = _endpoints(env[ENV_PREFIX + "CONNECT"])
        if env.get(ENV_PREFIX + "LISTEN"):
            changes["listen"] = _endpoints(env[ENV_PREFIX + "LISTEN"])
        if env.get(ENV_PREFIX + "MULTICAST"):
            changes["multicast_scouting"] = env[ENV_PREFIX + "MULTICAST"].lower() in ("1", "true")
        if env.get(ENV_PREFIX + "CONFIG"):
            changes["config_file"] = env[ENV_PREFIX + "CONFIG"]
        return replace(self, **changes) if changes else self

    def to_zenoh(self):
        import zenoh

        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        # Routers stamp samples with HLC timestamps; ask for them everywhere so that a recorder
        # can order samples across hosts.
        conf.insert_json5("timestamping/enabled", '{"router": true, "peer": true, "client": true}')
        for path, value in self.extra:
            conf.insert_json5(path, value)
        return conf


def add_zenoh_args(parser: argparse.ArgumentParser, *, default_mode: str = "client") -> None:
    """The transport flags every Morpheus program takes."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default=None,
                   help=f"Zenoh session mode (default {default_mode}; env {ENV_PREFIX}MODE)")
    g.add_argument("--connect", default=None,
                   help=f"comma-separated endpoints to connect to (default {DEFAULT_ROUTER}; "
                        f"env {ENV_PREFIX}CONNECT)")
    g.add_argument("--listen", default=None,
                   help=f"comma-separated endpoints to listen on (env {ENV_PREFIX}LISTEN)")
    g.add_argument("--zenoh-config", default=None,
                   help=f"JSON5 Zenoh config applied first: ACL, TLS (env {ENV_PREFIX}CONFIG)")
    g.add_argument("--multicast", action="store_true", default=None,
                   help="enable multicast scouting (off by default)")
    parser.set_defaults(_zenoh_default_mode=default_mode)


def _file_base(path: str) -> dict:
    """mode/endpoints/scouting as the JSON5 file sets them, so that flags override the file and
    the file overrides our defaults (not the other way round)."""
    import zenoh

    conf = zenoh.Config.from_file(path)
    got = {}
    mode = json.loads(conf.get_json("mode"))
    if mode:
        got["mode"] = mode
    for field_name, key in (("connect", "connect/endpoints"), ("listen", "listen/endpoints")):
        value = json.loads(conf.get_json(key))
        if isinstance(value, list):
            got[field_name] = tuple(value)
    multicast = json.loads(conf.get_json("scouting/multicast/enabled"))
    if isinstance(multicast, bool):
        got["multicast_scouting"] = multicast
    return got


def zenoh_config_from_args(args: argparse.Namespace,
                           env: dict[str, str] | None = None) -> ZenohConfig:
    env = os.environ if env is None else env
    mode = getattr(args, "_zenoh_default_mode", "client")
    base = ZenohConfig.router() if mode == "router" else ZenohConfig()
    config_file = args.zenoh_config or env.get(ENV_PREFIX + "CONFIG")
    if config_file:
        if not Path(config_file).is_file():
            raise ZenohConfigError(f"Zenoh config file {config_file} does not exist")
        file_values = _file_base(config_file)
        if file_values.get("mode") == "client" and not file_values.get("connect"):
            file_values.pop("connect", None)  # keep our default router endpoint
        if file_values.get("mode") in (None, "client") and "listen" in file_values:
            file_values["listen"] = ()
        base = replace(base, config_file=config_file, **file_values)
    base = base.with_env(env)
    changes: dict = {}
    if args.mode:
        changes["mode"] = args.mode
    if args.connect is not None:
        changes["connect"] = _endpoints(args.connect)
    if args.listen is not None:
        changes["listen"] = _endpoints(args.listen)
    if args.multicast:
        changes["multicast_scouting"] = True
    if changes.get("mode") == "router" and "connect" not in changes and not config_file:
        changes["connect"] = ()
    return replace(base, **changes)


def open_session(cfg: ZenohConfig):
    """Open a Zenoh session; a failure says which endpoints were tried and what to check."""
    import zenoh

    try:
        return zenoh.open(cfg.to_zenoh())
    except Exception as e:  # zenoh raises ZError with the transport's reason
        hint = ("is the router running? start one with `morpheus router`" if cfg.mode == "client"
                else "is the port already in use by another router?")
        raise ConnectionError(f"cannot open Zenoh session ({cfg.mode}, connect={list(cfg.connect)}"
                              f", listen={list(cfg.listen)}): {e}; {hint}") from e
