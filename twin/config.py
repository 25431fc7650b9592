"""Settings of the digital twin (`[twin]` in a config TOML, or `--set key=value`)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

ENCODINGS = ("jpeg", "bgr8")


@dataclass(frozen=True)
class TwinConfig:
    # Whose photograph the face is: "astronaut" (skimage's NASA portrait, her smile made neutral)
    # or "hopper" (matplotlib's Grace Hopper: calm and closed-mouthed, but MediaPipe follows her
    # brows and lids poorly behind the glasses). Measured with the sweep test's criteria on seed 0:
    # every one of the 26 expression motors passes on the astronaut, 20 on Hopper; both are found
    # in 100 % of babbling poses.
    identity: str = "astronaut"
    # Unit-to-unit variation: two twins with different seeds are two heads built from one spec
    # (face gains, curves, slack, servo speeds all differ).
    seed: int = 0
    # The paper's camera runs at 30 fps; a faster twin camera shortens babbling.
    fps: float = 30.0
    # Square frame side in pixels; the benchmarks and the datasets use 480.
    size: int = 480
    # Frames as JPEG (what a USB camera sends; ~40 KB) or raw BGR (no codec cost, ~690 KB).
    encoding: str = "jpeg"
    jpeg_quality: int = 90
    # The virtual boards' pseudo-terminals are linked at <link_dir>/<board name>, so actuation's
    # ports setting is predictable: ports=maestro24=/tmp/morpheus-twin/maestro24,...
    link_dir: str = "/tmp/morpheus-twin"
    # Also write the port map here, as a config TOML for `morpheus actuation --config FILE`
    # ("" = only print it).
    ports_file: str = ""
    # Scheduling of the virtual boards' process: a real board has a processor of its own and
    # answers within a millisecond whatever the host does, so the twin's boards ask the host to
    # run them first: SCHED_FIFO at this priority (1..99) where permitted (root or CAP_SYS_NICE),
    # else nice -10, else normal priority (logged). 0 = normal priority. Measured on the 2-core
    # machine with two busy loops: p99 answer 2.2 ms at FIFO against 8.3 ms at normal priority.
    board_priority: int = 20
    # What each motor moves on the face (TOML, format in shared/robots/morpheus-33.twin.toml);
    # "" = the spec's own <spec>.twin.toml beside it, else the shipped one for its robot id.
    face_file: str = ""
    # Strength of the shading that follows the deformed surface (0 = a pure warp).
    shading: float = 0.6
    # Strength of the skin's folds (darker where the face model compresses the skin past a small
    # strain: brow furrow, nasolabial fold, crow's feet) and bulges (thicker where its area
    # shrinks, lit by the deformed slope); 0 = off. See docs/expressions.md for what it changes.
    folds: float = 0.0
    # The gaze and neck servos turn the rendered irises and head (the face file's [look]);
    # false holds them still, as the twin did before (a face whose landmarks move only with the
    # expression motors).
    look: bool = True

    def __post_init__(self):
        from twin.camera import IDENTITIES

        if self.identity not in IDENTITIES:
            raise ValueError(f"identity={self.identity!r}: use one of {sorted(IDENTITIES)}")
        if not 1.0 <= self.fps <= 240.0:
            raise ValueError(f"fps={self.fps}: use 1..240 (a camera runs at 30)")
        if self.size < 128 or self.size % 16:
            raise ValueError(f"size={self.size}: use a multiple of 16, at least 128 (e.g. 480)")
        if self.encoding not in ENCODINGS:
            raise ValueError(f"encoding={self.encoding!r}: use one of {ENCODINGS}")
        if not 30 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality={self.jpeg_quality}: use 30..100")
        if not self.link_dir:
            raise ValueError("link_dir must name a folder for the virtual boards' port links")
        if not 0 <= self.board_priority <= 99:
            raise ValueError(f"board_priority={self.board_priority}: use 0 (normal) or 1..99")
        if self.face_file and not Path(self.face_file).is_file():
            raise ValueError(f"face_file={self.face_file!r}: no such file; name a twin face TOML "
                             f"(e.g. shared/robots/morpheus-33.twin.toml) or leave it empty")
        if not 0.0 <= self.shading <= 2.0:
            raise ValueError(f"shading={self.shading}: use 0..2")
        if not 0.0 <= self.folds <= 2.0:
            raise ValueError(f"folds={self.folds}: use 0..2 (0 = off, 1 = as measured)")
