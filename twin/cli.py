"""Run the digital twin: virtual servo boards on pseudo-terminals (for actuation) and a camera that
renders the face from the simulated servos and publishes camera/frame.

It prints `twin ports maestro24=...,maestro12=...` once the boards are up: pass that to actuation
(`morpheus actuation --set ports=...`), or write it as a config with `--set ports_file=PATH`."""
from __future__ import annotations

from shared.service_cli import add_service_args, start_service


def add_arguments(p) -> None:
    add_service_args(p)


def run(args) -> int:
    from twin.config import TwinConfig
    from twin.face import TwinFace
    from twin.service import TwinService
    from twin.servo_board import VirtualHeadProcess

    def make(spec, zenoh, cfg: TwinConfig) -> TwinService:
        face = TwinFace(spec, cfg.identity, cfg.seed, cfg.size, cfg.shading,
                        cfg.face_file or None, look=cfg.look, folds=cfg.folds)
        # The boards get a process of their own, as real boards have their own processor.
        head = VirtualHeadProcess(spec, cfg.link_dir, seed=cfg.seed,
                                  priority=cfg.board_priority)
        return TwinService(spec, zenoh=zenoh, config=cfg, head=head, face=face)

    return start_service(args, make, TwinConfig, "twin")
