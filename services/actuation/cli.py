"""Run the actuation service: drive the servo boards at 50 Hz from motor frames, safely.

The boards come from the robot spec; `--set ports=maestro24=/dev/ttyACM0,maestro12=/dev/ttyACM2`
(or a [actuation] ports table in --config) moves them to other ports, e.g. the twin's virtual
boards."""
from __future__ import annotations

from shared.service_cli import add_service_args, start_service


def add_arguments(p) -> None:
    add_service_args(p)


def run(args) -> int:
    from services.actuation.config import ActuationConfig
    from services.actuation.service import ActuationService

    return start_service(args, lambda spec, zenoh, cfg: ActuationService(spec, zenoh=zenoh,
                                                                          config=cfg),
                         ActuationConfig, "actuation")
