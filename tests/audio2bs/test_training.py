"""Training on a tiny synthesized corpus: it learns, and a resumed run equals an unbroken one."""
import numpy as np
import pytest
import torch

from services.audio2bs.corpus import CorpusConfig, build_corpus, load_split
from services.audio2bs.model import ModelConfig, load_checkpoint
from services.audio2bs.train import TrainConfig, train

TINY = ModelConfig(d_model=32, d_emotion=16, n_heads=2, d_ff=64, attn_past=8)


@pytest.fixture(scope="module")
def tiny_corpus(tmp_path_factory):
    cfg = CorpusConfig(train_sentences=3, test_sentences=1, train_voices=("en-us+m1", "en+f1"),
                       test_voices=("en-us+m7",), emotions=("neutral", "happy", "sad"), workers=1,
                       real_speech=False)
    paths = build_corpus(tmp_path_factory.mktemp("corpus"), cfg, progress=False)
    return load_split(paths["train"]), load_split(paths["test"])


def _cfg(**kw):
    return TrainConfig(**{"steps": 40, "batch_pairs": 4, "eval_every": 10,
                          "checkpoint_every": 10, "warmup": 5, "model": TINY, **kw})


def test_training_reduces_the_reconstruction_losses(tiny_corpus, tmp_path):
    tr, te = tiny_corpus
    r = train(tr, te, _cfg(), tmp_path / "run", progress=False, out=tmp_path / "m.pt")
    h = r["history"]
    # the landmark term (mm on the face) leads; the coefficient terms follow it down (measured:
    # landmark 17.2 -> 4.1, total 2.55 -> 1.02, self 0.214 -> 0.130 in 40 steps)
    assert h[-1]["train"]["landmark"] < 0.5 * h[0]["train"]["landmark"]
    assert h[-1]["train"]["total"] < 0.6 * h[0]["train"]["total"]
    assert h[-1]["train"]["self"] < 0.75 * h[0]["train"]["self"]
    assert h[-1]["train"]["cross"] < 0.75 * h[0]["train"]["cross"]
    ck = load_checkpoint(tmp_path / "m.pt")
    assert ck["step"] == 40 and ck["model_config"]["d_model"] == 32 and ck["history"] == h


def test_a_resumed_run_ends_where_an_unbroken_run_ends(tiny_corpus, tmp_path):
    tr, te = tiny_corpus
    cfg = _cfg(steps=12, eval_every=4, checkpoint_every=4)
    train(tr, te, cfg, tmp_path / "a", progress=False)
    part = train(tr, te, cfg, tmp_path / "b", progress=False, stop_after=8)
    assert part["step"] == 8 and not (tmp_path / "b" / "final.pt").exists()
    b = train(tr, te, cfg, tmp_path / "b", progress=False, resume=True)
    assert b["step"] == 12
    wa = load_checkpoint(tmp_path / "a" / "final.pt")["state_dict"]
    wb = load_checkpoint(tmp_path / "b" / "final.pt")["state_dict"]
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="another config"):
        train(tr, te, _cfg(steps=13), tmp_path / "b", progress=False, resume=True)


def test_ablations_train_the_same_way(tiny_corpus, tmp_path):
    tr, te = tiny_corpus
    for ab in ("no_dtw", "one_encoder"):
        r = train(tr, te, _cfg(steps=4, eval_every=4, ablation=ab), tmp_path / ab,
                  progress=False)
        ck = load_checkpoint(tmp_path / ab / "final.pt")
        assert ck["ablation"] == ab and np.isfinite(r["history"][-1]["train"]["total"])
    assert load_checkpoint(tmp_path / "one_encoder" / "final.pt")["model_config"]["one_encoder"]


def test_a_registered_second_model_trains_through_the_same_loop(tiny_corpus, tmp_path):
    """train.py knows no model class: a second one (the contract test's) trains, checkpoints
    with its architecture, and the runtime loads what it wrote."""
    from services.audio2bs import model as audio2bs_model
    from services.audio2bs.runtime import Audio2BS
    from tests.audio2bs.test_model_contract import SmoothingConfig, SmoothingModel

    tr, te = tiny_corpus
    audio2bs_model.register(SmoothingModel)
    try:
        cfg = _cfg(steps=6, eval_every=3, model=SmoothingConfig())
        torch.manual_seed(cfg.seed)  # train() seeds the same way before building the model
        initial = audio2bs_model.build_model(cfg.model).state_dict()
        train(tr, te, cfg, tmp_path / "s", progress=False, out=tmp_path / "s.pt")
        ck = load_checkpoint(tmp_path / "s.pt")
        assert ck["architecture"] == "test-smoothing" and ck["step"] == 6
        assert not torch.equal(ck["state_dict"]["conv.weight"], initial["conv.weight"])
        assert isinstance(Audio2BS.load(tmp_path / "s.pt").net, SmoothingModel)
    finally:
        del audio2bs_model.ARCHITECTURES[SmoothingModel.architecture]


