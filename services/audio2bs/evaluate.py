"""Held-out evaluation on the virtual face (shared.virtual_face), in millimetres.

LVE (the paper's definition, plain L2, not CodeTalker's squared one): per frame, the largest
Euclidean distance between predicted and true landmark positions over the lip landmarks
(shared.face_regions.LIPS), averaged over all frames of all held-out utterances. EVE: the same over
the eye, brow and forehead landmarks (EYES_AND_FOREHEAD). The held-out set is the corpus's test
split: voices and sentences never seen in training, clean audio decoded end to end from PCM.

Models are run as a user would: emotion `auto` (recognised from the audio), the utterance's
intensity as the level control (as EmoTalk's evaluation gives its level one-hot), style 0 ("any
speaker": the held-out voices have no style id). The baseline is audio energy -> jawOpen (a
least-squares fit on the training split), neutral elsewhere.

Mouth metrics (issue 12: the shipped model barely opened its mouth on a real voice):
- mouth opening is the jawOpen coefficient (the figure issue 12 measured: 0.11 speaking, 0.06 in
  silence); the lips follow the jaw on the virtual face, and jawOpen is what the face's
  loudest-visible motion is driven by.
- `jaw_peak_ratio` (synthetic held-out): mean over clips of the 95th percentile of the model's
  jawOpen, divided by the same for the ground truth. 1 = peaks as wide as the truth's; the 95th
  percentile, not the max, so one overshooting frame does not decide a clip.
- `bilabial_closure_rate` (synthetic held-out): the lips close on /p b m/ by mouthClose and
  mouthPress (groundtruth's PP viseme; closure = mouthClose + mean of the two presses). The
  fraction of /p b m/ phonemes at which the model's largest closure over the phoneme's frames
  reaches 80 % of the ground truth's.
- real speech (the EVAL recordings of `realspeech`, force-aligned; neutral, intensity 1, style
  0, since their ground truth is built as neutral): `real_corr_gt` is the Pearson correlation
  over all frames of the model's jawOpen with the ground truth's from the aligned phonemes;
  `real_corr_envelope` with the voice's RMS envelope (1/30 s windows at the frame times, 3-frame
  moving mean); `real_open_speech` / `real_open_silence` the model's mean jawOpen in frames
  inside an aligned phone and in the rest (pauses and the silence around the prompt).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from services.audio2bs import features
from services.audio2bs.espeak import Phoneme
from shared.blendshapes import INDEX, NUM_BLENDSHAPES, lip_closure
from shared.emotions import EMOTIONS
from shared.face_regions import EYES_AND_FOREHEAD, LIPS
from shared.speech import FPS, SAMPLE_RATE

JAW = INDEX["jawOpen"]
BILABIALS = ("p", "b", "m", "m-")  # espeak-ng mnemonics of the /p b m/ phonemes
CLOSURE_REACHED = 0.8  # fraction of the ground truth's closure that counts as closed


def _rig_basis():
    from shared.virtual_face import default_rig

    return default_rig().basis  # (33, 468, 3) mm per unit coefficient


def region_max_error(pred: np.ndarray, gt: np.ndarray, ids, basis=None) -> np.ndarray:
    """(K,) per-frame max L2 landmark error (mm) over landmarks `ids` on the virtual face."""
    basis = _rig_basis() if basis is None else basis
    b = basis[:, list(ids)].reshape(NUM_BLENDSHAPES, -1)  # (33, n*3)
    d = (np.clip(pred, 0, 1) - np.clip(gt, 0, 1)).astype(np.float64) @ b  # rig is linear
    return np.linalg.norm(d.reshape(len(pred), -1, 3), axis=-1).max(-1)


def lve_eve(pred: np.ndarray, gt: np.ndarray, basis=None) -> tuple[np.ndarray, np.ndarray]:
    basis = _rig_basis() if basis is None else basis
    return region_max_error(pred, gt, LIPS, basis), region_max_error(pred, gt,
                                                                     EYES_AND_FOREHEAD, basis)


def frame_energy(mel: np.ndarray, n_frames: int) -> np.ndarray:
    """(K,) log energy at each 30 fps frame, from the stored log-mel."""
    centre = np.clip(features.stack_indices(np.arange(n_frames))[:, 2], 0, len(mel) - 1)
    return np.log(np.exp(mel[centre].astype(np.float64)).sum(1) + 1e-9)


class EnergyBaseline:
    """jawOpen = a * log-energy + b (clipped), every other coefficient 0."""

    def __init__(self, a: float, b: float):
        self.a, self.b = a, b

    @classmethod
    def fit(cls, split, max_utts: int = 800) -> "EnergyBaseline":
        idx = np.linspace(0, len(split) - 1, min(max_utts, len(split))).astype(int)
        e = np.concatenate([frame_energy(split.mel_of(i), len(split.bs_of(i))) for i in idx])
        j = np.concatenate([split.bs_of(i)[:, INDEX["jawOpen"]] for i in idx]).astype(np.float64)
        a, b = np.polyfit(e, j, 1)
        return cls(float(a), float(b))

    def predict_pcm(self, pcm16k: np.ndarray) -> np.ndarray:
        k = features.num_frames(len(pcm16k))
        out = np.zeros((k, NUM_BLENDSHAPES), np.float32)
        out[:, INDEX["jawOpen"]] = np.clip(self.a * frame_energy(features.logmel(pcm16k), k) + self.b,
                                           0, 1)
        return out


def pearson(a: np.ndarray, b: np.ndarray) -> float | None:
    """Pearson correlation of two equal-length series; None when either is constant."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if len(a) != len(b):
        raise ValueError(f"series of {len(a)} and {len(b)} frames: correlate equal lengths")
    da, db = a - a.mean(), b - b.mean()
    den = np.sqrt((da * da).sum() * (db * db).sum())
    return None if den < 1e-12 else float((da * db).sum() / den)


