"""librosa's numba kernels compiled once, in one process, before anything runs them in parallel.

librosa compiles its kernels with numba's on-disk cache (`cache=True`, files beside its modules
in site-packages). Two processes compiling the same kernel at once can leave an index (`.nbi`)
that does not match the code (`.nbc`) written by the other, and from then on *every* process
that loads it crashes with a segmentation fault inside `librosa.yin` (seen on 21 Dec 2026: a
fresh install, the corpus's two worker processes compiling `pitch._pi_wrapper` within the same
second, then each pool worker and the audio2bs service dying on their first pitch track).
`warm()` runs the kernels this project uses on a tiny input so that they are compiled and cached
by one process; `make install` and the corpus builder (before it starts its workers) call it.
"""
from __future__ import annotations

import numpy as np


def warm() -> None:
    """Compile (or load) librosa's numba kernels used here: yin (prosody) and dtw (pairs)."""
    import librosa

    x = np.random.default_rng(0).normal(size=4096).astype(np.float32)
    librosa.yin(x, fmin=60.0, fmax=500.0, sr=16000, frame_length=1024, hop_length=160)
    a = np.random.default_rng(1).normal(size=(4, 6))
    librosa.sequence.dtw(X=a, Y=a[:, ::-1], metric="euclidean")


if __name__ == "__main__":
    warm()
    print("librosa's numba kernels compiled and cached")
