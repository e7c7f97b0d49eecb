"""Supervised training of the hidden layers with the output layer frozen."""

from __future__ import annotations

import numpy as np
import torch


def feature_loss(network, params, K, states, labels):
    """Mean over the points of ||Kᵀ φ(x) − label||² (float)."""
    with torch.no_grad():
        return float(_loss(network, _tensor(params), K, states, labels))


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
    count = states.shape[0]
    if count == 0:
        return np.array(params, dtype=float)
    X, Y, K = _tensor(states), _tensor(labels), _tensor(K)
    weights = torch.tensor(params, dtype=torch.float64, requires_grad=True)
    optimizer = torch.optim.SGD([weights], lr=learning_rate)
    size = min(batch_size, count)
    for _ in range(iterations):
        batch = torch.as_tensor(rng.choice(count, size=size, replace=False))
        optimizer.zero_grad()
        _loss(network, weights, K, X[batch], Y[batch]).backward()
        optimizer.step()
    return weights.detach().numpy().copy()


def _loss(network, params, K, X, Y):
    phi = network.features_torch(params, _tensor(X))
    return torch.mean(torch.sum((phi @ _tensor(K) - _tensor(Y)) ** 2, dim=1))


def _tensor(a):
    return a if torch.is_tensor(a) else torch.as_tensor(np.asarray(a, dtype=float))
