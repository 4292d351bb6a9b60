"""Forward model F (motor → code) and inverse model I (code → motor), as torch modules.

Both are small dense networks initialised as Keras does by default (glorot-uniform kernels,
zero biases; AC §3.1), from an explicit :class:`torch.Generator`, never from torch's global seed.

* F (AC §3.3): motor (n, 2) in [0, 1] → Dense 32 ReLU → Dense 320 ReLU → Dense 32 sigmoid → code
  (n, 32) in (0, 1).
* I (AC §3.4): code (n, 32) → Dense 32 → Dropout 0.1 → Dense 320 → Dropout 0.1 → Dense 320 →
  Dense 2 → motor (n, 2), unbounded. The hidden layers have no activation in the authors' code
  (``linear``); ``relu`` and ``tanh`` are selectable through :class:`~pemj.common.config.ModelsConfig`.

These modules are the single source of the parameters; :class:`pemj.learning.training.OnlineLearner`
trains them with a hand-written minibatch Adadelta step on views into one flat buffer.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pemj.common.config import ModelsConfig

MOTOR_SIZE = 2
"""The gantry's motor command dimensions, x and y, normalised to [0, 1] (AC §2.2): the default N. A body with
N actuators (docs/bodies.md) gives its N to :func:`build_models`."""

ACTIVATIONS = ("linear", "relu", "tanh")
"""Hidden activations the inverse model accepts (AC §3.4: the authors' code uses none)."""


def glorot_uniform_(weight: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Keras ``glorot_uniform`` in place: U(−l, l) with l = sqrt(6 / (fan_in + fan_out)).

    ``weight`` has torch's Linear layout (out, in); the limit is symmetric in the two fans.
    """
    fan_out, fan_in = weight.shape
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    with torch.no_grad():
        weight.uniform_(-limit, limit, generator=generator)
    return weight


def _dense(n_in: int, n_out: int, generator: torch.Generator) -> nn.Linear:
    """A Keras-initialised dense layer: glorot-uniform weight, zero bias."""
    layer = nn.Linear(n_in, n_out)
    glorot_uniform_(layer.weight, generator)
    with torch.no_grad():
        layer.bias.zero_()
    return layer


def _activation(name: str) -> nn.Module:
    """The module of hidden activation ``name`` (one of :data:`ACTIVATIONS`)."""
    if name == "linear":
        return nn.Identity()
    if name == "relu":
        return nn.ReLU()
    if name == "tanh":
        return nn.Tanh()
    raise ValueError(f"unknown activation {name!r}; choose one of {', '.join(ACTIVATIONS)}")


class ForwardModel(nn.Module):
    """F: motor (n, N) in [0, 1] → predicted code (n, code_size) in (0, 1); N = ``motor_size``.

    Hidden ReLU layers of ``hidden`` widths (default 32, 320; AC §3.3), sigmoid output.
    """

    def __init__(self, generator: torch.Generator, code_size: int = 32,
                 hidden: tuple[int, ...] = (32, 320), motor_size: int = MOTOR_SIZE) -> None:
        super().__init__()
        widths = (motor_size, *hidden, code_size)
        self.layers = nn.ModuleList(_dense(a, b, generator) for a, b in zip(widths[:-1], widths[1:]))
        self.hidden_activation = "relu"

    def forward(self, motor: torch.Tensor) -> torch.Tensor:
        """(n, N) float32 → (n, code_size) float32 in (0, 1)."""
        x = motor
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return torch.sigmoid(self.layers[-1](x))


class InverseModel(nn.Module):
    """I: code (n, code_size) → motor command (n, N), normalised units, linear output; N = ``motor_size``.

    Hidden layers of ``hidden`` widths (default 32, 320, 320; AC §3.4), each followed by
    ``activation``; dropout of rate ``dropout`` follows every hidden layer except the last.
    """

    def __init__(self, generator: torch.Generator, code_size: int = 32,
                 hidden: tuple[int, ...] = (32, 320, 320), activation: str = "linear",
                 dropout: float = 0.1, motor_size: int = MOTOR_SIZE) -> None:
        super().__init__()
        widths = (code_size, *hidden, motor_size)
        self.layers = nn.ModuleList(_dense(a, b, generator) for a, b in zip(widths[:-1], widths[1:]))
        self.act = _activation(activation)
        self.hidden_activation = activation
        self.dropout_rate = float(dropout)
        self.dropouts = nn.ModuleList(nn.Dropout(dropout) for _ in hidden[:-1])

    def forward(self, codes: torch.Tensor) -> torch.Tensor:
        """(n, code_size) float32 → (n, N) float32; dropout is active only in training mode."""
        x = codes
        for i, layer in enumerate(self.layers[:-1]):
            x = self.act(layer(x))
            if i < len(self.dropouts):
                x = self.dropouts[i](x)
        return self.layers[-1](x)

    def forward_with_masks(self, codes: torch.Tensor, masks: list[torch.Tensor]) -> torch.Tensor:
        """The training pass with given dropout masks: (n, code_size) → (n, N).

        ``masks[k]``: (n, width of hidden layer k), already scaled by 1 / (1 − rate); one per dropout.
        """
        x = codes
        for i, layer in enumerate(self.layers[:-1]):
            x = self.act(layer(x))
            if i < len(masks):
                x = x * masks[i]
        return self.layers[-1](x)


def build_models(config: ModelsConfig, seed: int, code_size: int = 32,
                 motor_size: int = MOTOR_SIZE) -> tuple[ForwardModel, InverseModel]:
    """F and I for a body of ``motor_size`` actuators, initialised from one torch generator seeded with ``seed``
    (F first, then I)."""
    generator = torch.Generator().manual_seed(int(seed))
    forward = ForwardModel(generator, code_size, tuple(config.forward_hidden), motor_size)
    inverse = InverseModel(generator, code_size, tuple(config.inverse_hidden), config.inverse_activation,
                           config.inverse_dropout, motor_size)
    return forward, inverse
