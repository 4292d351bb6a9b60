"""The fast online learner: same parameters as autograd + torch.optim.Adadelta, fits, resumes, evaluates."""

import copy

import numpy as np
import pytest
import torch

from pemj.common.config import ModelsConfig
from pemj.common.errors import PemjError
from pemj.learning.training import OnlineLearner


class Reference:
    """Plain autograd + torch.optim.Adadelta copies of a learner's F and I (persistent optimizer state)."""

    def __init__(self, learner: OnlineLearner):
        self.forward = copy.deepcopy(learner.forward)
        self.inverse = copy.deepcopy(learner.inverse)
        cfg = learner.config
        for module in (self.forward, self.inverse):
            for p in module.parameters():
                p.data = p.data.clone()
                p.requires_grad_(True)
        self.opt_f = torch.optim.Adadelta(self.forward.parameters(), lr=cfg.learning_rate, rho=cfg.rho,
                                          eps=cfg.epsilon)
        self.opt_i = torch.optim.Adadelta(self.inverse.parameters(), lr=cfg.learning_rate, rho=cfg.rho,
                                          eps=cfg.epsilon)
        self.batch = cfg.batch_size

    def epoch(self, motor, codes, draws):
        fx, ft = motor[draws.forward_order], codes[draws.forward_order]
        ix, it = codes[draws.inverse_order], motor[draws.inverse_order]
        for s in range(0, len(motor), self.batch):
            e = s + self.batch
            self.opt_f.zero_grad()
            torch.nn.functional.mse_loss(self.forward(fx[s:e]), ft[s:e]).backward()
            self.opt_f.step()
            self.opt_i.zero_grad()
            h = ix[s:e]
            for k, layer in enumerate(self.inverse.layers[:-1]):
                h = self.inverse.act(layer(h))
                if k < len(draws.masks):
                    h = h * draws.masks[k][s:e]
            torch.nn.functional.mse_loss(self.inverse.layers[-1](h), it[s:e]).backward()
            self.opt_i.step()

    def flat(self):
        return torch.cat([p.detach().reshape(-1) for p in (*self.forward.parameters(), *self.inverse.parameters())])


def _data(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random((n, 2)), rng.random((n, 32)).astype(np.float32)


PATHS = {"compiled epoch": {"gradients": "hand"}, "autograd": {"gradients": "autograd"}}
"""The two update paths of :class:`OnlineLearner` (``models.gradients``)."""


@pytest.mark.parametrize("activation", ["linear", "relu", "tanh"])
@pytest.mark.parametrize("path,dtype,tol", [("compiled epoch", torch.float64, 1e-10),
                                            ("compiled epoch", torch.float32, 2e-5),
                                            ("autograd", torch.float64, 1e-10),
                                            ("autograd", torch.float32, 2e-5)])
def test_fast_update_matches_autograd_adadelta(activation, path, dtype, tol):
    config = ModelsConfig(inverse_activation=activation, **PATHS[path])
    learner = OnlineLearner(config, seed=3, dtype=dtype)
    reference = Reference(learner)
    for update in range(3):
        motor, codes = _data(41 + 30 * update, seed=update)  # partial last batches too
        m, c = torch.as_tensor(motor, dtype=dtype), torch.as_tensor(codes, dtype=dtype)
        draws = learner.draw_epoch(len(m))
        reference.epoch(m, c, draws)
        learner.update_with(m, c, draws)
    diff = (learner.flat - reference.flat()).abs().max().item()
    moved = (learner.flat - OnlineLearner(config, seed=3, dtype=dtype).flat).abs().max().item()
    assert moved > 1e-3  # training really changed the parameters
    assert diff < tol, f"max |fast - reference| = {diff:.3g}"


def test_the_removed_torch_ops_path_is_refused_in_one_line():
    """``compiled_epoch: false`` (every run made before 2026-12-13) names a path that no longer exists: the
    learner says which tag has it instead of running other arithmetic."""
    with pytest.raises(PemjError, match="last-torch-ops-path"):
        OnlineLearner(ModelsConfig(compiled_epoch=False), seed=0)
    assert OnlineLearner(ModelsConfig(compiled_epoch=False, gradients="autograd"), seed=0).update_path["kind"] == \
        "autograd"


def test_forward_and_inverse_fit_a_small_known_mapping():
    rng = np.random.default_rng(0)
    motor = rng.random((256, 2))
    basis = rng.normal(size=(2, 32))
    codes = (1 / (1 + np.exp(-(motor - 0.5) @ basis))).astype(np.float32)  # smooth, invertible map
    learner = OnlineLearner(ModelsConfig(), seed=0)
    before = learner.evaluate(motor, codes)
    for _ in range(60):
        learner.update(motor, codes)
    forward_mse, inverse_mse = learner.evaluate(motor, codes)
    assert forward_mse < 0.1 * before[0] and forward_mse < 0.05
    assert inverse_mse < 0.1 * before[1] and inverse_mse < 0.01


def test_update_reports_losses_and_batches():
    learner = OnlineLearner(ModelsConfig(), seed=0)
    out = learner.update(*_data(1016))
    assert out["batches"] == 64
    assert 0 < out["forward_loss"] < 1 and out["inverse_loss"] > 0


def test_predictions_shapes_dtypes_ranges_and_no_dropout():
    learner = OnlineLearner(ModelsConfig(), seed=0)
    codes = learner.predict_forward(np.array([[0.2, 0.9], [1.5, -0.2]]))
    assert codes.shape == (2, 32) and codes.dtype == np.float32 and np.all((codes > 0) & (codes < 1))
    c = np.random.default_rng(0).random((3, 32))
    motor = learner.predict_inverse(c)
    assert motor.shape == (3, 2) and motor.dtype == np.float32
    assert np.array_equal(motor, learner.predict_inverse(c))


def test_evaluate_sums_over_dimensions_and_averages_over_samples():
    learner = OnlineLearner(ModelsConfig(), seed=0)
    motor, codes = _data(200)
    forward_mse, inverse_mse = learner.evaluate(motor, codes)
    expected_f = np.mean(np.sum((learner.predict_forward(motor) - codes) ** 2, axis=1))
    expected_i = np.mean(np.sum((learner.predict_inverse(codes) - motor) ** 2, axis=1))
    assert forward_mse == pytest.approx(expected_f, rel=1e-5)
    assert inverse_mse == pytest.approx(expected_i, rel=1e-5)


@pytest.mark.parametrize("path", PATHS)
def test_state_restore_resumes_bit_identically(path):
    a = OnlineLearner(ModelsConfig(**PATHS[path]), seed=4)
    b = OnlineLearner(ModelsConfig(**PATHS[path]), seed=4)
    a.update(*_data(100, 1))
    saved = copy.deepcopy(a.state())
    a.update(*_data(100, 2))
    b.restore(saved)
    b.update(*_data(100, 2))
    assert torch.equal(a.flat, b.flat) and torch.equal(a.acc_delta, b.acc_delta)


@pytest.mark.parametrize("path", PATHS)
def test_same_seed_same_training_other_seed_differs(path):
    runs = []
    for seed in (7, 7, 8):
        learner = OnlineLearner(ModelsConfig(**PATHS[path]), seed=seed)
        learner.update(*_data(64))
        runs.append(learner.flat.clone())
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])


