"""Every head has its own default dataset and checkpoints (models/<robot id>/): training writes
them there, the service loads them from there, and a head without them is told what to run."""
import argparse
from pathlib import Path

import pytest

from services.inverse import train_cli
from services.inverse.config import InverseConfig
from services.inverse.core import InverseCore
from shared import checkpoints
from shared.checkpoints import babble_path, model_path
from shared.robot_spec import ROBOTS_DIR, load_spec
from tests.inverse.twin_data import twin_dataset
from tests.support.fabric import spawn


def renamed_head(folder, robot_id):
    """The 16-motor head under another robot id, with its twin face beside it: a head nothing has
    been trained for."""
    path = folder / f"{robot_id}.toml"
    path.write_text((ROBOTS_DIR / "morpheus-16.toml").read_text().replace(
        'id = "morpheus16"', f'id = "{robot_id}"', 1))
    (folder / f"{robot_id}.twin.toml").write_text((ROBOTS_DIR / "morpheus-16.twin.toml").read_text(
    ).replace('robot = "morpheus16"', f'robot = "{robot_id}"', 1))
    return path


def test_the_service_defaults_to_the_robots_own_checkpoints():
    default, small = load_spec(), load_spec(ROBOTS_DIR / "morpheus-16.toml")
    cfg = InverseConfig()
    assert cfg.selfmodel_path(default) == checkpoints.REPO / "models" / "morpheus" / "selfmodel.pt"
    assert cfg.inverse_path(small) == checkpoints.REPO / "models" / "morpheus16" / "inverse.pt"
    # The shipped checkpoints sit where the default head looks for them, and load for it.
    core = InverseCore.from_config(default, cfg)
    assert tuple(core.motor_ids) == default.expression_ids
    # An explicit path still wins.
    assert InverseConfig(selfmodel=Path("x.pt")).selfmodel_path(small) == Path("x.pt")


def test_a_head_without_checkpoints_is_told_to_babble_then_train_for_its_spec(tmp_path):
    spec = renamed_head(tmp_path, "untrainedhead")
    proc = spawn(["-m", "services.inverse", "--robot", str(spec)])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1, out
    want = model_path("untrainedhead", "selfmodel")
    assert (f"no checkpoint at {want}; make one with `morpheus babble --robot {spec}` then "
            f"`morpheus train selfmodel --robot {spec}`") in out


def test_training_reads_and_writes_the_heads_own_paths_by_default(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoints, "MODELS_ROOT", tmp_path / "models")
    monkeypatch.setattr(checkpoints, "BABBLE_DIR", tmp_path / "babble")
    spec_path = renamed_head(tmp_path, "smallhead")
    spec = load_spec(spec_path)
    common = {"robot": str(spec_path), "runs": tmp_path / "runs", "no_progress": True, "out": None}
    with pytest.raises(FileNotFoundError, match=rf"no babbling dataset at "
                                                rf"{babble_path(spec)} for robot 'smallhead'; "
                                                rf"make one with `morpheus babble --robot "):
        train_cli.run_selfmodel(argparse.Namespace(data=None, set=[], **common))
    ds, _ = twin_dataset(spec, 300)
    ds.save(babble_path(spec))  # where `morpheus babble --robot` puts it
    assert babble_path(spec).name == "smallhead-16-5000.npz"
    train_cli.run_selfmodel(argparse.Namespace(data=None, set=["hidden=32", "epochs=3"], **common))
    train_cli.run_inverse(argparse.Namespace(selfmodel=None, set=["hidden=32", "steps=20",
                                                                 "imagined_poses=200"],
                                             **common))
    for name in ("selfmodel", "inverse"):
        assert (tmp_path / "models" / "smallhead" / f"{name}.pt").is_file()
    # ... and the service, with no paths configured, loads exactly those.
    core = InverseCore.from_config(spec, InverseConfig())
    assert tuple(core.motor_ids) == spec.expression_ids
