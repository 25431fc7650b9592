"""The corpus's worker pool fails loudly when a worker process dies, instead of hanging."""
import os
import signal

import pytest

from services.audio2bs.corpus import parallel_map


def _square_or_crash(x: int) -> int:
    if x == 3:  # a native library's segmentation fault, as librosa.yin's corrupted cache gave
        os.kill(os.getpid(), signal.SIGSEGV)
    return x * x


def test_parallel_map_returns_results_in_order():
    assert list(parallel_map(_square_or_crash, [0, 1, 2, 4], workers=2)) == [0, 1, 4, 16]


@pytest.mark.timeout(120)
def test_a_worker_that_dies_raises_with_what_to_do_instead_of_hanging():
    with pytest.raises(RuntimeError, match="worker process died.*workers=0"):
        list(parallel_map(_square_or_crash, [0, 1, 2, 3, 4], workers=2))
