"""The shipped checkpoints of the default head (models/morpheus/): one pair of the current recipe,
whose amortized network asks for the rest pose when nothing is asked."""
import numpy as np
import torch

from services.inverse.config import InverseConfig, InverseTrainConfig
from services.inverse.core import InverseCore
from services.inverse.selfmodel import POLY_DEGREE, SelfModel
from services.inverse.solvers import InverseNet
from shared.blendshapes import NUM_BLENDSHAPES
from shared.checkpoints import model_path
from shared.face_regions import REPORT_REGIONS
from shared.robot_spec import load_spec

SPEC = load_spec()


def test_the_shipped_pair_is_one_pair_of_the_shipped_recipe():
    selfmodel, sm_meta = SelfModel.load(model_path(SPEC.robot_id, "selfmodel"), SPEC)
    _, inv_meta = InverseNet.load(model_path(SPEC.robot_id, "inverse"), SPEC)
    # The cubic path under each group network (`morpheus train inverse-defaults`: 0.486 mm on the
    # default dataset's held-out split; with the speech poses added, morpheus/gamut/
    # speech_poses.py, 0.496 mm on the same split). The first shipped pair: plain MLPs, 0.689 mm.
    assert selfmodel.poly == POLY_DEGREE
    assert sm_meta["heldout_mm"] < 0.55
    # The network was trained through exactly this self-model.
    assert inv_meta["selfmodel_heldout_mm"] == sm_meta["heldout_mm"]
    assert inv_meta["report"]["n_reachable"] > 0  # half of each batch: poses the head made
    # ... and poses it was imagined making (the babbling plan through this self-model)
    assert inv_meta["report"]["n_imagined"] == InverseTrainConfig().imagined_poses > 0


def test_the_shipped_network_asks_for_the_rest_pose_when_nothing_is_asked():
    """All-zero coefficients (silence) -> within 0.05 of each motor's start (measured 0.032 at
    most, 13 raw on the passive chin; the inverse-defaults pair 0.021), which the self-model says
    moves no region by more than 0.05 mm (measured 0.009 at most, brows), below the detector's
    0.076 mm floor."""
    core = InverseCore.from_config(SPEC, InverseConfig())
    u = core.solve(np.zeros(NUM_BLENDSHAPES, np.float32), "amortized")
    rest = SPEC.start_norm(SPEC.expression_ids)
    assert np.abs(u - rest).max() < 0.05, dict(zip(SPEC.expression_ids, np.round(u - rest, 3)))
    with torch.no_grad():
        moved = (core.selfmodel(torch.as_tensor(u).view(1, -1)) - core.rest_disp)[0].norm(dim=-1)
    per_region = {r: float(moved[list(ix)].mean()) for r, ix in REPORT_REGIONS.items()}
    assert max(per_region.values()) < 0.05, per_region
