import numpy as np
import pytest

from shared.babble_dataset import BabbleDataset, DatasetError
from shared.face_regions import REGIONS, REPORT_REGIONS, region_errors_mm, region_of


def _ds(n=20, m=5):
    rng = np.random.default_rng(1)
    kinds = np.array(["neutral"] * 4 + ["random"] * (n - 4))
    present = np.ones(n, bool)
    present[-1] = False
    return BabbleDataset(np.arange(1, m + 1), rng.random((n, m), dtype=np.float32),
                         rng.random((n, 468, 2), dtype=np.float32) * 480,
                         rng.random((n, 468), dtype=np.float32), present, kinds, 0.25, (480, 480),
                         "morpheus", "abc", 7, {"source": "test"})


def test_dataset_round_trips_through_npz_and_checks_the_head(tmp_path):
    ds = _ds()
    path = ds.save(tmp_path / "d.npz")
    back = BabbleDataset.load(path, expect_spec_hash="abc")
    assert np.array_equal(back.commands, ds.commands) and back.meta == {"source": "test"}
    assert back.mm_per_px == 0.25 and back.image_size == (480, 480)
    np.testing.assert_allclose(back.landmarks_mm, ds.landmarks_px * 0.25)
    with pytest.raises(DatasetError, match="babble again"):
        BabbleDataset.load(path, expect_spec_hash="other")


def test_split_is_disjoint_and_valid_drops_missed_detections():
    ds = _ds()
    train, held = ds.split(0.25, seed=3)
    assert len(train) + len(held) == len(ds) and len(held) == 5
    assert len(ds.valid()) == len(ds) - 1
    np.testing.assert_allclose(ds.neutral_px(), ds.landmarks_px[:4].mean(0))


def test_out_of_range_commands_are_refused():
    ds = _ds()
    with pytest.raises(DatasetError, match="normalized"):
        BabbleDataset(ds.motor_ids, ds.commands + 1, ds.landmarks_px, ds.landmarks_z,
                      ds.face_present, ds.kinds, 0.25, (480, 480), "m", "h", 0)


def test_regions_partition_the_mesh_and_errors_are_per_region():
    every = sorted(i for ids in REGIONS.values() for i in ids)
    assert every == list(range(468))
    assert region_of(13) == "mouth" and region_of(1) == "nose"
    pred = np.zeros((468, 2))
    target = np.zeros((468, 2))
    target[list(REPORT_REGIONS["jaw"]), 0] = 2.0
    err = region_errors_mm(pred, target)
    assert err["jaw"] == pytest.approx(2.0) and err["mouth"] == 0.0
