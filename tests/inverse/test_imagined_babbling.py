"""Imagined babbling: babbling-plan poses the head never played, their landmarks as the frozen
self-model predicts them, added to the reachable rows of the amortized network's batches. The
network fits its own training rows no better than held-out ones, so what it lacks is examples;
with the shipped self-model and the same steps, the imagined rows bring it nearer poses the head
made and the network never saw."""
import numpy as np
import pytest
import torch

from services.inverse.config import InverseTrainConfig
from services.inverse.retarget import Retargeter
from services.inverse.selfmodel import SelfModel
from services.inverse.solvers import (
    fit_coeffs_batch,
    freeze,
    imagined_pairs,
    reachable_pairs,
    train_inverse,
)
from shared.babble_dataset import BabbleDataset
from shared.babble_plan import make_plan
from shared.checkpoints import dataset_for, model_path
from shared.robot_spec import load_spec
from shared.virtual_face import default_rig

SPEC = load_spec()


@pytest.fixture(scope="module")
def shipped():
    selfmodel, meta = SelfModel.load(model_path(SPEC.robot_id, "selfmodel"), SPEC)
    data = BabbleDataset.load(dataset_for(SPEC, None), expect_spec_hash=SPEC.spec_hash).valid()
    return freeze(selfmodel), Retargeter(default_rig(), selfmodel.neutral_mm.numpy()), data


def test_imagined_poses_are_the_plans_commands_seen_through_the_self_model(shipped):
    selfmodel, retarget, _ = shipped
    coeffs, target = imagined_pairs(selfmodel, retarget, SPEC, 200, seed=5)
    assert coeffs.shape == (200, 33) and float(coeffs.min()) >= 0 and float(coeffs.max()) <= 1
    with torch.no_grad():
        commands = torch.as_tensor(make_plan(SPEC, 200, seed=5).commands, dtype=torch.float32)
        assert torch.equal(target, selfmodel(commands))


@pytest.mark.timeout(600)
def test_imagined_babbling_brings_the_network_nearer_held_out_poses_of_the_head(shipped):
    """Held-out babbling poses (the self-model's own held-out split), put to the network as their
    best-fitting blendshapes, scored through the self-model: measured 0.418 -> 0.388 mm at 1,000
    steps (the imagined rows a fifth of each batch, the real ones half, as shipped)."""
    selfmodel, retarget, data = shipped
    train, held = data.split(0.05, 0)
    u_n = SPEC.start_norm(SPEC.expression_ids)
    reach = reachable_pairs(selfmodel, retarget, train.commands,
                            train.landmarks_mm - selfmodel.neutral_mm.numpy())
    pick = np.random.default_rng(0).choice(len(held), 40, replace=False)
    target = torch.as_tensor(held.landmarks_mm[pick] - selfmodel.neutral_mm.numpy(),
                             dtype=torch.float32)
    c = torch.as_tensor(fit_coeffs_batch(retarget, target.numpy()), dtype=torch.float32)
    errs = {}
    for imagined in (0, 20_000):
        net, rep = train_inverse(selfmodel, retarget, SPEC, u_n,
                                 InverseTrainConfig(steps=1000, imagined_poses=imagined),
                                 progress=False, device="cpu", reachable=reach)
        assert rep["n_reachable"] == len(train) and rep["n_imagined"] == imagined
        with torch.no_grad():
            errs[imagined] = float((selfmodel(net(c)) - target).norm(dim=-1).mean())
    assert errs[20_000] < 0.95 * errs[0], errs
