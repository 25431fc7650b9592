"""Self-model, descent solver and amortized network on small twin datasets: the solver recovers
reachable targets on the twin itself, and never emits commands outside [0, 1]."""
import numpy as np
import pytest
import torch

from services.inverse.config import (
    InverseConfig,
    InverseTrainConfig,
    SelfModelTrainConfig,
    SolverConfig,
)
from services.inverse.core import InverseCore
from services.inverse.retarget import Retargeter
from services.inverse.selfmodel import SelfModel, evaluate, train_selfmodel
from services.inverse.solvers import (
    DescentSolver,
    InverseNet,
    fit_coeffs_batch,
    reachable_pairs,
    sample_coeffs,
    train_inverse,
)
from shared.face_regions import region_errors_mm
from shared.robot_spec import ROBOTS_DIR, load_spec
from shared.virtual_face import default_rig
from tests.inverse.twin_data import observe_mm, twin_dataset

# a small kernel path: the default 1,500 centres would slow the inverse trained through it
SMALL = SelfModelTrainConfig(hidden=128, layers=3, epochs=80, batch=128, lr=3e-3, kernel_centres=200)


def trained(spec_path, n):
    spec = load_spec(spec_path)
    ds, face = twin_dataset(spec, n)
    model, report = train_selfmodel(ds, spec, SMALL, progress=False)
    return spec, ds, face, model, report


@pytest.fixture(scope="module")
def head33():
    return trained(None, 1500)


def reachable_targets(spec, face, model, n, seed):
    """Commands the twin never babbled, and the landmarks it makes for them (mm, noise-free)."""
    rng = np.random.default_rng(seed)
    u_true = rng.uniform(0, 1, (n, len(spec.expression_ids)))
    truth = np.stack([observe_mm(face, spec, u) for u in u_true])  # (n, 468, 2)
    disp = torch.as_tensor(truth - model.neutral_mm.numpy(), dtype=torch.float32)
    return u_true, truth, disp


def test_selfmodel_learns_the_twin_face_to_sub_millimetre_held_out_error(head33):
    spec, ds, face, model, report = head33
    assert report["heldout_mm"]["all"] < 0.6, report["heldout_mm"]
    assert report["n_heldout"] == 150 and set(report["groups"]) == {"upper", "lower"}
    # Separate groups where the data says so: on this face the lower landmarks move with their
    # own motors only (the upper group's "other" landmarks do move with the jaw, so it sees all).
    assert report["groups"]["lower"]["sees"] == "own", report["groups"]
    u = torch.as_tensor(spec.start_norm(spec.expression_ids), dtype=torch.float32).view(1, -1)

    def moved(motor_id):
        u2 = u.clone()
        j = spec.expression_ids.index(motor_id)  # the far end of its travel from rest
        u2[0, j] = 1.0 - torch.round(u[0, j])
        with torch.no_grad():
            return (model(u2) - model(u))[0].norm(dim=1)

    lm_lower = list(model.groups["lower"]["landmarks"])
    brow = spec.group_ids("upper")[0]
    assert float(moved(brow)[lm_lower].max()) == 0.0 and float(moved(23).max()) > 2.0


def test_descent_recovers_reachable_targets_on_the_twin_and_stays_in_unit_range(head33):
    spec, ds, face, model, _ = head33
    u_true, truth, disp = reachable_targets(spec, face, model, 12, seed=7)
    solver = DescentSolver(model, SolverConfig(steps=150, lr=0.03, smooth=0.0))
    u0 = torch.as_tensor(spec.start_norm(spec.expression_ids), dtype=torch.float32)
    u_hat = solver.solve(disp, u0.expand(len(disp), -1)).numpy()
    assert u_hat.min() >= 0.0 and u_hat.max() <= 1.0
    achieved = np.stack([observe_mm(face, spec, u) for u in u_hat])
    err = region_errors_mm(achieved, truth)
    neutral_err = region_errors_mm(np.broadcast_to(observe_mm(face, spec, u0.numpy()),
                                                   truth.shape), truth)
    assert err["all"] < 0.5, err  # tolerance: 0.5 mm mean L2 on the twin itself
    assert err["all"] < 0.25 * neutral_err["all"]
    # Unreachable targets (three times the travel) still give commands inside [0, 1].
    u_far = solver.solve(3 * disp, u0.expand(len(disp), -1)).numpy()
    assert u_far.min() >= 0.0 and u_far.max() <= 1.0


