"""The feature network φ(x) = [1; tanh-layer output] of Deep MPC (§3, §6).

Hidden layers: ReLU, ReLU, …, then n_2 tanh units (the bounded activation the
projection bound of eq. (16) relies on). The linear output layer K is not part
of this module: the adaptive output layer keeps it, and u^a = −Kᵀφ(x).

The module's weights are never stored on it between calls: every function here
takes the flattened hidden-layer parameters ``theta`` (a state in some
Context) and evaluates the network with ``torch.func.functional_call``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.func import functional_call


class FeatureNetwork:
    """φ_θ: R^n → R^{n_2+1}, with θ a flat float64 vector.

    Args:
        num_states: n, the input size.
        hidden_sizes: Sizes of the hidden layers; the last one, n_2, has tanh
            activations and the others ReLU (the paper: [8, 12, 4]).
    """

    def __init__(self, num_states, hidden_sizes=(8, 12, 4)):
        if len(hidden_sizes) < 1 or min(hidden_sizes) < 1:
            raise ValueError(
                f"hidden_sizes={list(hidden_sizes)} is invalid; allowed: a "
                "non-empty list of positive layer sizes"
            )
        layers = []
        sizes = [num_states, *hidden_sizes]
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b, dtype=torch.float64))
            last = i == len(hidden_sizes) - 1
            layers.append(nn.Tanh() if last else nn.ReLU())
        self.module = nn.Sequential(*layers)
        self.num_states = num_states
        self.num_features = hidden_sizes[-1] + 1  # the constant 1 first
        self._names = [name for name, _ in self.module.named_parameters()]
        self._shapes = [p.shape for _, p in self.module.named_parameters()]
        self._sizes = [int(np.prod(s)) for s in self._shapes]
        self.num_parameters = sum(self._sizes)

    def initial_parameters(self, seed: int) -> np.ndarray:
        """θ_0 from ``seed``, with the bounds of torch's default `nn.Linear`
        initialization: weights and biases uniform in ±1/sqrt(fan_in)."""
        generator = torch.Generator().manual_seed(int(seed))
        pieces = []
        for layer in self.module:
            if isinstance(layer, nn.Linear):
                bound = 1.0 / np.sqrt(layer.in_features)
                for p in (layer.weight, layer.bias):
                    u = torch.rand(p.shape, generator=generator, dtype=torch.float64)
                    pieces.append(((2 * u - 1) * bound).reshape(-1))
        return torch.cat(pieces).numpy().copy()

    def parameters_dict(self, theta):
        """θ (numpy or torch) as the module's named parameters (torch)."""
        theta = torch.as_tensor(theta, dtype=torch.float64)
        out, k = {}, 0
        for name, shape, size in zip(self._names, self._shapes, self._sizes):
            out[name] = theta[k : k + size].reshape(shape)
            k += size
        return out

    def features_torch(self, params, X):
        """φ for a (K, n) tensor X with named parameters ``params``: (K, n_2+1)."""
        hidden = functional_call(self.module, params, (X,))
        return torch.cat([torch.ones(X.shape[0], 1, dtype=X.dtype), hidden], dim=1)

    def features(self, theta, x) -> np.ndarray:
        """φ_θ(x) for one state: an (n_2+1,) float64 array with φ[0] = 1.

        This is the main loop's hot path, so it evaluates the same layers with
        numpy (torch's per-operation overhead is ~10x the arithmetic here);
        the tests hold it equal to :meth:`features_batch` (torch).
        """
        h = np.asarray(x, dtype=float)
        k, layers = 0, len(self._shapes) // 2
        for i in range(layers):
            (rows, cols), size_w = self._shapes[2 * i], self._sizes[2 * i]
            W = theta[k : k + size_w].reshape(rows, cols)
            b = theta[k + size_w : k + size_w + rows]
            k += size_w + rows
            h = W @ h + b
            h = np.tanh(h) if i == layers - 1 else np.maximum(h, 0.0)
        return np.concatenate([[1.0], h])

    def features_batch(self, theta, X) -> np.ndarray:
        """φ_θ for each row of X: a (K, n_2+1) array."""
        with torch.no_grad():
            X = torch.as_tensor(np.asarray(X, dtype=float))
            return self.features_torch(self.parameters_dict(theta), X).numpy()
