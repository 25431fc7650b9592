"""Real recorded human speech with transcripts, for evaluation (and, later, training) of audio2bs.

The recordings are Debian's Asterisk core voice prompts in US English, spoken by Allison Smith
(CC-BY-SA-3.0; `asterisk-core-sounds-en-wav` holds the 8 kHz 16-bit WAV files and
`asterisk-core-sounds-en` the transcript, `core-sounds-en.txt.gz`). They are fetched once with
`apt-get download` + `dpkg-deb -x` (no root needed) into a cache folder:

    python -m services.audio2bs.realspeech            # -> runs/audio2bs/realspeech/manifest.json

The manifest names every recording (package, path inside it, transcript, duration) and its split:
a recording is in `eval` when the SHA-1 of its name falls in the first `eval_fraction` of the hash
space, so the split depends on nothing but the name and survives new or removed files. Prompts
that are not speech (tones, silence, sounds) or whose numbers have no single spoken form ("1234",
"28.8") are listed under `excluded` with the reason.

Alignments (`align.Aligner`) are computed on first use and kept in `alignments.json` beside it.
"""
from __future__ import annotations

import gzip
import hashlib
import json
import logging
import re
import shutil
import subprocess
import wave
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from services.audio2bs import features
from services.audio2bs.align import Aligner, Alignment, normalise_text
from services.audio2bs.espeak import Phoneme

log = logging.getLogger("morpheus.audio2bs.realspeech")

DEFAULT_CACHE = Path(__file__).resolve().parents[2] / "runs" / "audio2bs" / "realspeech"
FETCH_COMMAND = "python -m services.audio2bs.realspeech"


class RealSpeechMissing(FileNotFoundError):
    """The recordings have not been fetched into the cache folder."""


class FetchError(RuntimeError):
    """apt-get or dpkg-deb could not provide a package, with what to do about it."""


@dataclass(frozen=True)
class Source:
    """One Debian package of recordings and the package and path of its transcript."""
    package: str
    transcript_package: str
    transcript_path: str  # inside transcript_package; lines "name: text"
    sound_dir: str  # inside package; a transcript name is a path below it without ".wav"
    licence: str
    speaker: str


ASTERISK_EN = Source(package="asterisk-core-sounds-en-wav",
                     transcript_package="asterisk-core-sounds-en",
                     transcript_path="usr/share/doc/asterisk-core-sounds-en/core-sounds-en.txt.gz",
                     sound_dir="usr/share/asterisk/sounds/en_US_f_Allison",
                     licence="CC-BY-SA-3.0", speaker="Allison Smith (female, US English)")


@dataclass(frozen=True)
class RealSpeechConfig:
    sources: tuple[Source, ...] = (ASTERISK_EN,)
    # 1 in 5 recordings held out for evaluation: ~100 prompts, a few minutes of speech.
    eval_fraction: float = 0.2

    def __post_init__(self):
        if not 0.0 < self.eval_fraction < 1.0:
            raise ValueError(f"eval_fraction={self.eval_fraction} must be in (0, 1) so that both "
                             f"splits have recordings")


@dataclass(frozen=True)
class Recording:
    name: str  # the transcript's name, e.g. "vm-intro" or "digits/7"
    package: str
    path: str  # relative to the cache's extracted root
    transcript: str
    split: str  # "train" or "eval"
    duration_s: float


def split_of(name: str, eval_fraction: float) -> str:
    """"eval" or "train", from the name alone (SHA-1, so stable across machines and Pythons)."""
    h = int(hashlib.sha1(name.encode()).hexdigest()[:8], 16) / 2 ** 32
    return "eval" if h < eval_fraction else "train"


def exclusion_reason(transcript: str) -> str | None:
    """Why a prompt cannot serve as speech with a known text, or None when it can."""
    words = normalise_text(transcript)
    if not words:
        return "no speech in the transcript (a tone, silence or a sound)"
    if any(re.search(r"\d", w) for w in words):
        return "a number with more than one spoken form"
    return None


def parse_transcript(text: str) -> dict[str, str]:
    """"name: text" lines -> {name: text}; ';' lines are comments."""
    out = {}
    for line in text.splitlines():
        if not line.strip() or line.startswith(";") or ":" not in line:
            continue
        name, _, said = line.partition(":")
        out[name.strip()] = said.strip()
    return out


def _run(cmd: list[str], cwd: Path, hint: str) -> None:
    if shutil.which(cmd[0]) is None:
        raise FetchError(f"`{cmd[0]}` is not installed: the recordings come from Debian packages; "
                         f"run this on Debian/Ubuntu")
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        raise FetchError(f"`{' '.join(cmd)}` failed ({r.stderr.strip()[-300:]}); {hint}")


def _download(package: str, debs: Path, root: Path) -> None:
    debs.mkdir(parents=True, exist_ok=True)
    if not list(debs.glob(f"{package}_*.deb")):
        _run(["apt-get", "download", package], debs,
             "if apt says it cannot locate the package, its lists are missing: run "
             "`apt-get update` as root, then fetch again")
    deb = sorted(debs.glob(f"{package}_*.deb"))[-1]
    _run(["dpkg-deb", "-x", str(deb), str(root)], debs, "the .deb may be truncated: delete it "
         f"({deb}) and fetch again")


