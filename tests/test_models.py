"""F and I: shapes, dtypes, ranges, Keras-like init, seeding, selectable activations."""

import math

import pytest
import torch

from pemj.common.config import ModelsConfig
from pemj.learning.models import ForwardModel, InverseModel, build_models


def test_forward_shapes_dtype_and_sigmoid_range():
    forward, _ = build_models(ModelsConfig(), seed=0)
    motor = torch.rand(7, 2) * 3 - 1  # also outside [0, 1]
    codes = forward(motor)
    assert codes.shape == (7, 32) and codes.dtype == torch.float32
    assert torch.all((codes > 0) & (codes < 1))
    widths = [(layer.in_features, layer.out_features) for layer in forward.layers]
    assert widths == [(2, 32), (32, 320), (320, 32)]


@pytest.mark.parametrize("activation", ["linear", "relu", "tanh"])
def test_inverse_shapes_layers_and_activation(activation):
    _, inverse = build_models(ModelsConfig(inverse_activation=activation), seed=0)
    widths = [(layer.in_features, layer.out_features) for layer in inverse.layers]
    assert widths == [(32, 32), (32, 320), (320, 320), (320, 2)]
    assert len(inverse.dropouts) == 2 and all(d.p == pytest.approx(0.1) for d in inverse.dropouts)
    out = inverse.eval()(torch.rand(5, 32))
    assert out.shape == (5, 2) and out.dtype == torch.float32


def test_linear_inverse_is_affine_in_eval_mode():
    _, inverse = build_models(ModelsConfig(), seed=1)
    inverse.eval()
    a, b = torch.rand(1, 32), torch.rand(1, 32)
    with torch.no_grad():
        mid = inverse((a + b) / 2)
        assert torch.allclose(mid, (inverse(a) + inverse(b)) / 2, atol=1e-5)


def test_dropout_is_active_only_in_training_mode():
    _, inverse = build_models(ModelsConfig(), seed=2)
    x = torch.rand(64, 32)
    with torch.no_grad():
        inverse.train()
        assert not torch.allclose(inverse(x), inverse(x))
        inverse.eval()
        assert torch.equal(inverse(x), inverse(x))


def test_keras_init_glorot_uniform_and_zero_bias():
    generator = torch.Generator().manual_seed(0)
    model = InverseModel(generator)
    for layer in model.layers:
        fan_out, fan_in = layer.weight.shape
        limit = math.sqrt(6.0 / (fan_in + fan_out))
        assert layer.weight.abs().max() <= limit
        assert layer.weight.abs().max() > 0.9 * limit  # really uniform over the whole range
        assert torch.count_nonzero(layer.bias) == 0


def test_same_seed_same_weights_other_seed_other_weights():
    a = ForwardModel(torch.Generator().manual_seed(5))
    b = ForwardModel(torch.Generator().manual_seed(5))
    c = ForwardModel(torch.Generator().manual_seed(6))
    for pa, pb, pc in zip(a.parameters(), b.parameters(), c.parameters()):
        assert torch.equal(pa, pb)
    assert not torch.equal(a.layers[0].weight, c.layers[0].weight)


def test_unknown_activation_is_refused():
    with pytest.raises(ValueError, match="unknown activation"):
        InverseModel(torch.Generator().manual_seed(0), activation="swish")
