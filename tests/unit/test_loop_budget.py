"""The loop's self-model view: the commands sent are read back frame by frame as the inverse sent
them, a pose the head can make is reached by the ceiling's descent, and the ceiling is never below
what the sent commands are believed to show."""
from types import SimpleNamespace

import numpy as np
import pytest

from morpheus.perform.loop_budget import budget, ceiling_commands, motor_matrix, predicted_disp
from morpheus.perform.loop_eval import closed_figures
from shared.checkpoints import model_path
from shared.robot_spec import load_spec


def _frame(k, ids, values):
    return SimpleNamespace(frame_index=k, motor_ids=np.asarray(ids, np.uint16),
                           targets=np.asarray(values, np.float32))


def test_motor_matrix_repeats_missing_frames_and_keeps_unsent_motors_at_start():
    start = np.array([0.5, 0.5, 0.5], np.float32)
    frames = [_frame(0, [11, 12], [0.1, 0.2]), _frame(2, [12, 99], [0.9, 0.3])]  # 99: not ours
    m = motor_matrix(frames, (11, 12, 13), start, 4)
    np.testing.assert_allclose(m, [[0.1, 0.2, 0.5], [0.1, 0.2, 0.5], [0.1, 0.9, 0.5],
                                   [0.1, 0.9, 0.5]])


@pytest.fixture(scope="module")
def shipped():
    from services.inverse.selfmodel import SelfModel

    spec = load_spec()
    path = model_path(spec.robot_id, "selfmodel")
    if not path.exists():
        pytest.skip(f"{path} not shipped in this checkout")
    model, _ = SelfModel.load(path, spec)
    return model.eval(), spec.start_norm(model.motor_ids).astype(np.float32)


def test_a_pose_the_head_can_make_is_closed_by_the_ceiling_and_believed_of_its_own_commands(
        shipped):
    model, rest = shipped
    rng = np.random.default_rng(0)
    true = np.clip(rest + rng.uniform(-0.35, 0.35, (12, len(rest))), 0, 1).astype(np.float32)
    target = predicted_disp(model, true, rest)
    def closed(tally):
        return closed_figures(*tally.means())["closed_fraction"]

    view = budget(model, [(target, np.repeat(rest[None], len(true), 0))], rest)
    assert closed(view["believed"]) == pytest.approx(0.0, abs=1e-6)  # rest: nothing
    assert closed(view["ceiling"]) > 0.8
    own = budget(model, [(target, true)], rest)
    assert closed(own["believed"]) == pytest.approx(1.0, abs=1e-6)


def test_the_ceiling_never_falls_below_the_commands_it_starts_from(shipped):
    model, rest = shipped
    rng = np.random.default_rng(1)
    # an ask the head cannot fully make: every landmark moved at random, which no face does
    target = np.repeat(rng.normal(0, 0.8, (1, 468, 2)).astype(np.float32), 6, 0)
    sent = np.clip(rest + rng.uniform(-0.2, 0.2, (6, len(rest))), 0, 1).astype(np.float32)
    u = ceiling_commands(model, target, sent, rest)
    assert u.min() >= 0 and u.max() <= 1

    def err(c):
        return np.linalg.norm(predicted_disp(model, c, rest) - target, axis=-1).mean(-1)

    assert (err(u) <= err(sent) + 1e-4).all()
    assert err(u).mean() < err(sent).mean()
