"""One online epoch of F and I in one compiled call: forward, backward and Adadelta for every minibatch.

:func:`run_epoch` is the default update path of :class:`pemj.learning.training.OnlineLearner`. It is
compiled by numba (no system compiler: numba brings LLVM; the machine code is cached next to this
file after the first call) and works on numpy arrays only, so this module knows nothing of torch.
Matrix products call BLAS through numba's ``np.dot`` (SciPy's OpenBLAS), single-threaded at these
sizes; everything else (gathers, activations, bias sums, Adadelta) is compiled loops. So one epoch is
one call from Python instead of ~30 torch calls per minibatch and model.

The maths is Keras-1 minibatch Adadelta on the Keras MSE loss, F's and I's k-th steps interleaved, with the
backward pass derived by hand, the linear inverse model's last two dense layers contracted through
``W4 @ W3``, and Adadelta in IEEE arithmetic (no fast-math, no FMA contraction). Each layer's parameters are
stepped right after its gradient, once the gradient passed to the layer below has been formed with the old
weights. The reference is the autograd path of ``pemj.learning.training`` (``models.gradients: autograd``):
the same draws give the same maths there, rounded in another order (torch's autograd and BLAS, no fused
tail), and ``tests/test_epoch.py`` bounds the difference from the arithmetic. The same inputs give the same
bits here on any x86-64 CPU with portable numerics.

Parameter layout: every layer is a row ``(weight offset, bias offset, outputs, inputs)`` of an int64
array into the flat parameter buffer (torch's Linear layout: weight (out, in) row-major, then bias).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit

ACTIVATIONS = {"linear": 0, "relu": 1, "tanh": 2}
"""Codes of I's hidden activation (``models.inverse_activation``); F's hidden layers are always ReLU."""
RHO, KEEP, EPS, LR, ONE, ZERO, KEEP_SCALE = range(7)
"""Indices into the ``constants`` array (the parameters' dtype, so that no arithmetic widens to double):
ρ, 1 − ρ (rounded once), ε, the learning rate, 1, 0 and the dropout's
1/(1 − rate) (rounded once, as the autograd path's masks hold it)."""

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
"""numba options: cache the machine code on disk; numpy's error model (no Python division checks, which
would keep the loops from vectorising)."""


@njit(**_JIT)
def _adadelta(param, acc_g, acc_d, grad, constants):
    """Keras-1 Adadelta in place on the 1-D views ``param``, ``acc_g``, ``acc_d`` with gradient ``grad``.

    a ← ρa + (1−ρ)g²; Δ = g·sqrt((d+ε)/(a+ε)); d ← ρd + (1−ρ)Δ²; p ← p − lr·Δ
    (the order of the autograd path's torch ops)."""
    rho, keep, eps, lr = constants[RHO], constants[KEEP], constants[EPS], constants[LR]
    for i in range(param.shape[0]):
        g = grad[i]
        a = rho * acc_g[i] + keep * (g * g)
        step = np.sqrt((acc_d[i] + eps) / (a + eps)) * g
        acc_g[i] = a
        acc_d[i] = rho * acc_d[i] + keep * (step * step)
        param[i] -= lr * step


@njit(**_JIT)
def _adadelta_rank2(param, acc_g, acc_d, u, v, constants):
    """Adadelta on a (rows, cols) block (flat views) whose gradient is g[i, j] = Σₐ u[a, i] v[a, j], a < N (the
    body's motor size, ``u.shape[0]``), formed row by row (the fused tail's ∂L/∂W3 = W4ᵀ (δᵀh)) and stepped by
    :func:`_adadelta`; the terms are summed in the order a = 0, 1, …"""
    rank, rows, cols = u.shape[0], u.shape[1], v.shape[1]
    grad = np.empty(cols, param.dtype)
    for i in range(rows):
        if rank == 2:
            x0 = u[0, i]
            x1 = u[1, i]
            for j in range(cols):
                grad[j] = x0 * v[0, j] + x1 * v[1, j]
        else:
            for j in range(cols):
                total = u[0, i] * v[0, j]
                for a in range(1, rank):
                    total += u[a, i] * v[a, j]
                grad[j] = total
        lo, hi = i * cols, (i + 1) * cols
        _adadelta(param[lo:hi], acc_g[lo:hi], acc_d[lo:hi], grad, constants)


@njit(**_JIT)
def _weight(flat, layer):
    """The (outputs, inputs) weight view of ``layer`` in ``flat``."""
    return flat[layer[0]:layer[0] + layer[2] * layer[3]].reshape((layer[2], layer[3]))


@njit(**_JIT)
def _bias(flat, layer):
    """The (outputs,) bias view of ``layer`` in ``flat``."""
    return flat[layer[1]:layer[1] + layer[2]]


@njit(**_JIT)
def _dense(flat, layer, inputs):
    """(rows, in) inputs → (rows, out) inputs Wᵀ + b."""
    out = np.empty((inputs.shape[0], layer[2]), flat.dtype)
    np.dot(inputs, _weight(flat, layer).T, out)
    bias = _bias(flat, layer)
    for j in range(out.shape[0]):
        row = out[j]
        for o in range(row.shape[0]):
            row[o] += bias[o]
    return out


@njit(**_JIT)
def _column_sums(delta, out):
    """out[o] = Σⱼ delta[j, o], summed j = 0, 1, … (the bias gradient)."""
    out[:] = delta[0]
    for j in range(1, delta.shape[0]):
        row = delta[j]
        for o in range(row.shape[0]):
            out[o] += row[o]


@njit(**_JIT)
def _step_layer(flat, acc_g, acc_d, layer, delta, inputs, constants):
    """Gradient of one dense layer from ``delta`` (rows, out) = ∂L/∂z and its ``inputs`` (rows, in), then
    the Adadelta step of its weight and bias."""
    grad_w = np.empty((layer[2], layer[3]), flat.dtype)
    np.dot(delta.T, inputs, grad_w)
    grad_b = np.empty(layer[2], flat.dtype)
    _column_sums(delta, grad_b)
    w_lo, w_hi, b_lo, b_hi = layer[0], layer[0] + layer[2] * layer[3], layer[1], layer[1] + layer[2]
    _adadelta(flat[w_lo:w_hi], acc_g[w_lo:w_hi], acc_d[w_lo:w_hi], grad_w.reshape(-1), constants)
    _adadelta(flat[b_lo:b_hi], acc_g[b_lo:b_hi], acc_d[b_lo:b_hi], grad_b, constants)


@njit(**_JIT)
def _forward_model_step(flat, acc_g, acc_d, layers, inputs, targets, diff, constants):
    """One minibatch step of F (ReLU hidden layers, sigmoid output): ``inputs`` (rows, N) motor,
    ``targets`` (rows, C) codes; ``diff`` (rows, C) receives prediction − target."""
    n_layers = layers.shape[0]
    rows = inputs.shape[0]
    one = constants[ONE]
    activations = [inputs]
    for i in range(n_layers):
        z = _dense(flat, layers[i], activations[i])
        if i < n_layers - 1:
            for j in range(rows):
                row = z[j]
                for o in range(row.shape[0]):
                    if row[o] < 0.0:
                        row[o] = 0.0
        else:
            for j in range(rows):
                row = z[j]
                for o in range(row.shape[0]):
                    row[o] = one / (one + np.exp(-row[o]))
        activations.append(z)
    output = activations[n_layers]
    scale = np.empty(1, flat.dtype)
    scale[0] = 2.0 / (rows * output.shape[1])
    delta = np.empty_like(output)
    for j in range(rows):
        for o in range(output.shape[1]):
            y = output[j, o]
            d = y - targets[j, o]
            diff[j, o] = d
            delta[j, o] = d * (one - y) * y * scale[0]
    for i in range(n_layers - 1, -1, -1):
        below = activations[i]
        back = delta
        if i > 0:
            back = np.empty_like(below)
            np.dot(delta, _weight(flat, layers[i]), back)
            for j in range(rows):
                for k in range(below.shape[1]):
                    if below[j, k] <= 0.0:
                        back[j, k] = 0.0
        _step_layer(flat, acc_g, acc_d, layers[i], delta, below, constants)
        delta = back


@njit(**_JIT)
def _inverse_model_step(flat, acc_g, acc_d, layers, inputs, targets, keeps, mask_columns, activation, fuse_tail,
                        diff, constants):
    """One minibatch step of I: ``inputs`` (rows, C) codes, ``targets`` (rows, N) motor, hidden
    ``activation``, inverted dropout after hidden layer i < len(mask_columns) − 1: ``keeps`` (rows, Σ widths)
    bool, its columns mask_columns[i] … mask_columns[i + 1], a kept unit times 1/(1 − rate) (the
    constants' KEEP_SCALE), a dropped one times 0; linear output; with ``fuse_tail`` the last two
    layers are contracted through W4 @ W3. ``diff`` (rows, N) receives prediction − target."""
    n_layers = layers.shape[0]
    rows = inputs.shape[0]
    one = constants[ONE]
    keep_scale = constants[KEEP_SCALE]
    n_masks = mask_columns.shape[0] - 1
    dense = n_layers - 2 if fuse_tail else n_layers - 1
    pre = []
    post = [inputs]
    for i in range(dense):
        z = _dense(flat, layers[i], post[i])
        out = np.empty_like(z)
        for j in range(rows):
            for o in range(z.shape[1]):
                value = z[j, o]
                if activation == 1 and value < 0.0:
                    value = constants[ZERO]
                elif activation == 2:
                    value = np.tanh(value)
                if i < n_masks:
                    value *= keep_scale if keeps[j, mask_columns[i] + o] else constants[ZERO]
                out[j, o] = value
        pre.append(z)
        post.append(out)
    hidden = post[dense]
    if fuse_tail:
        layer3, layer4 = layers[n_layers - 2], layers[n_layers - 1]
        w3, w4, b3, b4 = _weight(flat, layer3), _weight(flat, layer4), _bias(flat, layer3), _bias(flat, layer4)
        tail_w = np.empty((w4.shape[0], w3.shape[1]), flat.dtype)
        np.dot(w4, w3, tail_w)
        tail_b = np.empty(w4.shape[0], flat.dtype)
        np.dot(w4, b3, tail_b)
        for a in range(tail_b.shape[0]):
            tail_b[a] += b4[a]
        output = np.empty((rows, w4.shape[0]), flat.dtype)
        np.dot(hidden, tail_w.T, output)
        for j in range(rows):
            for a in range(output.shape[1]):
                output[j, a] += tail_b[a]
    else:
        output = _dense(flat, layers[n_layers - 1], hidden)
    scale = np.empty(1, flat.dtype)
    scale[0] = 2.0 / (rows * output.shape[1])
    delta = np.empty_like(output)
    for j in range(rows):
        for a in range(output.shape[1]):
            d = output[j, a] - targets[j, a]
            diff[j, a] = d
            delta[j, a] = d * scale[0]
    back = np.empty_like(hidden)
    if fuse_tail:
        # ∂L/∂W4 = (δᵀh) W3ᵀ + Σδ b3ᵀ, ∂L/∂b4 = Σδ, ∂L/∂b3 = W4ᵀ Σδ, ∂L/∂h = δ (W4 W3): all with the old W3, W4
        dth = np.empty((delta.shape[1], hidden.shape[1]), flat.dtype)
        np.dot(delta.T, hidden, dth)
        sums = np.empty(delta.shape[1], flat.dtype)
        _column_sums(delta, sums)
        grad_w4 = np.empty((w4.shape[0], w3.shape[0]), flat.dtype)
        np.dot(dth, w3.T, grad_w4)
        for a in range(grad_w4.shape[0]):
            for o in range(grad_w4.shape[1]):
                grad_w4[a, o] += sums[a] * b3[o]
        grad_b3 = np.empty(w3.shape[0], flat.dtype)
        np.dot(w4.T, sums, grad_b3)
        np.dot(delta, tail_w, back)
        w4_old = w4.copy()
        lo, hi = layer3[0], layer3[0] + layer3[2] * layer3[3]
        _adadelta_rank2(flat[lo:hi], acc_g[lo:hi], acc_d[lo:hi], w4_old, dth, constants)
        lo, hi = layer3[1], layer3[1] + layer3[2]
        _adadelta(flat[lo:hi], acc_g[lo:hi], acc_d[lo:hi], grad_b3, constants)
        lo, hi = layer4[0], layer4[0] + layer4[2] * layer4[3]
        _adadelta(flat[lo:hi], acc_g[lo:hi], acc_d[lo:hi], grad_w4.reshape(-1), constants)
        lo, hi = layer4[1], layer4[1] + layer4[2]
        _adadelta(flat[lo:hi], acc_g[lo:hi], acc_d[lo:hi], sums, constants)
    else:
        top = layers[n_layers - 1]
        np.dot(delta, _weight(flat, top), back)
        _step_layer(flat, acc_g, acc_d, top, delta, hidden, constants)
    for i in range(dense - 1, -1, -1):
        z = pre[i]
        delta = np.empty_like(z)
        for j in range(rows):
            for o in range(z.shape[1]):
                value = back[j, o]
                if i < n_masks:
                    value *= keep_scale if keeps[j, mask_columns[i] + o] else constants[ZERO]
                if activation == 1 and not z[j, o] > 0.0:
                    value = value * constants[ZERO]
                elif activation == 2:
                    t = np.tanh(z[j, o])
                    value *= one - t * t
                delta[j, o] = value
        if i > 0:
            back = np.empty_like(post[i])
            np.dot(delta, _weight(flat, layers[i]), back)
        _step_layer(flat, acc_g, acc_d, layers[i], delta, post[i], constants)


@njit(**_JIT)
def _epoch(flat, acc_g, acc_d, forward_layers, inverse_layers, motor, codes, forward_order, inverse_order,
           keeps, mask_columns, batch_size, activation, fuse_tail, forward_diff, inverse_diff, constants):
    """:func:`run_epoch`'s loop over the minibatches, F's step then I's."""
    n = motor.shape[0]
    for start in range(0, n, batch_size):
        stop = min(start + batch_size, n)
        chosen = forward_order[start:stop]
        _forward_model_step(flat, acc_g, acc_d, forward_layers, motor[chosen], codes[chosen],
                            forward_diff[start:stop], constants)
        chosen = inverse_order[start:stop]
        _inverse_model_step(flat, acc_g, acc_d, inverse_layers, codes[chosen], motor[chosen],
                            keeps[start:stop], mask_columns, activation, fuse_tail,
                            inverse_diff[start:stop], constants)


def numba_version() -> str:
    """The numba version that compiles the epoch (run records name it beside the CPU)."""
    return numba.__version__


def run_epoch(flat: np.ndarray, acc_grad: np.ndarray, acc_delta: np.ndarray, forward_layers: np.ndarray,
              inverse_layers: np.ndarray, motor: np.ndarray, codes: np.ndarray, forward_order: np.ndarray,
              inverse_order: np.ndarray, keeps: list[np.ndarray], keep_scale: float, batch_size: int,
              activation: str, fuse_tail: bool, rho: float, epsilon: float,
              learning_rate: float) -> tuple[np.ndarray, np.ndarray]:
    """One epoch of minibatch Adadelta for F (motor → codes) and I (codes → motor), batch by batch.

    ``flat``, ``acc_grad``, ``acc_delta``: (P,) float32 or float64 parameters and Adadelta accumulators,
    updated in place. ``forward_layers``/``inverse_layers``: (L, 4) int64 rows ``(weight offset, bias
    offset, outputs, inputs)``. ``motor`` (n, N) and ``codes`` (n, C) of the same dtype; ``forward_order``
    and ``inverse_order``: (n,) int64 permutations; ``keeps``: (n, width) bool dropout draws of I's
    hidden layers (row j for I's j-th sample; True: kept, times ``keep_scale`` = 1/(1 − rate)).
    ``activation``: I's hidden activation (:data:`ACTIVATIONS`); ``fuse_tail`` needs it linear.
    Returns (prediction − target) of F (n, C) and I (n, N), rows in each model's shuffled order.
    """
    dtype = flat.dtype.type
    n, n_motor = motor.shape
    constants = np.array([rho, dtype(1.0) - dtype(rho), epsilon, learning_rate, 1.0, 0.0, keep_scale],
                         dtype=flat.dtype)
    columns = np.cumsum([0] + [keep.shape[1] for keep in keeps]).astype(np.int64)
    keep_array = np.concatenate(keeps, axis=1) if keeps else np.zeros((n, 0), np.bool_)
    forward_diff = np.empty((n, codes.shape[1]), flat.dtype)
    inverse_diff = np.empty((n, n_motor), flat.dtype)
    _epoch(flat, acc_grad, acc_delta, forward_layers, inverse_layers, np.ascontiguousarray(motor),
           np.ascontiguousarray(codes), forward_order.astype(np.int64), inverse_order.astype(np.int64),
           np.ascontiguousarray(keep_array, np.bool_), columns, int(batch_size), ACTIVATIONS[activation],
           bool(fuse_tail), forward_diff, inverse_diff, constants)
    return forward_diff, inverse_diff
