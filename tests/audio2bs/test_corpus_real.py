"""Real recordings in the training corpus: each aligned TRAIN recording enters as a pair (as
recorded, domain-randomised), neutral, flagged real, with ground truth from its alignment; the
EVAL recordings never enter; training draws them for its stated share of the pairs."""
import numpy as np
import pytest

from services.audio2bs.corpus import CorpusConfig, build_corpus, load_split
from services.audio2bs.pairs import PairSampler, norm_stats
from services.audio2bs.prosody import PROSODY_DIM
from services.audio2bs.train import TrainConfig
from shared.blendshapes import INDEX
from shared.emotions import EMOTION_INDEX
from tests.audio2bs.test_realspeech import _write_cache


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    cache = tmp_path_factory.mktemp("realspeech")
    _write_cache(cache, [("train-1", "please close the door behind you", "train"),
                         ("train-2", "the music is far too loud", "train"),
                         ("eval-1", "nobody answered the phone", "eval")])
    cfg = CorpusConfig(train_sentences=2, test_sentences=1, train_voices=("en-us+m1",),
                       test_voices=("en-us+m7",), emotions=("neutral", "happy"), workers=1,
                       real_speech_cache=str(cache))
    paths = build_corpus(tmp_path_factory.mktemp("corpus"), cfg, progress=False)
    return load_split(paths["train"]), load_split(paths["test"])


def test_train_recordings_enter_as_neutral_pairs_flagged_real(corpus):
    train, test = corpus
    real = train.extra["real"]
    assert real.sum() == 4 and not test.extra["real"].any()  # 2 recordings x (clean, augmented)
    assert set(train.text[real]) == {"train-1", "train-2"}  # eval-1 stays out
    assert np.all(train.emotion[real] == EMOTION_INDEX["neutral"])
    groups = train.group[real]
    assert len(set(groups)) == 2 and set(groups).isdisjoint(train.group[~real])
    i, j = np.flatnonzero(real & (train.text == "train-1"))
    assert not np.array_equal(train.mel_of(i), train.mel_of(j))  # one copy is randomised
    assert np.array_equal(train.bs_of(i), train.bs_of(j))  # the same aligned truth
    jaw = train.bs_of(i)[:, INDEX["jawOpen"]].astype(np.float32)
    assert jaw.max() > 0.2 and jaw[:2].max() < 0.05  # opens in speech, rests before it
    assert train.extra["prosody"].shape == (len(train), PROSODY_DIM)


def test_training_draws_real_pairs_for_its_share_without_a_style_id(corpus):
    train, _ = corpus
    mean, std = norm_stats(train)
    cfg = TrainConfig(batch_pairs=50, real_pair_fraction=0.3)
    sampler = PairSampler(train, mean, std, cfg, np.random.default_rng(0))
    assert len(sampler.real_groups) == 2
    drawn = [sampler.batch() for _ in range(4)]
    share = np.mean([b["real"][::2].mean() for b in drawn])  # sequence 2k is pair k's first
    assert abs(share - 0.3) < 0.08
    assert all(np.all(b["style"][b["real"]] == 0) for b in drawn)  # "any speaker"
