"""`morpheus eval loop`'s scoring: the lag it finds is the lag that is there, and a region's
closed fraction reads as 'share of the asked motion the face achieved'."""
import numpy as np

from morpheus.perform.loop_eval import best_lag, closed_figures, motion_trace, worse_than_rest
from shared.face_regions import REPORT_REGIONS


def _smooth_noise(rng, n):
    return np.convolve(rng.standard_normal(n + 20), np.ones(10) / 10, mode="valid")[:n]


def test_the_lag_found_is_the_delay_between_asked_and_seen_motion():
    rng = np.random.default_rng(3)
    lags = np.round(np.arange(-0.2, 0.61, 0.01), 3)
    true_lag = 0.13
    asked, seen = [], []
    for _ in range(4):  # four utterances of different lengths and loudness
        n = int(rng.integers(60, 120))
        t = np.arange(n) / 30.0
        base = _smooth_noise(rng, n + 60)
        grid = np.arange(n + 60) / 30.0

        def f(tt, grid=grid, base=base):
            return np.interp(tt, grid, base)

        asked.append(f(t) * rng.uniform(0.5, 3))
        # What the camera sees `lag` after frame k was due: the asked motion true_lag later.
        seen.append([f(t + lag - true_lag) + 0.05 * rng.standard_normal(n) for lag in lags])
    lag, corr = best_lag(asked, seen, lags)
    assert abs(lag - true_lag) <= 0.02, f"found {lag * 1000:.0f} ms for {true_lag * 1000:.0f} ms"
    assert corr > 0.8


def test_closed_is_one_on_target_zero_at_rest_and_weighted_by_asked_motion():
    asked = {r: 1.0 for r in REPORT_REGIONS}
    asked["jaw"] = 3.0
    on_target = closed_figures(asked, {r: 0.0 for r in REPORT_REGIONS})
    assert on_target["closed_fraction"] == 1.0 and on_target["closed_jaw"] == 1.0
    at_rest = closed_figures(asked, dict(asked))  # the error of holding rest is the ask itself
    assert at_rest["closed_fraction"] == 0.0
    # Only the jaw on target: its three times larger ask weighs three times as much.
    jaw_only = closed_figures(asked, {**asked, "jaw": 0.0})
    assert jaw_only["closed_fraction"] == round(3.0 / (len(REPORT_REGIONS) - 1 + 3.0), 3)
    assert jaw_only["closed_brows"] == 0.0


def test_a_region_farther_from_its_target_than_rest_is_counted_worse_than_rest():
    asked = {r: 1.0 for r in REPORT_REGIONS}
    err = {**{r: 0.5 for r in REPORT_REGIONS}, "nose": 1.4}
    assert worse_than_rest(asked, err) == ["nose"]
    assert closed_figures(asked, err)["closed_nose"] < 0


def test_motion_trace_is_the_mean_distance_from_rest_per_frame():
    rest = np.zeros((468, 2))
    frames = np.zeros((3, 468, 2))
    frames[1, :, 0] = 2.0
    frames[2, :234, 1] = 1.0
    np.testing.assert_allclose(motion_trace(frames, rest), [0.0, 2.0, 0.5])


def test_inverse_settings_for_a_head_it_does_not_start_are_refused_before_performing():
    import argparse

    import pytest

    from morpheus.perform.loop_eval import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--connect", "tcp/10.0.0.2:7447", "--inverse-set", "solver=refined"])
    assert args.inverse_set == ["solver=refined"]
    with pytest.raises(ValueError, match="running head's inverse service"):
        run(args)


def test_the_model_view_uses_the_self_model_the_inverse_was_told_to_run_with(tmp_path, capsys):
    from morpheus.perform.loop_eval import _selfmodel
    from shared.robot_spec import load_spec

    spec = load_spec()
    assert _selfmodel(spec) is not None  # the head's own
    missing = tmp_path / "other-selfmodel.pt"
    assert _selfmodel(spec, [f"selfmodel={missing}"]) is None  # that one, not the head's own
    assert str(missing) in capsys.readouterr().err