def rms_envelope(pcm16k: np.ndarray, n_frames: int, smooth_frames: int = 3) -> np.ndarray:
    """(n_frames,) RMS of the 1/30 s of audio centred on each frame time, moving-mean smoothed."""
    half = int(SAMPLE_RATE // (2 * FPS))
    x = np.concatenate([np.zeros(half, np.float32), np.asarray(pcm16k, np.float32),
                        np.zeros(half + int(SAMPLE_RATE // FPS), np.float32)])
    c = np.concatenate([[0.0], np.cumsum(x.astype(np.float64) ** 2)])
    start = np.round(np.arange(n_frames) * SAMPLE_RATE / FPS).astype(np.int64)  # window start
    rms = np.sqrt((c[start + 2 * half] - c[start]) / (2 * half))
    k = np.ones(smooth_frames) / smooth_frames
    return np.convolve(np.pad(rms, smooth_frames // 2, mode="edge"), k, mode="valid")


def peak_ratio(preds: list[np.ndarray], gts: list[np.ndarray], q: float = 95.0) -> float:
    """mean over clips of the q-th percentile of the predicted series / the same of the truth's."""
    p = np.mean([np.percentile(x, q) for x in preds])
    g = np.mean([np.percentile(x, q) for x in gts])
    if g <= 1e-6:
        raise ValueError("the ground truth never opens the jaw: no peaks to compare")
    return float(p / g)


def jaw_peak_ratio(preds: list[np.ndarray], gts: list[np.ndarray], q: float = 95.0) -> float:
    """peak_ratio of the jawOpen coefficient of (K, 33) clips."""
    return peak_ratio([x[:, JAW] for x in preds], [x[:, JAW] for x in gts], q)


def _phoneme_frames(p: Phoneme, n_frames: int) -> np.ndarray:
    """Frames whose time lies in the phoneme (the nearest one for a phoneme under a frame)."""
    a, b = int(np.ceil(p.start_s * FPS)), int(np.floor(p.end_s * FPS))
    if b < a:
        a = b = int(round(0.5 * (p.start_s + p.end_s) * FPS))
    return np.arange(max(a, 0), min(b, n_frames - 1) + 1)


def bilabial_closures(pred: np.ndarray, gt: np.ndarray,
                      phonemes: tuple[Phoneme, ...]) -> list[tuple[float, float]]:
    """(model's, truth's) largest closure over each /p b m/ phoneme of one clip."""
    cp, cg = lip_closure(pred), lip_closure(gt)
    out = []
    for p in phonemes:
        if p.name.lstrip("',%=") in BILABIALS:
            f = _phoneme_frames(p, min(len(pred), len(gt)))
            if len(f):
                out.append((float(cp[f].max()), float(cg[f].max())))
    return out


def bilabial_closure_rate(pairs: list[tuple[float, float]],
                          reached: float = CLOSURE_REACHED) -> float | None:
    """Fraction of (model, truth) closures where the model reaches `reached` x the truth's."""
    pairs = [(m, g) for m, g in pairs if g > 1e-3]  # a closure the truth makes
    if not pairs:
        return None
    return float(np.mean([m >= reached * g for m, g in pairs]))


def _summarise(per_utt: list[tuple[int, np.ndarray, np.ndarray]]) -> dict:
    lve = np.concatenate([p[1] for p in per_utt])
    eve = np.concatenate([p[2] for p in per_utt])
    out = {"lve_mm": float(lve.mean()), "eve_mm": float(eve.mean()), "per_emotion": {}}
    for e, name in enumerate(EMOTIONS):
        sel = [p for p in per_utt if p[0] == e]
        if sel:
            out["per_emotion"][name] = {
                "lve_mm": float(np.concatenate([p[1] for p in sel]).mean()),
                "eve_mm": float(np.concatenate([p[2] for p in sel]).mean()), "n": len(sel)}
    return out


def speaker_baselines(model, split, idx) -> dict[int, object]:
    """For each utterance in `idx`: the SpeakerBaseline made of its voice's OTHER utterances in
    `idx` (unlabelled), i.e. how the service judges a speaker it has heard for a while. Empty
    when the model has no recogniser."""
    from services.audio2bs.prosody import prosody_features

    if getattr(model, "recogniser", None) is None:
        return {}
    vecs = {i: prosody_features(split.pcm_of(i).astype(np.float32) / 32768.0) for i in idx}
    out = {}
    for i in idx:
        b = model.recogniser.new_baseline()
        b.window = len(idx)
        for j in idx:
            if j != i and split.voice[j] == split.voice[i]:
                b.add(vecs[j])
        out[i] = b
    return out


def recognition_regimes(model, split, idx, seed: int = 0) -> dict:
    """Emotion accuracy of the recogniser alone in the two other regimes: `cold` (each
    utterance from a speaker never heard: the population baseline) and `online` (each voice's
    utterances in a shuffled order, each judged against those heard before it)."""
    from services.audio2bs.prosody import prosody_features

    rec = getattr(model, "recogniser", None)
    if rec is None:
        return {}
    rng = np.random.default_rng(seed)
    cold = online = 0
    for v in np.unique(split.voice[idx]):
        mine = [i for i in idx if split.voice[i] == v]
        rng.shuffle(mine)
        b = rec.new_baseline()
        for i in mine:
            vec = prosody_features(split.pcm_of(i).astype(np.float32) / 32768.0)
            truth = int(split.emotion[i])
            cold += int(rec.probabilities(vec).argmax() == truth)
            online += int(rec.probabilities(vec, b).argmax() == truth)
            b.add(vec)
    return {"emotion_accuracy_cold": cold / len(idx), "emotion_accuracy_online": online / len(idx)}


def evaluate_model(model, split, idx, basis, emotion_mode: str = "auto",
                   phonemes: list[tuple[Phoneme, ...]] | None = None) -> dict:
    """Run `model` (runtime.Audio2BS) on the test utterances `idx`; with the utterances'
    `phonemes` (indexed like the split) also the jaw peak ratio and the bilabial closure rate.
    With `auto` and a recogniser, each utterance's emotion is judged against its speaker's
    other utterances (speaker_baselines)."""
    from tqdm import tqdm

    per_utt, conf = [], np.zeros((len(EMOTIONS), len(EMOTIONS)), np.int64)
    preds, gts, closures = [], [], []
    baselines = speaker_baselines(model, split, idx) if emotion_mode == "auto" else {}
    for i in tqdm(idx, desc="eval", leave=False):
        emo = int(split.emotion[i])
        control = EMOTIONS[emo] if emotion_mode == "label" else "auto"
        r = model.utterance(split.pcm_of(i), SAMPLE_RATE, emotion=control,
                            intensity=float(split.intensity[i]), style=0,
                            baseline=baselines.get(i))
        gt = split.bs_of(i).astype(np.float32)
        k = min(len(gt), len(r.frames))
        lve, eve = lve_eve(r.frames[:k], gt[:k], basis)
        per_utt.append((emo, lve, eve))
        conf[emo, int(np.argmax(r.probabilities))] += 1
        preds.append(r.frames[:k])
        gts.append(gt[:k])
        if phonemes is not None:
            closures += bilabial_closures(r.frames[:k], gt[:k], phonemes[i])
    out = _summarise(per_utt)
    out["confusion"] = conf.tolist()
    out["emotion_accuracy"] = float(np.trace(conf) / max(conf.sum(), 1))
    out["jaw_peak_ratio"] = jaw_peak_ratio(preds, gts)
    if emotion_mode == "auto":
        out["emotion_protocol"] = ("recognised from prosody against the speaker's other held-out "
                                   "utterances (unlabelled)" if baselines else
                                   "recognised by the model's emotion head, clip alone")
        out.update(recognition_regimes(model, split, idx))
    if phonemes is not None:
        out["bilabial_closure_rate"] = bilabial_closure_rate(closures)
        out["n_bilabials"] = len(closures)
    return out


STREAM_SPANS_S = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, None))  # time since the clip began


def stream_lve(model, split, idx, basis, chunk_s: float = 0.1, emotion_mode: str = "auto") -> dict:
    """LVE of the same held-out utterances decoded as a live stream (chunks of `chunk_s`), next
    to the look-ahead the stream needed and the LVE by time since the clip began. `auto`: the
    emotion re-recognised as the audio arrives, against the speaker's other utterances;
    `label`: given, so what is left is the cost of the look-ahead alone."""
    import copy

    baselines = speaker_baselines(model, split, idx) if emotion_mode == "auto" else {}
    chunk = int(chunk_s * SAMPLE_RATE)
    lves, times, lookahead = [], [], 0.0
    for i in idx:
        if i in baselines:
            model.set_baseline("eval", copy.deepcopy(baselines[i]))
        control = EMOTIONS[int(split.emotion[i])] if emotion_mode == "label" else "auto"
        st = model.stream(emotion=control, intensity=float(split.intensity[i]), style=0,
                          speaker="eval")
        pcm = split.pcm_of(i)
        frames = [st.push(pcm[a:a + chunk]) for a in range(0, len(pcm), chunk)] + [st.finish()]
        lookahead = st.lookahead_s
        pred = np.concatenate(frames)
        gt = split.bs_of(i).astype(np.float32)
        k = min(len(gt), len(pred))
        lves.append(lve_eve(pred[:k], gt[:k], basis)[0])
        times.append(np.arange(k) / FPS)
    lve, t = np.concatenate(lves), np.concatenate(times)
    by_time = {}
    for a, b in STREAM_SPANS_S:
        sel = (t >= a) & (t < (b if b is not None else np.inf))
        if sel.any():
            by_time[f"{a:g}-{b:g}s" if b is not None else f"{a:g}s-"] = float(lve[sel].mean())
    return {"stream_lve_mm": float(lve.mean()), "stream_lve_mm_by_time": by_time,
            "stream_chunk_ms": chunk_s * 1000, "stream_algorithmic_lookahead_ms":
            round(lookahead * 1000, 1)}


def split_phonemes(split_path: Path) -> list[tuple[Phoneme, ...]]:
    """The synthesizer's phonemes of every utterance of a stored split (its `phonemes` column)."""
    import json

    with np.load(split_path, allow_pickle=False) as z:
        if "phonemes" not in z.files:
            raise ValueError(f"{split_path} has no phonemes column; rebuild the corpus with "
                             f"`morpheus train audio2bs --corpus-only --rebuild-corpus`")
        rows = z["phonemes"]
    return [tuple(Phoneme(n, float(a), float(b)) for n, a, b in json.loads(str(r))) for r in rows]


REAL_KEYS = ("real_corr_gt", "real_corr_envelope", "real_open_speech", "real_open_silence")


def evaluate_real(model, recordings) -> dict:
    """The mouth metrics on real recordings (`realspeech.AlignedRecording`s, forced only)."""
    from services.audio2bs.align import spoken_mask
    from services.audio2bs.groundtruth import ground_truth

    recs = [a for a in recordings if a.alignment.method == "forced"]
    if not recs:
        raise ValueError("no force-aligned recordings to evaluate on")
    pred, gt, env, speech = [], [], [], []
    for a in recs:
        r = model.utterance(a.pcm, SAMPLE_RATE, emotion="neutral", intensity=1.0, style=0)
        k = len(r.frames)
        pred.append(r.frames[:, JAW])
        gt.append(ground_truth(a.alignment.phonemes, k, "neutral", 1.0)[:, JAW])
        env.append(rms_envelope(a.pcm, k))
        speech.append(spoken_mask(a.alignment.phonemes, k, FPS))
    p, g, e, m = (np.concatenate(x) for x in (pred, gt, env, speech))
    return {"real_corr_gt": pearson(p, g), "real_corr_envelope": pearson(p, e),
            "real_open_speech": float(p[m].mean()), "real_open_silence": float(p[~m].mean()),
            "gt_open_speech": float(g[m].mean()), "gt_open_silence": float(g[~m].mean()),
            "gt_corr_envelope": pearson(g, e),
            # the synthetic jaw_peak_ratio's definition, on the real recordings
            "real_jaw_peak_ratio": peak_ratio(pred, gt),
            "n_recordings": len(recs), "n_not_force_aligned": len(recordings) - len(recs),
            "seconds": float(len(p) / FPS), "speech_fraction": float(m.mean()),
            "recordings": [a.recording.name for a in recs]}


def real_speech_report(model, cache: Path | None) -> dict:
    """evaluate_real on the EVAL recordings, or {"missing": how to fetch them}."""
    from services.audio2bs import realspeech

    try:
        recs = realspeech.aligned(cache or realspeech.DEFAULT_CACHE, "eval")
    except realspeech.RealSpeechMissing as e:
        return {"missing": str(e)}
    return evaluate_real(model, recs)


def evaluate_all(corpus_dir: Path, checkpoint: Path, no_dtw: Path | None,
                 one_encoder: Path | None, limit: int = 0, threads: int = 1,
                 realspeech_cache: Path | None = None) -> dict:
    from services.audio2bs.corpus import ensure_corpus, load_split
    from services.audio2bs.runtime import Audio2BS

    paths = ensure_corpus(Path(corpus_dir), training=False)
    test = load_split(paths["test"])
    idx = list(range(len(test)))[: limit or None]
    phonemes = split_phonemes(paths["test"])
    basis = _rig_basis()
    report: dict = {"metric": "LVE/EVE: per-frame max plain-L2 landmark error (mm) on the "
                              "virtual face, mean over frames; held-out voices and sentences",
                    "n_utterances": len(idx)}
    models = {"full": checkpoint, "no_dtw": no_dtw, "one_encoder": one_encoder}
    for name, path in models.items():
        if path is None or not Path(path).exists():
            report[name] = None
            continue
        m = Audio2BS.load(path, threads=threads)
        report[name] = evaluate_model(m, test, idx, basis, phonemes=phonemes)
        report[name]["checkpoint"] = str(path)
    full = Audio2BS.load(checkpoint, threads=threads)
    report["full_stream"] = stream_lve(full, test, idx, basis)
    report["full_stream_label"] = stream_lve(full, test, idx, basis, emotion_mode="label")
    report["real_speech"] = real_speech_report(full, realspeech_cache)
    report["full_label_control"] = evaluate_model(full, test, idx, basis, emotion_mode="label",
                                                  phonemes=phonemes)
    base = EnergyBaseline.fit(load_split(paths["train"]))
    per = []
    for i in idx:
        gt = test.bs_of(i).astype(np.float32)
        pred = base.predict_pcm(test.pcm_of(i).astype(np.float32) / 32768.0)
        k = min(len(gt), len(pred))
        lv, ev = lve_eve(pred[:k], gt[:k], basis)
        per.append((int(test.emotion[i]), lv, ev))
    report["baseline"] = {**_summarise(per), "a": base.a, "b": base.b}

    def g(name, key):
        v = None if report.get(name) is None else report[name].get(key)
        return None if v is None else round(v, 4)

    report["summary"] = {"lve_mm": g("full", "lve_mm"), "eve_mm": g("full", "eve_mm"),
                         "lve_mm_no_dtw": g("no_dtw", "lve_mm"),
                         "lve_mm_one_encoder": g("one_encoder", "lve_mm"),
                         "lve_mm_baseline": g("baseline", "lve_mm"),
                         "emotion_accuracy": g("full", "emotion_accuracy"),
                         "emotion_accuracy_cold": g("full", "emotion_accuracy_cold"),
                         "emotion_accuracy_online": g("full", "emotion_accuracy_online"),
                         "stream_lve_mm": g("full_stream", "stream_lve_mm"),
                         # the emotion given: what the look-ahead alone costs (the utterance
                         # mode's figure with the label is full_label_control's lve_mm)
                         "stream_lve_mm_label": g("full_stream_label", "stream_lve_mm"),
                         "lve_mm_label": g("full_label_control", "lve_mm"),
                         "jaw_peak_ratio": g("full", "jaw_peak_ratio"),
                         "bilabial_closure_rate": g("full", "bilabial_closure_rate")}
    real = report["real_speech"]
    for key in REAL_KEYS:
        report["summary"][key] = g("real_speech", key)
    lines = [f"{'model':<22}{'LVE mm':>9}{'EVE mm':>9}"]
    for name in ("full", "full_label_control", "no_dtw", "one_encoder", "baseline"):
        if report.get(name):
            lines.append(f"{name:<22}{report[name]['lve_mm']:>9.3f}{report[name]['eve_mm']:>9.3f}")
    lines.append("per emotion (full, auto): " + ", ".join(
        f"{k} {v['lve_mm']:.2f}/{v['eve_mm']:.2f}"
        for k, v in report["full"]["per_emotion"].items()))
    lines.append("confusion (rows true, cols recognised; " + " ".join(EMOTIONS) + "):")
    lines += ["  " + " ".join(f"{c:3d}" for c in row) for row in report["full"]["confusion"]]
    if "missing" in real:
        lines.append(f"real speech: not evaluated: {real['missing']}")
    else:
        def f(key):
            return "n/a" if real[key] is None else f"{real[key]:.3f}"

        lines.append(f"real speech ({real['n_recordings']} recordings, {real['seconds']:.0f} s): "
                     f"jawOpen speech {f('real_open_speech')} / silence {f('real_open_silence')} "
                     f"(truth {f('gt_open_speech')} / {f('gt_open_silence')}); corr with truth "
                     f"{f('real_corr_gt')}, with RMS envelope {f('real_corr_envelope')}")
    report["lines"] = lines
    return report
