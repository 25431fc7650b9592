"""A minimal service on the real base class, for testing the base itself: it republishes each
valid blendshape frame with frame_index + 1000 on the motors key's sibling `test/echo`."""
from __future__ import annotations

import argparse

from shared.messages import BlendshapeFrame
from shared.service import Service, run_until_signalled, setup_logging
from shared.zenoh_config import add_zenoh_args, zenoh_config_from_args


class EchoService(Service):
    name = "echo"

    def setup(self):
        self.out = self.publisher(f"morpheus/{self.robot_id}/test/echo", BlendshapeFrame)
        self.subscribe(self.keys.blendshapes, BlendshapeFrame, self.on_frame)

    def on_frame(self, msg: BlendshapeFrame, meta):
        msg.frame_index += 1000
        self.out.put(msg)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--robot-id", default="testbot")
    add_zenoh_args(p)
    a = p.parse_args()
    setup_logging("INFO")
    run_until_signalled(EchoService(robot_id=a.robot_id, zenoh=zenoh_config_from_args(a)))
