"""Supervised training of the hidden layers with the output layer frozen.

The loss and its gradient are written out in numpy: a round (200 SGD steps
on the paper's 5-8-12-4 network) then takes ≈ 30 ms, inside the 50 ms window
of a one-sample transfer delay, where torch's autograd, at ≈ 0.8 ms of
per-operation overhead a step, took ≈ 160 ms. The tests hold the gradient
equal to torch autograd's on :meth:`FeatureNetwork.features_torch`.
"""

from __future__ import annotations

import time

import numpy as np


def loss_and_gradient(network, params, K, states, labels, output_gradient=False):
    """L = mean over the points of ||Kᵀ φ(x) − label||² and dL/dparams.

    Args:
        network: The :class:`FeatureNetwork`.
        params: Hidden-layer parameters (flat).
        K: The frozen output layer, (n_2+1, m).
        states: Inputs x, (p, n).
        labels: Labels, (p, m).

        output_gradient: Also return dL/dK.

    Returns:
        (L, gradient), the gradient flat like ``params``; with
        ``output_gradient``, (L, gradient, dL/dK).
    """
    layers = list(network.layers(np.asarray(params, dtype=float)))
    activations = [np.asarray(states, dtype=float)]
    for i, (W, b) in enumerate(layers):
        z = activations[-1] @ W.T + b
        activations.append(np.tanh(z) if i == len(layers) - 1 else np.maximum(z, 0.0))
    count = activations[0].shape[0]
    error = K[0] + activations[-1] @ K[1:] - labels
    upstream = (2.0 / count) * error @ K[1:].T  # dL/dφ[1:]
    pieces = []
    for i in reversed(range(len(layers))):
        h = activations[i + 1]
        # tanh' = 1 − tanh², ReLU' = [h > 0] (h = max(z, 0) > 0 iff z > 0).
        dz = upstream * (1.0 - h * h) if i == len(layers) - 1 else upstream * (h > 0)
        pieces += [dz.sum(axis=0), (dz.T @ activations[i]).ravel()]
        upstream = dz @ layers[i][0]
    loss = float(np.sum(error**2) / count)
    gradient = np.concatenate(pieces[::-1])
    if not output_gradient:
        return loss, gradient
    # dL/dK = (2/p) Σ φ(x) errorᵀ, φ = [1; tanh-layer output].
    K_gradient = (2.0 / count) * np.vstack(
        [error.sum(axis=0), activations[-1].T @ error]
    )
    return loss, gradient, K_gradient


def feature_loss(network, params, K, states, labels):
    """Mean over the points of ||Kᵀ φ(x) − label||² (float)."""
    return loss_and_gradient(network, params, K, states, labels)[0]


def train_hidden_layers(
    network, params, K, states, labels, *, iterations, batch_size, learning_rate, seed
):
    """SGD on the hidden-layer parameters of the second network (Algorithm 3, T_k).

    The output layer is frozen at K = K_{T_k}; each iteration draws a
    minibatch of the buffer with ``numpy.random.default_rng(seed)`` and takes
    one plain SGD step on mean ||Kᵀ φ(x) − label||².

    Args:
        network: The :class:`FeatureNetwork`.
        params: Starting hidden-layer parameters (the trainer's own, which
            persist between trainings).
        K: Frozen output layer, (n_2+1, m).
        states: Buffer inputs x, (p, n).
        labels: Buffer labels Kᵀφ(x) = −u^a, (p, m).
        iterations, batch_size, learning_rate: SGD settings.
        seed: Minibatch RNG seed (a sequence of ints works too).

    Returns:
        The trained parameters as a new float64 array.
    """
    rng = np.random.default_rng(seed)
    weights = np.array(params, dtype=float)
    states, labels = np.asarray(states, float), np.asarray(labels, float)
    K = np.asarray(K, dtype=float)
    count = states.shape[0]
    if count == 0:
        return weights
    size = min(batch_size, count)
    for _ in range(iterations):
        batch = rng.choice(count, size=size, replace=False)
        _, gradient = loss_and_gradient(
            network, weights, K, states[batch], labels[batch]
        )
        weights -= learning_rate * gradient
    return weights


def train_jointly(
    network,
    params,
    K,
    states,
    labels,
    project,
    *,
    iterations,
    batch_size,
    learning_rate,
    seed,
):
    """SGD on the hidden layers and the output layer together
    (``learning.training_target: joint``).

    The same minibatches and loss as :func:`train_hidden_layers`, but K
    starts at K_{T_k} and moves too, and is projected onto the output
    layer's set (``project``, e.g. :meth:`Projection.project`) after every
    step, so that the K handed to the main loop keeps ||u^a||_inf within the
    projection's bound.

    Returns:
        (params, K): new float64 arrays.
    """
    rng = np.random.default_rng(seed)
    weights = np.array(params, dtype=float)
    K = np.array(K, dtype=float)
    states, labels = np.asarray(states, float), np.asarray(labels, float)
    count = states.shape[0]
    if count == 0:
        return weights, K
    size = min(batch_size, count)
    for _ in range(iterations):
        batch = rng.choice(count, size=size, replace=False)
        _, gradient, K_gradient = loss_and_gradient(
            network, weights, K, states[batch], labels[batch], output_gradient=True
        )
        weights -= learning_rate * gradient
        K = project(K - learning_rate * K_gradient)[0]
    return weights, K


def training_round(network, params, K, states, labels, settings, projection=None):
    """One round of Algorithm 3's second network, a pure function of
    picklable arguments (a worker process runs it as it is): SGD on the
    hidden layers with K frozen (:func:`train_hidden_layers`) or, given the
    output layer's ``projection`` (``training_target: joint``), on both
    (:func:`train_jointly`; the result is the parameters followed by K row
    by row). ``settings`` are the SGD's keyword arguments. A round that
    raises returns NaN, which the trainer rejects."""
    try:
        if projection is None:
            return train_hidden_layers(network, params, K, states, labels, **settings)
        params, K = train_jointly(
            network, params, K, states, labels, projection.project, **settings
        )
        return np.concatenate([params, K.ravel()])
    except (RuntimeError, ValueError, FloatingPointError):
        size = np.size(params) + (0 if projection is None else np.size(K))
        return np.full(size, np.nan)


def timed_training_round(*args):
    """(:func:`training_round`'s result, its wall time [s])."""
    start = time.perf_counter()
    return training_round(*args), time.perf_counter() - start


def worker_ready():
    """What a new training process runs first: importing this module."""
    return True
