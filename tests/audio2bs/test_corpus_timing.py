"""Emotional timing in the corpus: renderings of one sentence differ in timing word by word (not
by a uniform stretch), say the same phonemes, and keep exact ground truth.

Measured on 80 training groups (sentence x voice) of the default plan, the mean residual of the
phoneme onsets after the best linear time map from neutral to the emotion:
  before (one rate per utterance, the first corpus): 17.3 ms (happy 3.4, angry 15.4, sad 26.6,
  fear 14.9, disgust 30.9, surprise 12.8)
  after (word_timings): 50.5 ms (happy 21.2, angry 43.6, sad 55.1, fear 52.5, disgust 74.3,
  surprise 56.3)
Durations against neutral's, before -> after: happy 0.92 -> 0.94, angry 1.04 -> 1.15, sad 1.40 ->
1.60, fear 0.89 -> 0.92, disgust 1.40 -> 1.71, surprise 1.08 -> 1.20. 98.9 % of the neutral
rendering's phonemes are matched in the emotional one, before and after (linking phonemes at word
junctions come and go with pauses).
"""
import numpy as np
import pytest

from services.audio2bs import corpus as C
from services.audio2bs import features
from services.audio2bs.espeak import Prosody, WordTiming, synthesize


def render_group(group: dict, timing: bool) -> dict:
    """Speech of every emotion of one group, as render() synthesizes it."""
    out = {}
    for emo, it in group.items():
        prosody = C.prosody_for(it.voice, it.voice_index, emo, it.intensity,
                                np.random.default_rng(it.seed))
        words = (C.word_timings(it.text.split(), emo, it.intensity,
                                np.random.default_rng([it.seed, 1])) if timing else None)
        out[emo] = synthesize(it.text, prosody, words)
    return out


@pytest.fixture(scope="module")
def groups():
    by: dict[int, dict] = {}
    for it in C.plan(C.CorpusConfig())["train"]:
        by.setdefault(it.group, {})[it.emotion] = it
    return list(by.values())[::16][:16]  # spread over sentences and voices


def residuals(groups, timing: bool) -> dict[str, list[float]]:
    res: dict[str, list[float]] = {}
    for g in groups:
        speech = render_group(g, timing)
        for emo, s in speech.items():
            if emo != "neutral":
                res.setdefault(emo, []).append(
                    C.uniform_stretch_residual_ms(speech["neutral"].phonemes, s.phonemes))
    return res


def test_emotional_renderings_are_not_a_uniform_stretch_of_neutral(groups):
    before, after = residuals(groups, timing=False), residuals(groups, timing=True)
    mean_before = np.mean([x for v in before.values() for x in v])
    mean_after = np.mean([x for v in after.values() for x in v])
    assert mean_after > 35.0 and mean_after > 2.5 * mean_before, (mean_before, mean_after)
    for emo, v in after.items():  # every emotion, happy included (3 ms before)
        assert np.mean(v) > 12.0 and np.mean(v) > np.mean(before[emo]), emo


def test_emotional_renderings_say_the_same_phonemes(groups):
    """DTW pairs rely on the same content: only linking phonemes at some word junctions
    (a linking /r/, "the" before a vowel) may differ, as they already did with word gaps."""
    shared, identical = [], 0
    for g in groups:
        speech = render_group(g, timing=True)
        neutral = speech["neutral"].phonemes
        for s in speech.values():
            ta, _ = C.shared_onsets(neutral, s.phonemes)
            shared.append(len(ta) / len(C.spoken(neutral)))
            identical += C.phoneme_names(s.phonemes) == C.phoneme_names(neutral)
    assert np.mean(shared) > 0.97 and min(shared) > 0.85
    assert identical > 0.5 * len(shared)


def test_a_slower_word_lengthens_that_word_only():
    text = "the old man found a red balloon"
    n = len(text.split())
    plain = synthesize(text, Prosody("en-us+m1"), [WordTiming()] * n)
    slow = synthesize(text, Prosody("en-us+m1"), [WordTiming()] * 2 + [WordTiming(rate=0.5)]
                      + [WordTiming()] * (n - 3))
    assert C.phoneme_names(slow.phonemes) == C.phoneme_names(plain.phonemes)

    def dur(s, i):  # phoneme i of the spoken ones
        p = C.spoken(s.phonemes)
        return p[i + 1].start_s - p[i].start_s

    names = C.phoneme_names(plain.phonemes)
    m = names.index("m")  # "man": m a n
    assert dur(slow, m + 1) > 1.6 * dur(plain, m + 1)  # its vowel
    assert dur(slow, 1) == pytest.approx(dur(plain, 1), abs=0.005)  # "the" before it
    last = len(names) - 2
    assert dur(slow, last) == pytest.approx(dur(plain, last), abs=0.005)  # "balloon"


def test_a_pause_before_a_word_is_a_silent_phoneme_of_that_length():
    text = "we lost the game by one point"
    timings = [WordTiming()] * 4 + [WordTiming(pause_before_ms=300)] + [WordTiming()] * 2
    s = synthesize(text, Prosody("en-us+f2"), timings)
    last = C.spoken(s.phonemes)[-1].start_s
    inside = [p for p in s.phonemes if p.name.startswith("_") and p.start_s < last]
    longest = max(inside, key=lambda p: p.end_s - p.start_s)
    assert longest.end_s - longest.start_s == pytest.approx(0.3, abs=0.03)
    b = C.spoken(s.phonemes)[C.phoneme_names(s.phonemes).index("b")]
    assert b.start_s - longest.end_s < 0.02  # right before "by"