def test_refitting_the_recogniser_keeps_the_network_and_restores_recognition(tiny_corpus, tmp_path,
                                                                              capsys):
    from services.audio2bs.runtime import Audio2BS
    from services.audio2bs.train_cli import refit_recognisers

    tr, te = tiny_corpus
    path = tmp_path / "m.pt"
    train(tr, te, _cfg(steps=4, eval_every=4), tmp_path / "run", progress=False, out=path)
    ck = load_checkpoint(path)
    weights = ck["state_dict"]
    del ck["emotion_recogniser"]  # a checkpoint from before the recogniser
    torch.save(ck, path)
    assert Audio2BS.load(path).recogniser is None
    assert refit_recognisers(tr, [path], seed=0) == 0
    assert '"recogniser_refitted"' in capsys.readouterr().out
    after = load_checkpoint(path)
    for k in weights:
        assert torch.equal(after["state_dict"][k], weights[k])
    m = Audio2BS.load(path)
    assert m.recogniser is not None
    r = m.utterance(te.pcm_of(0), 16000, emotion="auto")
    assert r.probabilities.shape == (7,) and abs(float(r.probabilities.sum()) - 1) < 1e-5
    with pytest.raises(SystemExit, match="train it first"):
        refit_recognisers(tr, [tmp_path / "absent.pt"], seed=0)


def test_fine_tuning_starts_from_the_checkpoints_weights_and_says_so(tiny_corpus, tmp_path):
    tr, te = tiny_corpus
    train(tr, te, _cfg(steps=4, eval_every=4), tmp_path / "a", progress=False,
          out=tmp_path / "a.pt")
    start = load_checkpoint(tmp_path / "a.pt")
    # a learning rate of ~0: the fine-tuned weights are the checkpoint's, not a fresh init's
    cfg = _cfg(steps=1, eval_every=1, lr=1e-12, lr_min=1e-12, warmup=1, seed=5)
    train(tr, te, cfg, tmp_path / "b", progress=False, out=tmp_path / "b.pt",
          init=tmp_path / "a.pt")
    tuned = load_checkpoint(tmp_path / "b.pt")
    for k, w in start["state_dict"].items():
        torch.testing.assert_close(tuned["state_dict"][k], w, rtol=0, atol=1e-6)
    assert tuned["initialised_from"] == str(tmp_path / "a.pt")


def test_a_network_without_a_gate_fine_tunes_into_one_with_its_gate_learning(tiny_corpus,
                                                                               tmp_path):
    from dataclasses import replace

    tr, te = tiny_corpus
    train(tr, te, _cfg(steps=4, eval_every=4), tmp_path / "a", progress=False,
          out=tmp_path / "a.pt")
    start = load_checkpoint(tmp_path / "a.pt")
    cfg = _cfg(steps=6, eval_every=3, lambda_gate=0.5, model=replace(TINY, closure_gate=True))
    r = train(tr, te, cfg, tmp_path / "b", progress=False, out=tmp_path / "b.pt",
              init=tmp_path / "a.pt")
    tuned = load_checkpoint(tmp_path / "b.pt")
    assert tuned["model_config"]["closure_gate"] and "gate.weight" in tuned["state_dict"]
    assert not torch.equal(tuned["state_dict"]["gate.weight"], torch.zeros_like(
        tuned["state_dict"]["gate.weight"]))  # the cross-entropy moved the fresh gate
    assert all(h["train"]["gate"] > 0 for h in r["history"])  # and it was in the loss
    assert set(start["state_dict"]) < set(tuned["state_dict"])


def test_the_cli_fine_tunes_from_a_copy_of_the_checkpoint_with_its_config_and_a_new_margin(
        tmp_path):
    import argparse

    from services.audio2bs.train_cli import CHECKPOINTS, _fine_tune_start

    args = argparse.Namespace(output_margin=0.1, closure_gate=None, runs=tmp_path)
    kw: dict = {}
    start = _fine_tune_start(CHECKPOINTS["none"], kw, args)
    shipped = load_checkpoint(CHECKPOINTS["none"])
    assert start != CHECKPOINTS["none"] and start.read_bytes() == CHECKPOINTS["none"].read_bytes()
    assert kw["model"].output_margin == 0.1
    assert kw["model"].closure_gate == shipped["model_config"].get("closure_gate", False)
    for weight, gated in ((0.0, False), (0.5, True)):  # --closure-gate 0 / 0.5
        chosen: dict = {}
        _fine_tune_start(CHECKPOINTS["none"], chosen, argparse.Namespace(
            output_margin=None, closure_gate=weight, runs=tmp_path))
        assert chosen["model"].closure_gate is gated
        assert chosen["model"].output_margin == shipped["model_config"]["output_margin"]
    assert kw["model"].d_model == shipped["model_config"]["d_model"]
    with pytest.raises(SystemExit, match="no checkpoint"):
        _fine_tune_start(tmp_path / "missing.pt", {}, args)