def test_amortized_network_and_refinement_approach_the_descent_on_blendshape_targets(head33):
    spec, ds, face, model, _ = head33
    torch.manual_seed(0)
    rig = default_rig()
    retarget = Retargeter(rig, model.neutral_mm.numpy())
    u_n = spec.start_norm(spec.expression_ids)
    net, rep = train_inverse(model, retarget, spec, u_n,
                             InverseTrainConfig(hidden=128, steps=600, batch=128, lr=3e-3,
                                                 imagined_poses=0),
                             progress=False)
    c = sample_coeffs(40, 0.25, torch.Generator().manual_seed(11))
    target = retarget.displacement_t(c)
    with torch.no_grad():
        u_b = net(c)
    assert float(u_b.min()) >= 0.0 and float(u_b.max()) <= 1.0
    solver = DescentSolver(model, SolverConfig(steps=60, lr=0.05, smooth=0.0))
    u_a = solver.solve(target, torch.as_tensor(u_n, dtype=torch.float32).expand(40, -1))
    u_r = solver.solve(target, u_b, steps=10)

    def model_err(u):
        with torch.no_grad():
            return float((model(u) - target).norm(dim=-1).mean())

    e_neutral = float(target.norm(dim=-1).mean())
    e_a, e_b, e_r = model_err(u_a), model_err(u_b), model_err(u_r)
    # Virtual shapes are only partly reachable by this head: the descent sets the bar.
    assert e_a < 0.8 * e_neutral, (e_a, e_neutral)
    assert e_b < 1.15 * e_a and e_r <= e_b + 1e-4, (e_a, e_b, e_r)


def test_batched_coefficient_fit_reaches_the_same_least_squares_optimum_as_scipy():
    rig = default_rig()
    retarget = Retargeter(rig, 1.1 * rig.neutral[:, :2] + 5.0)
    rng = np.random.default_rng(4)
    c_true = rng.uniform(0, 1, (6, 33)) * (rng.random((6, 33)) < 0.3)
    disp = retarget.displacement(c_true) + rng.normal(0, 0.3, (6, 468, 2))
    a = retarget.basis.reshape(33, -1).T
    batch = fit_coeffs_batch(retarget, disp)
    assert batch.min() >= 0 and batch.max() <= 1
    for c, d in zip(batch, disp):
        best = ((a @ retarget.fit_coeffs(d) - d.ravel()) ** 2).sum()
        assert ((a @ c - d.ravel()) ** 2).sum() <= best * (1 + 1e-5)


def test_amortized_network_trained_on_reachable_poses_gets_closer_to_them(head33):
    """The service puts a landmark target to the network as its best-fitting blendshapes; trained
    on the babbling poses put that way as well, the network lands nearer the poses the head can
    make than one trained on sampled blendshapes alone, with the same steps."""
    spec, ds, face, model, report = head33
    retarget = Retargeter(default_rig(), model.neutral_mm.numpy())
    u_n = spec.start_norm(spec.expression_ids)
    train = ds.valid().split(0.1, 0)[0]  # the self-model's own training split
    pairs = reachable_pairs(model, retarget, train.commands,
                            train.landmarks_mm - model.neutral_mm.numpy())
    cfg = InverseTrainConfig(hidden=128, steps=800, batch=128, lr=3e-3, imagined_poses=0)
    u_true, truth, disp = reachable_targets(spec, face, model, 16, seed=9)
    c = torch.as_tensor(fit_coeffs_batch(retarget, disp.numpy()), dtype=torch.float32)

    def achieved(u):
        return region_errors_mm(np.stack([observe_mm(face, spec, x) for x in u]), truth)["all"]

    errs = {}
    for name, reach in (("blendshapes", None), ("reachable", pairs)):
        torch.manual_seed(0)
        net, rep = train_inverse(model, retarget, spec, u_n, cfg, progress=False, device="cpu",
                                 reachable=reach)
        with torch.no_grad():
            errs[name] = achieved(net(c).numpy())
    assert rep["n_reachable"] == len(train) and rep["device"] == "cpu"
    e_rest = achieved(np.broadcast_to(u_n, u_true.shape))
    assert errs["reachable"] < 0.8 * errs["blendshapes"], errs
    assert errs["reachable"] < 0.5 * e_rest, (errs, e_rest)