def fetch(cache: Path = DEFAULT_CACHE, config: RealSpeechConfig = RealSpeechConfig()) -> Path:
    """Download and unpack the packages (once), write the manifest; returns its path."""
    cache = Path(cache)
    root = cache / "root"
    recordings, excluded = [], []
    for src in config.sources:
        for pkg in (src.package, src.transcript_package):
            _download(pkg, cache / "debs", root)
        text = gzip.decompress((root / src.transcript_path).read_bytes()).decode("utf-8",
                                                                                 "replace")
        for name, said in sorted(parse_transcript(text).items()):
            wav = Path(src.sound_dir) / f"{name}.wav"
            reason = None if (root / wav).exists() else f"no {wav} in {src.package}"
            reason = reason or exclusion_reason(said)
            if reason:
                excluded.append({"name": name, "transcript": said, "reason": reason})
                continue
            with wave.open(str(root / wav)) as w:
                dur = w.getnframes() / w.getframerate()
            recordings.append(Recording(name, src.package, str(wav), said,
                                        split_of(name, config.eval_fraction), round(dur, 3)))
    manifest = {"sources": [asdict(s) for s in config.sources],
                "eval_fraction": config.eval_fraction,
                "split_rule": "eval when int(sha1(name)[:8], 16) / 2**32 < eval_fraction",
                "recordings": [asdict(r) for r in recordings], "excluded": excluded}
    path = cache / "manifest.json"
    path.write_text(json.dumps(manifest, indent=1))
    return path


def load_manifest(cache: Path = DEFAULT_CACHE) -> list[Recording]:
    path = Path(cache) / "manifest.json"
    if not path.exists():
        raise RealSpeechMissing(f"no real recordings at {cache}: fetch them once with "
                                f"`{FETCH_COMMAND} --cache {cache}` (apt-get download, ~18 MB)")
    return [Recording(**r) for r in json.loads(path.read_text())["recordings"]]


def load_pcm(cache: Path, rec: Recording) -> np.ndarray:
    """A recording as float32 mono at 16 kHz."""
    with wave.open(str(Path(cache) / "root" / rec.path)) as w:
        if w.getsampwidth() != 2:
            raise features.AudioError(f"{rec.path}: {8 * w.getsampwidth()}-bit audio; expected "
                                      f"16-bit PCM")
        raw = np.frombuffer(w.readframes(w.getnframes()), np.int16).reshape(-1, w.getnchannels())
        # scale while still int16 (to_float mixes a 2-D array down to float before scaling)
        pcm = features.to_float(raw[:, 0] if raw.shape[1] == 1 else raw.mean(1).astype(np.int16))
        return features.resample(pcm, w.getframerate())


@dataclass(frozen=True)
class AlignedRecording:
    recording: Recording
    pcm: np.ndarray  # (N,) float32 at 16 kHz
    alignment: Alignment


def _alignment_to_json(a: Alignment) -> dict:
    return {"method": a.method, "unknown_words": list(a.unknown_words),
            "words": [list(w) for w in a.words],
            "phonemes": [[p.name, p.start_s, p.end_s] for p in a.phonemes]}


def _alignment_from_json(d: dict) -> Alignment:
    return Alignment(tuple(Phoneme(n, float(s), float(e)) for n, s, e in d["phonemes"]),
                     tuple((w, float(s), float(e)) for w, s, e in d["words"]), d["method"],
                     tuple(d["unknown_words"]))


def aligned(cache: Path = DEFAULT_CACHE, split: str = "eval",
            aligner: Aligner | None = None) -> list[AlignedRecording]:
    """The recordings of `split` with their alignments (computed once, then read from
    alignments.json: ~0.1 s a recording on one core)."""
    if split not in ("train", "eval"):
        raise ValueError(f"split {split!r}: 'train' or 'eval'")
    cache = Path(cache)
    recs = [r for r in load_manifest(cache) if r.split == split]
    store = cache / "alignments.json"
    known = json.loads(store.read_text()) if store.exists() else {}
    out, added = [], False
    for rec in recs:
        pcm = load_pcm(cache, rec)
        if rec.name not in known:
            aligner = aligner or Aligner()
            known[rec.name] = _alignment_to_json(aligner.align(pcm, rec.transcript))
            added = True
        out.append(AlignedRecording(rec, pcm, _alignment_from_json(known[rec.name])))
    if added:
        store.write_text(json.dumps(known))
    fallback = [a.recording.name for a in out if a.alignment.method != "forced"]
    if fallback:
        log.warning("%d of %d %s recordings were not force-aligned (words missing from the "
                    "dictionary): %s", len(fallback), len(out), split, ", ".join(fallback))
    return out


def training_utterances(cache: Path = DEFAULT_CACHE) -> list[tuple[str, np.ndarray,
                                                                   tuple[Phoneme, ...]]]:
    """(name, 16 kHz float32 PCM, phonemes) of every force-aligned TRAIN recording, for the
    corpus to add real voices (ground truth: groundtruth.ground_truth(phonemes, ...)). Recordings
    that only got phone recognition are left out: their phones are guesses."""
    return [(a.recording.name, a.pcm, a.alignment.phonemes) for a in aligned(cache, "train")
            if a.alignment.method == "forced"]


def main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog=FETCH_COMMAND, description="fetch the real recordings "
                                "(Debian's Asterisk prompts) and write their manifest")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    p.add_argument("--align", action="store_true", help="also align both splits now")
    args = p.parse_args(argv)
    path = fetch(args.cache)
    recs = load_manifest(args.cache)
    for split in ("train", "eval"):
        sel = [r for r in recs if r.split == split]
        print(f"{split}: {len(sel)} recordings, {sum(r.duration_s for r in sel) / 60:.1f} min")
        if args.align:
            aligned(args.cache, split)
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
