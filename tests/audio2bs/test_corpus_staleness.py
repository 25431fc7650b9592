"""A corpus whose ground truth was made with other tables (templates, visemes...) is rebuilt, not
trained on: corpus.json records the tables' fingerprint."""
import json

from services.audio2bs import corpus
from services.audio2bs.groundtruth import definition_hash


def _corpus(folder, **meta):
    for split in ("train", "test"):
        (folder / f"{split}.npz").write_bytes(b"")
    (folder / "corpus.json").write_text(json.dumps(meta))


def test_a_corpus_built_with_the_current_tables_is_kept(tmp_path, monkeypatch):
    _corpus(tmp_path, ground_truth=definition_hash())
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
