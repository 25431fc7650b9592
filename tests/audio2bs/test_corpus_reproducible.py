"""A corpus build is bit-identical to any other with the same config, however many workers
render it: each chunk of utterances is synthesized in a fresh process, because libespeak-ng's
output depends on what its process synthesized before."""
import numpy as np
import pytest

from services.audio2bs import espeak
from services.audio2bs.corpus import CorpusConfig, build_corpus

CFG = dict(train_sentences=2, test_sentences=1, train_voices=("en-us+m1",),
           test_voices=("en-us+m7",), emotions=("neutral", "angry"), real_speech=False,
           chunk=2)


def test_espeak_output_depends_on_what_the_process_said_before():
    """Why the builder isolates chunks: the same call twice in one process differs."""
    text = "Please put the blue box on the table."
    first, again = (espeak.synthesize(text, espeak.Prosody(voice="en-us+m3")) for _ in range(2))
    same = len(first.pcm) == len(again.pcm) and np.array_equal(first.pcm, again.pcm)
    assert not same, "libespeak-ng became history-free: CorpusConfig.chunk can go"


@pytest.mark.timeout(300)
def test_two_builds_with_different_worker_counts_are_bit_identical(tmp_path):
    a = build_corpus(tmp_path / "a", CorpusConfig(**CFG, workers=2), progress=False)
    b = build_corpus(tmp_path / "b", CorpusConfig(**CFG, workers=1), progress=False)
    for split in ("train", "test"):
        with np.load(a[split]) as x, np.load(b[split]) as y:
            assert sorted(x.files) == sorted(y.files)
            assert len(x["emotion"]) == {"train": 4, "test": 2}[split]
            for key in x.files:
                assert np.array_equal(x[key], y[key]), f"{split}/{key} differs between builds"