def test_core_emits_unit_range_commands_in_spec_order_for_every_solver(head33, tmp_path):
    spec, ds, face, model, _ = head33
    net = InverseNet(spec.expression_ids, 32, 1, spec.start_norm(spec.expression_ids))
    rng = np.random.default_rng(3)
    frames = rng.uniform(0, 1, (5, 33))
    for solver in ("amortized", "refined", "optimize"):
        core = InverseCore(spec, model, net, InverseConfig(solver=solver, steps=10,
                                                           refine_steps=2))
        out = core.solve_sequence(frames)
        assert out.shape == (5, len(spec.expression_ids)) and out.dtype == np.float32
        assert out.min() >= 0 and out.max() <= 1
    assert core.motor_ids.tolist() == list(spec.expression_ids)


def test_checkpoints_round_trip_and_refuse_another_head(head33, tmp_path):
    spec, ds, face, model, report = head33
    p = model.save(tmp_path / "sm.pt", {"spec_hash": spec.spec_hash})
    loaded, meta = SelfModel.load(p, spec)
    u = torch.rand(4, len(spec.expression_ids))
    with torch.no_grad():
        assert torch.allclose(loaded(u), model(u))
    assert evaluate(loaded, ds)["all"] == pytest.approx(evaluate(model, ds)["all"])
    with pytest.raises(ValueError, match="train for this head"):
        SelfModel.load(p, load_spec(ROBOTS_DIR / "morpheus-16.toml"))


def test_smaller_head_goes_through_babble_train_and_solve_by_configuration_alone():
    spec, ds, face, model, report = trained(ROBOTS_DIR / "morpheus-16.toml", 800)
    assert len(spec.expression_ids) == 11 and model.num_motors == 11
    assert report["heldout_mm"]["all"] < 0.6, report["heldout_mm"]
    u_true, truth, disp = reachable_targets(spec, face, model, 8, seed=5)
    u0 = torch.as_tensor(spec.start_norm(spec.expression_ids), dtype=torch.float32)
    u_hat = DescentSolver(model, SolverConfig(steps=150, lr=0.03, smooth=0.0)).solve(
        disp, u0.expand(len(disp), -1)).numpy()
    assert u_hat.min() >= 0 and u_hat.max() <= 1
    achieved = np.stack([observe_mm(face, spec, u) for u in u_hat])
    assert region_errors_mm(achieved, truth)["all"] < 0.5


def test_a_handler_thread_solves_with_the_configured_torch_threads(head33):
    """torch's thread count is per calling thread: the service's handler thread must set it, or
    each tiny op spins a pool (measured: 24 ms instead of 0.04 ms per amortized frame)."""
    import threading

    spec, ds, face, model, _ = head33
    net = InverseNet(spec.expression_ids, 32, 1, spec.start_norm(spec.expression_ids))
    # 2, not the suite's OMP_NUM_THREADS=1, so that a thread left at its default would show.
    core = InverseCore(spec, model, net, InverseConfig(threads=2))
    seen = {}

    def handler():
        core.solve(np.zeros(33, np.float32))
        seen["threads"] = torch.get_num_threads()

    th = threading.Thread(target=handler)
    th.start()
    th.join(30)
    torch.set_num_threads(1)
    assert seen["threads"] == 2
