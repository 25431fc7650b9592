import os
from pathlib import Path

import pytest

from services.audio2bs.runtime import DEFAULT_CHECKPOINT

# The shipped checkpoint (reproduce it with `morpheus train audio2bs`); a developer may point the
# tests at another one.
CHECKPOINT = Path(os.environ.get("MORPHEUS_AUDIO2BS_CHECKPOINT", DEFAULT_CHECKPOINT))


@pytest.fixture(scope="session")
def checkpoint() -> Path:
    assert CHECKPOINT.exists(), f"no checkpoint at {CHECKPOINT}: run `morpheus train audio2bs`"
    return CHECKPOINT


@pytest.fixture(scope="session")
def model(checkpoint):
    from services.audio2bs.runtime import Audio2BS

    return Audio2BS.load(checkpoint, max_seconds=120, threads=1)


@pytest.fixture(scope="session")
def heldout():
    """A small held-out set: the held-out voices saying held-out sentences in every emotion."""
    from services.audio2bs.corpus import CorpusConfig, plan, render

    items = [it for it in plan(CorpusConfig(train_sentences=80, test_sentences=12))["test"]
             if it.sentence < 2]
    return [(it, render(it, keep_pcm=True)) for it in items]
