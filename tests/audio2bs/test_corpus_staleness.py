"""A corpus whose ground truth was made with other tables (templates, visemes...) is rebuilt, not
trained on: corpus.json records the tables' fingerprint."""
import json

from services.audio2bs import corpus
from services.audio2bs.groundtruth import definition_hash

EDGES = {"edge_silence_ms": list(corpus.CorpusConfig().edge_silence_ms)}


def _corpus(folder, **meta):
    for split in ("train", "test"):
        (folder / f"{split}.npz").write_bytes(b"")
    (folder / "corpus.json").write_text(json.dumps(meta))


def test_a_corpus_built_with_the_current_tables_is_kept(tmp_path, monkeypatch):
    _corpus(tmp_path, ground_truth=definition_hash(), config=EDGES)
    monkeypatch.setattr(corpus, "build_corpus", lambda *a, **k: (_ for _ in ()).throw(
        AssertionError("rebuilt a current corpus")))
    assert corpus.ensure_corpus(tmp_path) == {s: tmp_path / f"{s}.npz" for s in ("train", "test")}


def test_a_corpus_from_other_or_unrecorded_tables_is_rebuilt(tmp_path, monkeypatch, caplog):
    built = []
    monkeypatch.setattr(corpus, "build_corpus", lambda folder, cfg, progress: built.append(folder)
                        or {"train": folder / "train.npz", "test": folder / "test.npz"})
    _corpus(tmp_path, ground_truth="0123456789abcdef")
    assert corpus.stale_ground_truth(tmp_path) == "0123456789abcdef"
    corpus.ensure_corpus(tmp_path)
    _corpus(tmp_path)  # written before the fingerprint existed
    assert corpus.stale_ground_truth(tmp_path) == "unknown"
    corpus.ensure_corpus(tmp_path)
    assert built == [tmp_path, tmp_path]
    assert "rebuilding" in caplog.text


def test_the_fingerprint_changes_with_a_template(monkeypatch):
    from services.audio2bs import groundtruth

    before = definition_hash()
    monkeypatch.setitem(groundtruth.TEMPLATES, "happy", {"mouthSmileLeft": 0.1})
    assert definition_hash() != before


def test_a_facs_corpus_is_kept_as_facs_and_rebuilt_when_the_shipped_templates_are_asked(
        tmp_path, monkeypatch):
    built = []
    monkeypatch.setattr(corpus, "build_corpus", lambda folder, cfg, progress: built.append(
        cfg.templates) or {"train": folder / "train.npz", "test": folder / "test.npz"})
    _corpus(tmp_path, ground_truth=definition_hash("facs"), config={"templates": "facs", **EDGES})
    corpus.ensure_corpus(tmp_path)  # its own table: current, kept (an eval reads it as built)
    corpus.ensure_corpus(tmp_path, templates="facs")
    assert built == []
    corpus.ensure_corpus(tmp_path, templates="shipped")
    assert built == ["shipped"]
    assert definition_hash("facs") != definition_hash("shipped")


def test_the_facs_table_changes_the_expression_and_not_the_speech():
    import numpy as np

    from services.audio2bs.espeak import Phoneme
    from services.audio2bs.groundtruth import ground_truth
    from shared.blendshapes import INDEX

    phonemes = (Phoneme("_", 0.0, 0.2), Phoneme("b", 0.2, 0.28), Phoneme("a:", 0.28, 0.6),
                Phoneme("_", 0.6, 1.0))
    shipped = ground_truth(phonemes, 30, "angry", 1.0)
    facs = ground_truth(phonemes, 30, "angry", 1.0, templates="facs")
    press = INDEX["mouthPressLeft"]
    assert facs[15, press] > shipped[15, press] + 0.3  # AU23/24: the FACS angry presses the lips
    assert np.array_equal(facs[:, INDEX["jawOpen"]], shipped[:, INDEX["jawOpen"]])
    assert np.array_equal(ground_truth(phonemes, 30, "neutral", 1.0, templates="facs"),
                          ground_truth(phonemes, 30, "neutral", 1.0))


def test_a_corpus_from_before_the_edge_silence_is_rebuilt_for_training_not_for_evaluation(
        tmp_path, monkeypatch, caplog):
    built = []
    monkeypatch.setattr(corpus, "build_corpus", lambda folder, cfg, progress: built.append(
        cfg.edge_silence_ms) or {"train": folder / "train.npz", "test": folder / "test.npz"})
    _corpus(tmp_path, ground_truth=definition_hash(), config={"templates": "shipped"})
    assert corpus.predates_edge_silence(tmp_path)
    corpus.ensure_corpus(tmp_path, training=False)  # the held-out split has no edges: kept
    assert built == []
    corpus.ensure_corpus(tmp_path)
    assert built == [corpus.CorpusConfig().edge_silence_ms]
    assert "edge silence" in caplog.text
    _corpus(tmp_path, ground_truth=definition_hash(),
            config={"templates": "shipped", "edge_silence_ms": [300, 2000]})  # chosen: kept
    corpus.ensure_corpus(tmp_path)
    assert built == [corpus.CorpusConfig().edge_silence_ms]
