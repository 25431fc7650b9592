"""Republish an MCAP recording on the fabric: original order and spacing (scaled by --rate),
payloads byte-identical.

    morpheus replay session.mcap --rate 2 --start 5 --topics 'morpheus/*/face/**'
    morpheus replay session_000.mcap session_001.mcap --loop
"""
from __future__ import annotations

import argparse

import dataclasses


def add_arguments(p) -> None:
    p.formatter_class = argparse.RawDescriptionHelpFormatter  # keep the examples' lines
    from shared.zenoh_config import add_zenoh_args

    p.add_argument("files", nargs="+", metavar="FILE",
                   help="recording(s); the parts of a split recording in order")
    p.add_argument("--rate", type=float, default=None, help="speed factor (0 = as fast as possible)")
    p.add_argument("--loop", nargs="?", type=int, const=0, default=None, metavar="N",
                   help="play N times (no N: until Ctrl-C)")
    p.add_argument("--start", type=float, default=None, metavar="OFFSET_S",
                   help="skip the first OFFSET_S seconds")
    p.add_argument("--topics", action="append", default=None, metavar="KEYEXPR",
                   help="only topics matching this Zenoh key expression (repeatable)")
    p.add_argument("--config", default=None, help="TOML with a [replayer] table")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--robot-id", default=None,
                   help="robot id of the replayer's own liveliness/status keys (default: the "
                        "recording's robot_id metadata)")
    add_zenoh_args(p)


def run(args) -> int:
    from shared.recording.config import ReplayConfig
    from shared.recording.reader import is_finished, metadata, open_messages, recover, topics
    from shared.recording.service import ReplayerService
    from shared.service import run_until_signalled
    from shared.service_cli import load_service_config
    from shared.zenoh_config import zenoh_config_from_args

    cfg = load_service_config(args, ReplayConfig, "replayer")
    changes = {k: v for k, v in (("rate", args.rate), ("loops", args.loop),
                                 ("start_s", args.start)) if v is not None}
    if args.topics:
        changes["topics"] = tuple(args.topics)
    cfg = dataclasses.replace(cfg, **changes) if changes else cfg
    files = list(args.files)
    names = topics(files, cfg.topics or None)
    if not names:
        raise ValueError(f"nothing to replay: no messages in {files} match "
                         f"{list(cfg.topics) or 'any topic'}; see `morpheus log info FILE`")
    for f in files:
        if not is_finished(f):
            print(f"{f}: not finished (recorder crashed?); replaying the "
                  f"{len(recover(f).messages)} messages recovered", flush=True)
    robot_id = args.robot_id or metadata(files[0]).get("morpheus", {}).get("robot_id", "replay")
    service = ReplayerService(robot_id=robot_id, zenoh=zenoh_config_from_args(args),
                              config=cfg, source=lambda: open_messages(files, cfg.topics or None),
                              topics=names)
    run_until_signalled(service)
    s = service.stats
    print(f"replayed {s.published} messages on {len(names)} topics "
          f"({s.loops_done} loop(s), worst lateness {s.max_late_ms:.2f} ms)", flush=True)
    return 0


if __name__ == "__main__":
    from shared.service_cli import service_main

    raise SystemExit(service_main("replayer", add_arguments, run))
