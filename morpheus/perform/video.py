"""MP4 writing through ffmpeg (the imageio-ffmpeg wheel carries a static binary, so no system
package is needed): raw BGR frames on stdin, the speech muxed in."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path
from typing import Iterable

import numpy as np


def ffmpeg_exe() -> str:
    try:
        import imageio_ffmpeg
    except ImportError as e:
        raise RuntimeError("writing video needs imageio-ffmpeg: pip install imageio-ffmpeg") from e
    return imageio_ffmpeg.get_ffmpeg_exe()


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: float,
              audio_wav: str | Path | None = None) -> Path:
    """H.264 video (yuv420p, plays everywhere) with AAC audio; frames must all have one size."""
    path = Path(path)
    frames = iter(frames)
    first = next(frames)
    h, w = first.shape[:2]
    cmd = [ffmpeg_exe(), "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "bgr24",
           "-s", f"{w}x{h}", "-r", f"{fps}", "-i", "-"]
    if audio_wav:
        cmd += ["-i", str(audio_wav), "-c:a", "aac", "-b:a", "128k"]
    cmd += ["-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p", "-movflags",
            "+faststart", str(path)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for frame in [first, *frames]:
            if frame.shape[:2] != (h, w):
                raise ValueError(f"frame of {frame.shape[1]}x{frame.shape[0]} in a {w}x{h} video")
            proc.stdin.write(np.ascontiguousarray(frame, np.uint8).tobytes())
    finally:
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"ffmpeg failed writing {path}: {err.strip()}")
    return path


def probe(path: str | Path) -> dict:
    """Duration (s), video stream and audio stream presence, as ffmpeg reports them."""
    res = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True,
                         text=True)
    text = res.stderr
    m = re.search(r"Duration: (\d+):(\d+):([\d.]+)", text)
    duration = int(m.group(1)) * 3600 + int(m.group(2)) * 60 + float(m.group(3)) if m else None
    return {"duration_s": duration, "has_video": "Video: h264" in text,
            "has_audio": "Audio: aac" in text}
