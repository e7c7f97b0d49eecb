"""The feature network φ(x) = [1; tanh-layer output] of Deep MPC (§3, §6).

Hidden layers: ReLU, ReLU, …, then n_2 tanh units (the bounded activation the
projection bound of eq. (16) relies on). The linear output layer K is not part
of this module: the adaptive output layer keeps it, and u^a = −Kᵀφ(x).

The built-in :class:`~drake_deepmpc.learning.feature_map.FeatureMap`, the
default. It holds no weights: every method takes the flattened hidden-layer
parameters ``params`` (a state in some Context) and evaluates the layers
with them in numpy, whose per-call cost is a fifth of torch's on networks
this small (``make bench``). The tests hold it equal to its torch twin
(:meth:`FeatureNetwork.torch_module` in a
:class:`~drake_deepmpc.learning.torch_feature_map.TorchFeatureMap`).
"""

from __future__ import annotations

import numpy as np

from drake_deepmpc.learning.training import train_hidden_layers, train_jointly


def _torch_uniform(engine, size):
    """``size`` doubles in [0, 1) as torch's CPU generator draws them: two
    32-bit MT19937 outputs make 64 bits, of which the low 53 are scaled."""
    raw = engine.randint(0, 2**32, size=2 * size, dtype=np.uint32).astype(np.uint64)
    bits = (raw[0::2] << np.uint64(32)) | raw[1::2]
    return (bits & np.uint64((1 << 53) - 1)).astype(np.float64) * 2.0**-53


