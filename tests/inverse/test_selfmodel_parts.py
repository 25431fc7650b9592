"""The self-model's parts without training it: the polynomial path's least-squares start, the
measured choice of each group's inputs, the first checkpoint format, and the device resolver."""
import numpy as np
import pytest
import torch

from services.inverse.selfmodel import (
    CHECKPOINT_KIND,
    PolyMLP,
    SelfModel,
    choose_inputs,
    fit_kernel,
    save_checkpoint,
)
from shared.device import resolve_device


def test_polynomial_path_starts_at_the_least_squares_fit_of_a_cubic_map():
    rng = np.random.default_rng(0)
    x = torch.as_tensor(rng.uniform(-1, 1, (400, 4)), dtype=torch.float32)
    # A cubic in the commands with cross terms: exactly what the features span.
    y = torch.stack([x[:, 0] ** 3 - 2 * x[:, 1] * x[:, 2], 0.5 + x[:, 3] ** 2 + x[:, 0]], 1)
    net = PolyMLP(4, 2, hidden=16, layers=1)
    net.fit_poly(x, y, ridge=1e-6)
    with torch.no_grad():
        err = float((net(x) - y).abs().max())
    assert err < 1e-3  # the MLP's zeroed last layer adds nothing before training
    # ... while a map outside the span (a sine) is left to the MLP to learn.
    net.fit_poly(x, torch.sin(3 * x[:, :2]), ridge=1e-6)
    with torch.no_grad():
        assert float((net(x) - torch.sin(3 * x[:, :2])).abs().max()) > 0.01


def test_with_few_rows_a_group_still_gets_the_motors_that_move_it_when_the_ridge_is_chosen():
    # 12 motors, two groups of 6; the upper landmarks also move with two lower motors. 140 rows
    # (~112 to fit): 2 * 12 + 78 = 102 cubic features on all motors, ~1.1 rows each, where the
    # small fixed ridge over-fits and calls the other motors useless.
    rng = np.random.default_rng(4)
    n = 140
    u = rng.uniform(0, 1, (n, 12))
    groups = {"upper": {"cols": tuple(range(6)), "landmarks": (0, 1)},
              "lower": {"cols": tuple(range(6, 12)), "landmarks": (2, 3)}}
    disp = np.zeros((n, 4, 2))
    disp[:, 0, 0] = u[:, 0] + 0.5 * u[:, 7]
    disp[:, 1, 1] = u[:, 1] - 0.5 * u[:, 9] ** 2
    disp[:, 2, 0] = u[:, 6]
    disp[:, 3, 1] = u[:, 8] - u[:, 10]
    disp += rng.normal(0, 0.1, disp.shape)
    fixed, seen_fixed = choose_inputs(groups, u, disp, ridge=0.1)
    chosen, seen = choose_inputs(groups, u, disp)
    assert seen_fixed["upper"]["sees"] == "own"  # the failure the choice of ridge removes
    assert chosen["upper"]["cols"] == tuple(range(12)) and seen["upper"]["ridge"] > 0.1
    assert seen["upper"]["fit_all_mm"] < 0.85 * seen["upper"]["fit_own_mm"]
    assert chosen["lower"]["cols"] == tuple(range(6, 12))  # nothing of the upper motors there


def test_a_group_sees_every_motor_only_where_the_other_groups_motors_move_its_landmarks():
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 1, (600, 6))
    groups = {"upper": {"cols": (0, 1, 2), "landmarks": (0, 1)},
              "lower": {"cols": (3, 4, 5), "landmarks": (2, 3)}}
    disp = np.zeros((600, 4, 2))
    disp[:, 0, 0] = u[:, 0] + 0.8 * u[:, 4] ** 2  # upper landmarks also move with motor 4
    disp[:, 1, 1] = u[:, 1] * u[:, 2]
    disp[:, 2, 0] = u[:, 3] - u[:, 5]  # the lower ones only with their own motors
    disp[:, 3, 1] = u[:, 4] ** 3
    disp += rng.normal(0, 0.01, disp.shape)
    chosen, seen = choose_inputs(groups, u, disp)
    assert chosen["upper"]["cols"] == (0, 1, 2, 3, 4, 5) and seen["upper"]["sees"] == "all"
    assert chosen["lower"]["cols"] == (3, 4, 5) and seen["lower"]["sees"] == "own"
    assert seen["upper"]["fit_all_mm"] < 0.2 * seen["upper"]["fit_own_mm"]
    assert chosen["upper"]["landmarks"] == (0, 1)  # outputs stay partitioned


