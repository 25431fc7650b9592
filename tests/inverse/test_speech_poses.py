"""Speech poses for babbling (morpheus/gamut/speech_poses.py): the plan starts at rest and stays in
range, and the joined training set keeps the default dataset's held-out split out and measures
every pose from its own session's rest."""
import numpy as np

from morpheus.gamut.speech_poses import augmented, speech_plan
from shared.babble_dataset import BabbleDataset
from shared.robot_spec import load_spec
from tests.inverse.twin_data import twin_dataset

SPEC = load_spec()


def test_a_speech_plan_starts_with_rest_repeats_and_keeps_every_command_in_range():
    rng = np.random.default_rng(0)
    rest = SPEC.start_norm(SPEC.expression_ids)
    recorded = np.clip(rest + rng.normal(0, 0.1, (300, len(rest))), 0, 1)
    plan = speech_plan(SPEC, recorded, poses=100, jitter=40, neutral=5)
    assert len(plan) == 145 and list(plan.kinds[:5]) == ["neutral"] * 5
    assert np.allclose(plan.commands[:5], rest)
    assert sorted(set(plan.kinds[5:])) == ["speech", "speech-jitter"]
    assert (plan.kinds == "speech-jitter").sum() == 40
    assert plan.commands.min() >= 0 and plan.commands.max() <= 1
    # the recorded poses are used as they were, not resampled
    speech = plan.commands[plan.kinds == "speech"]
    assert all(np.isclose(recorded, p).all(axis=1).any() for p in speech)


def test_joined_poses_are_moved_onto_the_base_rest_and_the_held_out_split_stays_out():
    base, _ = twin_dataset(SPEC, 200, seed=0)
    extra, _ = twin_dataset(SPEC, 60, seed=1)
    shift = np.array([3.0, -2.0], np.float32)  # the second session's face sits elsewhere
    extra = BabbleDataset(extra.motor_ids, extra.commands, extra.landmarks_px + shift,
                          extra.landmarks_z, extra.face_present, extra.kinds, extra.mm_per_px,
                          extra.image_size, extra.robot_id, extra.spec_hash, extra.seed)
    joined, held = augmented(base, [extra])
    train, held_base = base.split(0.1, 0)
    assert np.array_equal(held.commands, held_base.commands)
    n_extra = int((extra.kinds != "neutral").sum())
    assert len(joined) == len(train) + n_extra and joined.meta["extra_poses"] == n_extra
    # each extra sample's displacement from its own rest is kept exactly
    moved = joined.landmarks_px[len(train):] - base.neutral_px()
    own = (extra.landmarks_px - extra.neutral_px())[extra.kinds != "neutral"]
    assert np.allclose(moved, own, atol=1e-3)
