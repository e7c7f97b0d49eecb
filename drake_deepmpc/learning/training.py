"""Supervised training of the hidden layers with the output layer frozen.

The built-in MLP's loss and gradient are written out in numpy: a round (200
SGD steps on the paper's 5-8-12-4 network) then fits the window of a
one-sample transfer delay, where torch's autograd pays its per-operation
overhead every step (``make bench`` section 11 times both). The tests
hold this gradient equal to autograd's on the MLP's torch twin. Any other
network trains by autograd
(:class:`~drake_deepmpc.learning.torch_feature_map.TorchFeatureMap`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TrainingSettings:
    """One training round's settings (``learning.sgd_*``, ``learning.optimizer``)."""

    iterations: int
    batch_size: int
    learning_rate: float
    seed: object  # the minibatch RNG's seed (an int or a sequence of ints)
    optimizer: str = "SGD"
    optimizer_options: dict = field(default_factory=dict)

    def minibatches(self, count):
        """The row indices of each iteration's minibatch of ``count`` points,
        drawn without replacement from ``numpy.random.default_rng(seed)``
        (the same for every feature map).

        Args:
            count: The number of stored points.
        """
        if count == 0:
            return
        rng = np.random.default_rng(self.seed)
        size = min(self.batch_size, count)
        for _ in range(self.iterations):
            # A round in a thread of the loop's interpreter hands the lock
            # back every step: a sample waiting for it then waits one SGD
            # step, not the interpreter's switch interval.
            time.sleep(0)
            yield rng.choice(count, size=size, replace=False)


def loss_and_gradient(network, params, K, states, labels, output_gradient=False):
    """L = mean over the points of ||Kᵀ φ(x) − label||² and dL/dparams.

    Args:
        network: The built-in MLP, a :class:`FeatureNetwork`.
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
    """Mean over the points of ||Kᵀ φ(x) − label||² (float).

    Args:
        network: The built-in MLP, a
            :class:`~drake_deepmpc.learning.features.FeatureNetwork`.
        params: Its flat parameters.
        K: The output layer (p, m).
        states: The points' states (p̄, n).
        labels: Their labels (p̄, m).
    """
    return loss_and_gradient(network, params, K, states, labels)[0]


def train_hidden_layers(network, params, K, states, labels, settings):
    """SGD on the hidden-layer parameters of the built-in MLP (Algorithm 3,
    T_k): the output layer frozen at K = K_{T_k}, one plain SGD step on mean
    ||Kᵀ φ(x) − label||² per minibatch of ``settings``
    (:class:`TrainingSettings`).

    Args:
        network: The built-in MLP, a
            :class:`~drake_deepmpc.learning.features.FeatureNetwork`.
        params: Its flat parameters to start from.
        K: The frozen output layer K_{T_k} (p, m).
        states: The stored states (p̄, n).
        labels: Their labels (p̄, m).
        settings: The round's :class:`TrainingSettings`.

    Returns:
        The trained parameters as a new float64 array.
    """
    weights = np.array(params, dtype=float)
    states, labels = np.asarray(states, float), np.asarray(labels, float)
    K = np.asarray(K, dtype=float)
    for batch in settings.minibatches(states.shape[0]):
        _, gradient = loss_and_gradient(
            network, weights, K, states[batch], labels[batch]
        )
        weights -= settings.learning_rate * gradient
    return weights


def train_jointly(network, params, K, states, labels, settings, project):
    """SGD on the built-in MLP's hidden layers and the output layer together
    (``learning.training_target: joint``): the minibatches and loss of
    :func:`train_hidden_layers`, but K starts at K_{T_k}, moves too, and is
    projected onto the output layer's set (``project``, e.g.
    :meth:`Projection.project`) after every step, so that the K handed to
    the main loop keeps ||u^a||_inf within the projection's bound.

    Args:
        network, params, K, states, labels, settings: As for
            :func:`train_hidden_layers` (K is where the output layer starts).
        project: The output layer's projection, K → K.

    Returns:
        (params, K): new float64 arrays.
    """
    weights = np.array(params, dtype=float)
    K = np.array(K, dtype=float)
    states, labels = np.asarray(states, float), np.asarray(labels, float)
    rate = settings.learning_rate
    for batch in settings.minibatches(states.shape[0]):
        _, gradient, K_gradient = loss_and_gradient(
            network, weights, K, states[batch], labels[batch], output_gradient=True
        )
        weights -= rate * gradient
        K = project(K - rate * K_gradient)[0]
    return weights, K


def training_round(network, params, K, states, labels, settings, projection=None):
    """One round of Algorithm 3's second network, a pure function of
    picklable arguments (a worker process runs it as it is): the feature
    map's :meth:`~drake_deepmpc.learning.feature_map.FeatureMap.train` with
    K frozen or, given the output layer's ``projection`` (``training_target:
    joint``), trained too (the result is then the parameters followed by K
    row by row). A round that raises returns NaN, which the trainer rejects.

    Args:
        network: The feature map (a
            :class:`~drake_deepmpc.learning.feature_map.FeatureMap`).
        params: Its flat parameters to start from.
        K: The output layer K_{T_k} (p, m).
        states: The stored states (p̄, n).
        labels: Their labels (p̄, m).
        settings: The round's :class:`TrainingSettings`.
        projection: The output layer's
            :class:`~drake_deepmpc.learning.adaptation.Projection`, or None to
            freeze K.
    """
    try:
        project = None if projection is None else projection.project
        params, K = network.train(params, K, states, labels, settings, project)
        return params if projection is None else np.concatenate([params, K.ravel()])
    except (RuntimeError, ValueError, FloatingPointError):
        size = np.size(params) + (0 if projection is None else np.size(K))
        return np.full(size, np.nan)


def timed_training_round(*args):
    """(:func:`training_round`'s result, its wall time [s])."""
    start = time.perf_counter()
    return training_round(*args), time.perf_counter() - start


def worker_ready(network=None):
    """What a new training process runs first (importing this module), and
    what shows that a feature map reaches it: one round of one step on it,
    so that the first real round pays no import (torch's optimizers load
    their machinery at the first step). Returns True.

    Args:
        network: A feature map to train one step, or None.
    """
    if network is not None:
        n, p = network.num_states, network.num_features
        settings = TrainingSettings(1, 1, 0.0, 0)
        params = network.initial_parameters(0)
        network.train(
            params, np.zeros((p, 1)), np.zeros((1, n)), np.zeros((1, 1)), settings
        )
    return True