class FeatureNetwork:
    """φ: R^n → R^{n_2+1} of hidden-layer parameters ``params``, a flat float64
    vector: for each layer its weights (row-major) then its biases.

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
        sizes = [num_states, *hidden_sizes]
        # (rows, columns) of each layer's weight matrix.
        self._layers = list(zip(sizes[1:], sizes[:-1]))
        self.num_states = num_states
        self.num_features = hidden_sizes[-1] + 1  # the constant 1 first
        self.num_parameters = sum(rows * cols + rows for rows, cols in self._layers)
        # Where each layer's weights and biases lie in ``params``: (weights
        # start, biases start, biases end, weight shape).
        self._slices = []
        k = 0
        for rows, cols in self._layers:
            biases = k + rows * cols
            self._slices.append((k, biases, biases + rows, (rows, cols)))
            k = biases + rows

    def initial_parameters(self, seed: int) -> np.ndarray:
        """The initial hidden-layer parameters from ``seed``, with the bounds
        of torch's default `nn.Linear` initialization: weights and biases
        uniform in ±1/sqrt(fan_in).

        The draws are torch's ``torch.rand(..., generator=torch.Generator()
        .manual_seed(seed), dtype=float64)``, bit for bit (the tests hold them
        equal), made with numpy's MT19937, the same engine, so that building
        a controller does not import torch.

        Args:
            seed: Seeds the draws.
        """
        engine = np.random.RandomState(int(seed))
        pieces = []
        for rows, cols in self._layers:
            bound = 1.0 / np.sqrt(cols)
            for size in (rows * cols, rows):
                pieces.append((2 * _torch_uniform(engine, size) - 1) * bound)
        return np.concatenate(pieces)

    def layers(self, params):
        """(W, b) of each hidden layer, as views of the flat ``params``.

        Args:
            params: The flat parameters.
        """
        return [
            (params[w:b].reshape(shape), params[b:end])
            for w, b, end, shape in self._slices
        ]

    def features(self, params, x) -> np.ndarray:
        """φ(x) for one state: an (n_2+1,) float64 array with φ[0] = 1.

        The main loop's hot path: the layers of :meth:`layers`, sliced in
        place.

        Args:
            params: The flat parameters of the hidden layers.
            x: The state, an n-vector.
        """
        h = np.asarray(x, dtype=float)
        params = np.asarray(params)
        # :meth:`layers`' views, sliced in place: no list of them per call.
        *relu_layers, (w, b, end, shape) = self._slices
        for w_i, b_i, end_i, shape_i in relu_layers:
            h = np.maximum(
                params[w_i:b_i].reshape(shape_i) @ h + params[b_i:end_i], 0.0
            )
        phi = np.empty(self.num_features)
        phi[0] = 1.0
        np.tanh(params[w:b].reshape(shape) @ h + params[b:end], out=phi[1:])
        return phi

    def features_rows(self, params, X) -> np.ndarray:
        """φ for each row of a (K, n) X with numpy, all rows in one pass: a
        (K, n_2+1) array, :meth:`features` row by row up to rounding. The
        replay buffer evaluates it on its p̄ stored states every sample (its
        diagnostics, and its selection on φ), where a loop over the rows
        costs about 25 times as much.

        Args:
            params: The flat parameters of the hidden layers.
            X: States, one per row (K, n).
        """
        H = np.asarray(X, dtype=float).reshape(-1, self.num_states)
        params = np.asarray(params)
        # :meth:`features`' slices of the layers, one pass over all the rows.
        *relu_layers, (w, b, end, shape) = self._slices
        for w_i, b_i, end_i, shape_i in relu_layers:
            W = params[w_i:b_i].reshape(shape_i)
            H = np.maximum(H @ W.T + params[b_i:end_i], 0.0)
        features = np.empty((H.shape[0], self.num_features))
        features[:, 0] = 1.0
        features[:, 1:] = np.tanh(H @ params[w:b].reshape(shape).T + params[b:end])
        return features

    def train(self, params, K, states, labels, settings, project=None):
        """The round of :meth:`FeatureMap.train
        <drake_deepmpc.learning.feature_map.FeatureMap.train>`: plain SGD
        with the gradient written out in numpy
        (:mod:`~drake_deepmpc.learning.training`).

        Args:
            params, K, states, labels, settings, project: As for
                :meth:`FeatureMap.train
                <drake_deepmpc.learning.feature_map.FeatureMap.train>`.
        """
        if project is None:
            params = train_hidden_layers(self, params, K, states, labels, settings)
            return params, np.array(K, dtype=float)
        return train_jointly(self, params, K, states, labels, settings, project)

    def check_optimizer(self, name, options):
        """The built-in MLP trains with the paper's SGD only.

        Args:
            name: ``learning.optimizer``.
            options: ``learning.optimizer_options``.

        Raises:
            ValueError: naming ``learning.optimizer`` unless it is "SGD" without
                options.
        """
        if name != "SGD" or options:
            raise ValueError(
                f"learning.optimizer={name!r} with options {dict(options)!r} is "
                "invalid for the built-in MLP; allowed: 'SGD' without options "
                "(a torch network, learning.network or network=, trains with any "
                "torch.optim optimizer)"
            )

    def torch_module(self, params=None):
        """The MLP's torch twin, ``nn.Sequential`` of Linear and ReLU layers
        then Linear and Tanh, float64, with ``params`` as its weights (None:
        torch's own initialization): its flat parameters are this network's
        (``TorchFeatureMap(network.torch_module(params), n)`` gives the same
        φ).

        Args:
            params: The flat parameters, or None.
        """
        import torch
        from torch import nn

        layers = []
        for i, (rows, cols) in enumerate(self._layers):
            last = i == len(self._layers) - 1
            layers += [nn.Linear(cols, rows), nn.Tanh() if last else nn.ReLU()]
        module = nn.Sequential(*layers).double()
        if params is not None:
            torch.nn.utils.vector_to_parameters(
                torch.tensor(params, dtype=torch.float64), module.parameters()
            )
        return module

    def signature(self) -> str:
        """The architecture, as a checkpoint records it."""
        sizes = [rows for rows, _ in self._layers]
        return f"FeatureNetwork(n={self.num_states}, hidden_sizes={sizes})"

    def state_dict(self, params) -> dict:
        """The arrays of :meth:`torch_module`'s state_dict at ``params``.

        Args:
            params: The flat parameters.
        """
        arrays = {}
        for i, (W, b) in enumerate(self.layers(np.asarray(params, dtype=float))):
            arrays[f"{2 * i}.weight"], arrays[f"{2 * i}.bias"] = W.copy(), b.copy()
        return arrays

    def parameters_from_state_dict(self, arrays, source) -> np.ndarray:
        """``params`` of a :meth:`state_dict`; ValueError naming ``source``
        if the arrays are not this network's.

        Args:
            arrays: The named arrays, as :meth:`state_dict` gives them.
            source: What the error names as their origin, e.g. a checkpoint's path.

        Raises:
            ValueError: naming ``source`` when the tensors' names or shapes are not
                this network's.
        """
        expected = self.state_dict(np.zeros(self.num_parameters))
        shapes = {name: np.shape(value) for name, value in arrays.items()}
        if shapes != {name: value.shape for name, value in expected.items()}:
            raise ValueError(
                f"{source}: its network has the tensors {shapes}; this "
                f"controller's network is {self.signature()}"
            )
        return np.concatenate(
            [
                np.ravel(arrays[f"{2 * i}.{kind}"])
                for i in range(len(self._layers))
                for kind in ("weight", "bias")
            ]
        )
