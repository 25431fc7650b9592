"""The decoder's output: a plain sigmoid, or one stretched by ModelConfig.output_margin so that
0 (rest) and 1 are reached at finite inputs."""
import pytest
import torch

from services.audio2bs.model import ModelConfig, build_model

TINY = dict(d_model=32, d_emotion=16, n_heads=2, d_ff=64, attn_past=8)


def _outputs(margin: float, training: bool, bias: float) -> torch.Tensor:
    net = build_model(ModelConfig(output_margin=margin, **TINY))
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.fill_(bias)
    net.train(training)
    return net._output(torch.randn(1, 5, 32))


def test_a_plain_sigmoid_never_reaches_rest():
    assert (_outputs(0.0, False, -3.0) > 0.04).all()  # sigmoid(-3) = 0.047: the old floor


def test_the_stretched_output_rests_at_exactly_zero_and_tops_out_at_one_in_use():
    assert (_outputs(0.1, False, -3.0) == 0).all()
    assert (_outputs(0.1, False, 3.0) == 1).all()


def test_in_training_the_stretched_output_is_not_clamped_so_an_overshoot_keeps_a_gradient():
    y = _outputs(0.1, True, -3.0)
    assert (y < 0).all() and (y > -0.1).all()


def test_the_margin_is_validated():
    with pytest.raises(ValueError, match="output_margin"):
        ModelConfig(output_margin=0.7)