def _bumpy(x: torch.Tensor) -> torch.Tensor:
    """Two landmarks' (x, y) under a smooth map no cubic spans: a bump where two inputs act
    together, and a sine."""
    bump = torch.exp(-((x[:, 0] - 0.3) ** 2 + (x[:, 1] + 0.2) ** 2) / 0.3)
    return torch.stack([bump, torch.sin(2.5 * x[:, 2]) * x[:, 3], bump * x[:, 4], x[:, 0]], 1)


def test_the_kernel_path_learns_what_the_cubic_cannot_and_only_on_top_of_it():
    rng = np.random.default_rng(2)
    x = torch.as_tensor(rng.uniform(-1, 1, (1200, 5)), dtype=torch.float32)
    y = _bumpy(x) + torch.as_tensor(rng.normal(0, 0.01, (1200, 4)), dtype=torch.float32)
    xt = torch.as_tensor(rng.uniform(-1, 1, (400, 5)), dtype=torch.float32)
    net = PolyMLP(5, 4, hidden=16, layers=1, kernel=400)
    net.fit_poly(x, y, ridge=0.1)
    with torch.no_grad():
        cubic = float((net(xt) - _bumpy(xt)).abs().mean())
    choice = fit_kernel(net, x, y, seed=0)
    with torch.no_grad():
        both = float((net(xt) - _bumpy(xt)).abs().mean())
        # the kernel adds to the polynomial, it does not replace it
        assert torch.allclose(net(xt), net.poly(net.features(xt)) + net.kernel(xt))
    assert both < 0.45 * cubic, (cubic, both)  # unseen points (~0.3 x here), not the fitted
    assert choice["kernel_fifth_mm"] < choice["poly_fifth_mm"]
    assert net.kernel.centres.shape == (400, 5)


def test_a_self_model_with_a_kernel_path_round_trips_its_checkpoint(tmp_path):
    groups = {"upper": {"cols": (0, 1, 2), "landmarks": tuple(range(200))},
              "lower": {"cols": (0, 1, 2), "landmarks": tuple(range(200, 468))}}
    model = SelfModel((1, 2, 3), groups, 16, 1, np.ones((468, 2)), 0.5, poly=3, kernel=50)
    for net in model.nets.values():  # any fitted state: the round trip is what is tested
        x = torch.rand(80, 3) * 2 - 1
        net.fit_poly(x, torch.randn(80, net.poly.out_features))
        fit_kernel(net, x, torch.randn(80, net.poly.out_features))
    p = model.save(tmp_path / "k.pt", {})
    loaded, _ = SelfModel.load(p)
    u = torch.rand(7, 3)
    with torch.no_grad():
        assert loaded.kernel == 50 and torch.equal(loaded.landmarks_mm(u), model.landmarks_mm(u))
    with pytest.raises(ValueError, match="kernel_centres"):
        from services.inverse.config import SelfModelTrainConfig
        SelfModelTrainConfig(kernel_centres=-1)


def test_a_checkpoint_of_the_first_format_plain_mlps_still_loads(tmp_path):
    groups = {"all": {"cols": (0, 1, 2), "landmarks": tuple(range(468))}}
    old = SelfModel((1, 2, 3), groups, 16, 1, np.ones((468, 2)), 0.5)  # poly 0: the MLP alone
    args = {"motor_ids": [1, 2, 3], "groups": groups, "hidden": 16, "layers": 1, "mm_per_px": 0.5}
    p = save_checkpoint(tmp_path / "old.pt", CHECKPOINT_KIND, args, old.state_dict(), {})
    loaded, _ = SelfModel.load(p)
    u = torch.rand(5, 3)
    with torch.no_grad():
        assert loaded.poly == 0 and torch.allclose(loaded.landmarks_mm(u), old.landmarks_mm(u))


def test_device_auto_is_cuda_exactly_when_torch_sees_one_and_cuda_without_one_is_refused():
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == want and resolve_device(None).type == want
    assert resolve_device("CPU") == torch.device("cpu")
    with pytest.raises(ValueError, match="not one of"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="use --device cpu or auto"):
            resolve_device("cuda:1")
