"""The lip-closure loss term (model.LossWeights.closure): it sees closures only, both ways."""
import torch

from services.audio2bs.model import _masked_closure
from shared.blendshapes import INDEX, lip_closure


def _clip(closed_frames, frames=10, jaw=0.0):
    x = torch.zeros(1, frames, 33)
    x[0, :, INDEX["jawOpen"]] = jaw
    for f in closed_frames:
        x[0, f, INDEX["mouthClose"]] = 0.35
        x[0, f, INDEX["mouthPressLeft"]] = x[0, f, INDEX["mouthPressRight"]] = 0.45
    return x


MASK = torch.ones(1, 10)


def test_closure_is_mouth_close_plus_the_mean_press():
    assert torch.allclose(lip_closure(_clip([2]))[0, 2], torch.tensor(0.8))
    assert lip_closure(_clip([2]))[0, 3] == 0


def test_a_missed_closure_and_a_false_closure_both_cost_and_a_match_costs_nothing():
    truth = _clip([3, 4])
    assert _masked_closure(truth, truth, MASK) == 0
    missed = _masked_closure(_clip([]), truth, MASK)
    false = _masked_closure(_clip([3, 4, 7, 8]), truth, MASK)
    assert missed > 0.1 and false > 0.1


def test_what_is_not_a_closure_is_left_to_the_other_terms():
    # the jaw differs everywhere, the lips close alike: no closure cost
    assert _masked_closure(_clip([3], jaw=0.5), _clip([3]), MASK) == 0


def test_padded_frames_do_not_count():
    mask = MASK.clone()
    mask[0, 7:] = 0
    assert _masked_closure(_clip([3, 8]), _clip([3]), mask) == 0


def test_the_l1_closure_term_is_the_mean_absolute_closure_error_over_valid_frames():
    from services.audio2bs.model import _closure_l1

    truth = _clip([3, 4])
    assert _closure_l1(truth, truth, MASK) == 0
    # two frames missed by 0.8 each, over 10 valid frames
    assert torch.isclose(_closure_l1(_clip([]), truth, MASK), torch.tensor(0.16))
    # a half closure costs half a full miss (a squared error would charge a quarter): the median,
    # not the mean, is what minimises it, so an unsure model closes or opens instead of hedging
    half = _clip([])
    half[0, 3:5, INDEX["mouthClose"]] = 0.4
    assert torch.isclose(_closure_l1(half, truth, MASK), torch.tensor(0.08))