def test_each_emotion_shapes_words_its_own_way():
    words = "the old man found a bag of apples at the station".split()
    content = [C.is_content_word(w) for w in words]

    def mean_rates(emotion):
        c, f, last, emph, pause = [], [], [], 0, 0
        for seed in range(200):
            t = C.word_timings(words, emotion, 1.0, np.random.default_rng(seed))
            c += [w.rate for w, k in zip(t[:-1], content) if k]
            f += [w.rate for w, k in zip(t[:-1], content) if not k]
            last.append(t[-1].rate)
            emph += sum(w.emphasis for w in t)
            pause += sum(w.pause_before_ms for w in t)
        return np.mean(c), np.mean(f), np.mean(last), emph / 200, pause / 200

    sad, angry, fear = mean_rates("sad"), mean_rates("angry"), mean_rates("fear")
    neutral = mean_rates("neutral")
    assert sad[0] < sad[1] and sad[2] < 0.8 * sad[0]  # content and phrase-final words drawn out
    assert sad[4] > 3 * neutral[4]  # and more pausing
    assert angry[1] > 1.3 * angry[0] and angry[3] > 2  # rushed function words, stressed content
    spread = np.std([w.rate for s in range(50) for w in
                     C.word_timings(words, "fear", 1.0, np.random.default_rng(s))])
    assert fear[1] > 1.1 and spread > 0.2  # fast and irregular
    assert neutral[3] == 0  # neutral stresses nothing extra


def test_timing_is_random_per_utterance_and_neutral_at_intensity_zero():
    words = "my sister painted the kitchen door".split()
    a = C.word_timings(words, "disgust", 1.0, np.random.default_rng(1))
    b = C.word_timings(words, "disgust", 1.0, np.random.default_rng(2))
    assert a != b
    zero = C.word_timings(words, "disgust", 0.0, np.random.default_rng(1))
    neutral = C.word_timings(words, "neutral", 1.0, np.random.default_rng(1))
    assert [w.rate for w in zero] == pytest.approx([w.rate for w in neutral])


def test_render_with_emotional_timing_keeps_ground_truth_on_the_audio():
    it = C.Item("please close the door behind you", 0, "en+m3", 2, "sad", 0.9, 0, 5, False)
    r = C.render(it, keep_pcm=True)
    k = features.num_frames(len(r["pcm"]))
    assert r["bs"].shape == (k, 33)
    assert r["phonemes"][-1][2] == pytest.approx(len(r["pcm"]) / 16000, abs=0.02)
    plain = C.render(C.Item(*[getattr(it, f) for f in ("text", "sentence", "voice",
                                                       "voice_index", "emotion", "intensity",
                                                       "group", "seed", "augment")], False))
    assert r["phonemes"] != plain["phonemes"]


def test_only_training_utterances_are_augmented():
    p = C.plan(C.CorpusConfig(train_sentences=4, test_sentences=2))
    assert not any(it.augment for it in p["test"])
    share = np.mean([it.augment for it in p["train"]])
    assert 0.5 < share < 0.9  # CorpusConfig.augment = 0.7
    assert all(it.timing for it in p["train"] + p["test"])


def test_training_clips_get_silent_edges_with_the_phonemes_moved_and_a_resting_face():
    """A training rendering starts and ends with drawn silence; its phonemes move by the silence
    before, and its ground truth rests there (the model learns to close the mouth in silence);
    the held-out split keeps its clips as they were."""
    from dataclasses import replace

    from shared.blendshapes import INDEX

    bare = C.Item("please close the door behind you", 0, "en+m3", 2, "neutral", 1.0, 0, 5, False)
    edged = replace(bare, edge_silence_ms=(700, 900))
    a, b = C.render(bare, keep_pcm=True), C.render(edged, keep_pcm=True)
    shift = b["phonemes"][0][1] - a["phonemes"][0][1]
    assert 0.7 - 1e-3 <= shift <= 0.9 + 1e-3
    assert [p[0] for p in b["phonemes"]] == [p[0] for p in a["phonemes"]]
    # (espeak-ng moves a phoneme by up to 1 ms with what the process synthesized before)
    assert np.allclose([p[1] - shift for p in b["phonemes"]], [p[1] for p in a["phonemes"]],
                       atol=2e-3)
    lead = int(round(shift * 16000))
    assert not np.any(b["pcm"][:lead])
    assert 1.4 <= (len(b["pcm"]) - len(a["pcm"])) / 16000 <= 1.8
    # the lips start closing for the first /p/ ~0.3 s ahead of it: before that, the face rests
    quiet = int((shift - 0.35) * 30)
    assert np.ptp(b["bs"][:quiet].astype(np.float32), axis=0).max() < 1e-3  # still
    assert b["bs"][:quiet, INDEX["jawOpen"]].max() < 1e-3
    p = C.plan(C.CorpusConfig(train_sentences=3, test_sentences=2))
    assert all(it.edge_silence_ms == C.CorpusConfig().edge_silence_ms for it in p["train"])
    assert all(it.edge_silence_ms == (0, 0) for it in p["test"])
