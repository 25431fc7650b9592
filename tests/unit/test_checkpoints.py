import collections

import pytest
import torch

from shared.checkpoints import load_checkpoint


class NotData(collections.UserDict):
    """A pickled class: loading it would mean running code from the file."""


def test_a_checkpoint_holding_code_is_refused_with_the_remedy(tmp_path):
    p = tmp_path / "evil.pt"
    torch.save({"kind": "k", "version": 1, "x": NotData(a=1)}, p)
    with pytest.raises(ValueError, match=r"not a readable checkpoint \(it holds code, not only data: "
                                         r"Unsupported global: GLOBAL .*NotData\); remake it with `make one`"):
        load_checkpoint(p, "k", 1, "make one")


def test_kind_version_and_missing_files_are_named(tmp_path):
    p = tmp_path / "ok.pt"
    torch.save({"kind": "k", "version": 2, "w": torch.zeros(3)}, p)
    assert load_checkpoint(p, "k", 2, "r")["w"].shape == (3,)
    with pytest.raises(ValueError, match="is not a j checkpoint"):
        load_checkpoint(p, "j", 2, "r")
    with pytest.raises(ValueError, match="version 2, this build reads 1"):
        load_checkpoint(p, "k", 1, "r")
    with pytest.raises(KeyError):
        load_checkpoint(tmp_path / "none.pt", "k", 1, "r", error=KeyError)
