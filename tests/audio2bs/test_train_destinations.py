"""`morpheus train audio2bs --out`: decided before training where each model goes, so hours of
training never end in IsADirectoryError (what `--out DIR` gave for one ablation) or in the shipped
files overwritten (what `--ablation all --out DIR` did: --out was ignored)."""
import pytest

from services.audio2bs.train_cli import CHECKPOINTS, checkpoint_destinations

ALL = ("none", "no_dtw", "one_encoder")


def test_without_out_the_models_go_where_they_ship():
    assert checkpoint_destinations(None, ALL) == CHECKPOINTS


def test_an_out_folder_takes_each_model_under_its_shipped_name(tmp_path):
    assert checkpoint_destinations(tmp_path, ("none",)) == {"none": tmp_path / "audio2bs.pt"}
    new = tmp_path / "not-yet"
    dest = checkpoint_destinations(f"{new}/", ALL)
    assert dest == {ab: new / CHECKPOINTS[ab].name for ab in ALL}
    assert not any(str(p).startswith(str(CHECKPOINTS["none"].parent)) for p in dest.values())


def test_one_file_for_several_models_is_refused_before_training(tmp_path):
    assert checkpoint_destinations(tmp_path / "mine.pt", ("no_dtw",)) == {
        "no_dtw": tmp_path / "mine.pt"}
    with pytest.raises(SystemExit, match="give a folder"):
        checkpoint_destinations(tmp_path / "mine.pt", ALL)