def test_shapes_are_validated():
    learner = OnlineLearner(ModelsConfig(), seed=0)
    with pytest.raises(ValueError, match="motor must have shape"):
        learner.update(np.zeros((4, 3)), np.zeros((4, 32)))
    with pytest.raises(ValueError, match="differ in length"):
        learner.update(np.zeros((4, 2)), np.zeros((5, 32)))


@pytest.mark.parametrize("activation", ["linear", "relu"])
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 2e-5)])
def test_autograd_gradients_match_the_derived_ones(activation, dtype, tol):
    hand = OnlineLearner(ModelsConfig(inverse_activation=activation), seed=5, dtype=dtype)
    auto = OnlineLearner(ModelsConfig(inverse_activation=activation, gradients="autograd"), seed=5, dtype=dtype)
    assert not auto._fuse_tail and auto.update_path["kind"] == "autograd"
    assert hand.update_path["kind"] == "compiled-epoch"
    for update in range(3):
        motor, codes = _data(41 + 30 * update, seed=update)
        m, c = torch.as_tensor(motor, dtype=dtype), torch.as_tensor(codes, dtype=dtype)
        draws = hand.draw_epoch(len(m))
        auto.draw_epoch(len(m))
        losses_hand = hand.update_with(m, c, draws)
        losses_auto = auto.update_with(m, c, draws)
        assert losses_auto["batches"] == losses_hand["batches"]
        assert losses_auto["forward_loss"] == pytest.approx(losses_hand["forward_loss"], rel=1e-4)
    moved = (hand.flat - OnlineLearner(ModelsConfig(), seed=5, dtype=dtype).flat).abs().max().item()
    assert moved > 1e-3
    diff = (hand.flat - auto.flat).abs().max().item()
    assert diff < tol, f"max |hand - autograd| = {diff:.3g}"
    assert not any(p.requires_grad for p in (*auto.forward.parameters(), *auto.inverse.parameters()))


def test_autograd_learner_resumes_bit_identically():
    config = ModelsConfig(gradients="autograd")
    whole, cut = OnlineLearner(config, seed=2), OnlineLearner(config, seed=2)
    motor, codes = _data(50)
    whole.update(motor, codes)
    cut.update(motor, codes)
    resumed = OnlineLearner(config, seed=2)
    resumed.restore(cut.state())
    whole.update(motor, codes)
    resumed.update(motor, codes)
    assert torch.equal(whole.flat, resumed.flat)
