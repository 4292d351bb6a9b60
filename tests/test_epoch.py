"""The compiled epoch (``models.gradients: hand``) against the autograd reference path, on the same draws."""

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from pemj.common.config import ModelsConfig, config_from_dict, config_to_dict, Config
from pemj.common.errors import PemjError
from pemj.learning.training import OnlineLearner

UNIT_ROUNDOFF = {torch.float32: 2.0 ** -24, torch.float64: 2.0 ** -53}
"""u of each dtype: a rounded operation's relative error is at most u (IEEE 754, round to nearest)."""
LONGEST_SUM = 640
"""Terms in the longest chain of sums that the two paths round in different orders: the widest layer's fan-in
(``inverse_hidden`` 320), twice where the compiled epoch contracts the linear tail through W4 @ W3 (a sum of 320
products of 320-term sums, where autograd sums 320 and then 320); the batch sums of the weight gradients
(16 rows) and the code inputs (32) are shorter."""


def agreement(dtype: torch.dtype, sizes, batch_size: int = 16, longest_sum: int = LONGEST_SUM) -> float:
    """The bound on max |compiled − autograd| / max |autograd| after epochs over ``sizes`` samples.

    The paths differ only in the order they sum products (the same maths, the same draws); for a sum of K
    products two orders round apart by at most 2γ_K of Σ|x·y|, γ_K = Ku/(1 − Ku) (Higham, Accuracy and
    Stability of Numerical Algorithms, 2nd ed., section 3.1).
    """
    u, k = UNIT_ROUNDOFF[dtype], longest_sum
    gamma = k * u / (1 - k * u)
    steps = sum(math.ceil(n / batch_size) for n in sizes)
    # each minibatch step reads a parameter through one such sum forward and one backward (2 × 2γ_K), Adadelta's
    # step moves at most in proportion to its gradient, and the S sequential steps add their differences linearly
    return 4 * gamma * steps


def _data(n, seed=0, motor_size=2):
    rng = np.random.default_rng(seed)
    return rng.random((n, motor_size)), rng.random((n, 32)).astype(np.float32)


def _pair(seed=3, dtype=torch.float32, motor_size=2, **models):
    compiled = OnlineLearner(ModelsConfig(gradients="hand", **models), seed=seed, dtype=dtype, motor_size=motor_size)
    reference = OnlineLearner(ModelsConfig(gradients="autograd", **models), seed=seed, dtype=dtype,
                              motor_size=motor_size)
    assert torch.equal(compiled.flat, reference.flat)
    return compiled, reference


def _epochs(learners, sizes, dtype):
    losses = []
    for epoch, n in enumerate(sizes):
        motor, codes = _data(n, seed=epoch, motor_size=learners[0].motor_size)
        m, c = torch.as_tensor(motor, dtype=dtype), torch.as_tensor(codes, dtype=dtype)
        draws = learners[0].draw_epoch(n)
        for other in learners[1:]:
            other.draw_epoch(n)  # keep every learner's RNG in step
        losses.append([learner.update_with(m, c, draws) for learner in learners])
    return losses


@pytest.mark.parametrize("activation", ["linear", "relu", "tanh"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("sizes", [(1016, 41, 1016), (5, 16, 33)], ids=["full memory", "small and partial batches"])
def test_compiled_epoch_agrees_with_the_autograd_path(activation, dtype, sizes):
    """In float64 the bound (about 2e-11 for the full memory) lies far below any change of the maths, so the
    maths is checked there; in float32 the bound checks that the rounding stays within its worst case."""
    bound = agreement(dtype, sizes)
    compiled, reference = _pair(dtype=dtype, inverse_activation=activation)
    losses = _epochs([compiled, reference], sizes, dtype)
    moved = (compiled.flat - OnlineLearner(ModelsConfig(), seed=3, dtype=dtype).flat).abs().max().item()
    assert moved > 1e-3  # the epochs really trained
    scale = reference.flat.abs().max().item()
    for name in ("flat", "acc_grad", "acc_delta"):
        a, b = getattr(compiled, name), getattr(reference, name)
        relative = (a - b).abs().max().item() / b.abs().max().item()
        assert relative < bound, f"{name}: max |compiled - autograd| / max |autograd| = {relative:.2g} > {bound:.2g}"
    assert (compiled.flat - reference.flat).abs().max().item() / scale < bound
    for fast, slow in losses:
        assert fast["batches"] == slow["batches"]
        assert fast["forward_loss"] == pytest.approx(slow["forward_loss"], rel=bound)
        assert fast["inverse_loss"] == pytest.approx(slow["inverse_loss"], rel=bound)


@pytest.mark.parametrize("motor_size", [1, 3, 7])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
def test_compiled_epoch_agrees_with_the_autograd_path_for_any_number_of_actuators(motor_size, dtype):
    """A body with N ≠ 2 actuators (docs/bodies.md): the fused tail's W3 gradient has rank N, which the compiled
    epoch sums term by term; the bound is the same rounding bound."""
    sizes = (1016, 41)
    compiled, reference = _pair(dtype=dtype, motor_size=motor_size)
    _epochs([compiled, reference], sizes, dtype)
    moved = (compiled.flat - OnlineLearner(ModelsConfig(), seed=3, dtype=dtype, motor_size=motor_size).flat)
    assert moved.abs().max().item() > 1e-3
    relative = (compiled.flat - reference.flat).abs().max().item() / reference.flat.abs().max().item()
    assert relative < agreement(dtype, sizes)


def test_compiled_epoch_is_bit_reproducible_and_resumes_bit_identically():
    runs = []
    for _ in range(2):
        learner = OnlineLearner(ModelsConfig(), seed=11)
        for epoch in range(3):
            learner.update(*_data(200, epoch))
        runs.append(learner)
    assert torch.equal(runs[0].flat, runs[1].flat) and torch.equal(runs[0].acc_delta, runs[1].acc_delta)
    whole, cut = OnlineLearner(ModelsConfig(), seed=2), OnlineLearner(ModelsConfig(), seed=2)
    whole.update(*_data(70))
    cut.update(*_data(70))
    resumed = OnlineLearner(ModelsConfig(), seed=2)
    resumed.restore(cut.state())
    whole.update(*_data(90, 1))
    resumed.update(*_data(90, 1))
    assert torch.equal(whole.flat, resumed.flat)


def test_compiled_epoch_handles_other_widths_and_batch_sizes():
    config = dict(forward_hidden=(8, 24, 12), inverse_hidden=(20, 12), batch_size=7, inverse_dropout=0.3)
    for activation in ("linear", "relu"):
        compiled, reference = _pair(inverse_activation=activation, **config)
        _epochs([compiled, reference], (30, 50), torch.float32)
        relative = (compiled.flat - reference.flat).abs().max().item() / reference.flat.abs().max().item()
        assert relative < agreement(torch.float32, (30, 50), batch_size=7, longest_sum=32)  # 32 code inputs


def test_the_update_path_names_the_path_and_old_runs_name_the_tag_that_has_theirs():
    learner = OnlineLearner(ModelsConfig(), seed=0)
    assert learner.update_path["kind"] == "compiled-epoch" and learner.uses_compiled_kernels
    autograd = OnlineLearner(ModelsConfig(gradients="autograd"), seed=0)
    assert autograd.update_path["kind"] == "autograd" and not autograd.uses_compiled_kernels
    saved = config_to_dict(Config())
    del saved["models"]["compiled_epoch"]  # a config.yaml written before the key existed
    saved["models"]["compiled_adadelta"] = True  # and one written before the key was removed
    old = config_from_dict(saved)  # still read (reports and plots of the archived grids)
    assert old.models.compiled_epoch is False
    with pytest.raises(PemjError, match="git checkout last-torch-ops-path"):
        OnlineLearner(old.models, seed=0)  # but not resumed on other arithmetic
    assert dataclasses.replace(Config().models).compiled_epoch is True


def test_cli_bench_learning_times_the_compiled_epoch_beside_the_reference_paths(capsys):
    from pemj.cli import main

    assert main(["bench", "learning", "--repeats", "1", "--quick"]) == 0
    out = capsys.readouterr().out
    for row in ("compiled epoch", "autograd path", "naive autograd loop"):
        assert f"1016 samples, {row}" in out
    assert "x faster (medians, timed in rotation)" in out


def test_cli_bench_learning_compares_the_portable_and_the_native_numerics(capsys, monkeypatch):
    """--numerics both runs the benchmark in child processes, in turn, and prints the two medians side by side
    (the children are stood in for here: each full benchmark takes tens of seconds)."""
    from pemj.bench import learning as bench_learning
    from pemj.cli import main

    calls = []

    def child(mode, args):
        calls.append(mode)
        median = {"portable": "12.00 ms", "native": "10.00 ms"}[mode]
        return [["update F+I, 1016 samples, compiled epoch", median, "9.00 ms", ""]]

    monkeypatch.setattr(bench_learning, "_rows_in_child", child)
    assert main(["bench", "learning", "--numerics", "both", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert calls == ["portable", "native"] * bench_learning.NUMERICS_ROUNDS
    assert "update F+I, 1016 samples, compiled epoch     12.00 ms     10.00 ms  1.20" in out


def test_cli_bench_learning_json_rows_name_the_numerics(capsys):
    from pemj.cli import main

    assert main(["bench", "learning", "--repeats", "1", "--json", "--quick"]) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["numerics"] in ("portable", "native")
    assert any(row[0].endswith("compiled epoch") for row in printed["rows"])


def test_a_recorded_run_on_the_c_kernel_is_refused_whatever_its_config_says():
    """An autograd run made with models.compiled_adadelta: true (the default then) stepped Adadelta in the C kernel
    and recorded update_path c-kernel; its config.yaml reads as today's autograd path, so run.json decides."""
    from pemj.experiment.preparation import check_recorded_update_path

    with pytest.raises(PemjError, match="C Adadelta kernel"):
        check_recorded_update_path({"update_path": {"kind": "c-kernel", "gradients": "autograd"}})
    check_recorded_update_path({"update_path": {"kind": "torch", "gradients": "autograd"}})
    check_recorded_update_path({"update_path": {"kind": "compiled-epoch"}})
    check_recorded_update_path({})
