"""The feature map φ of Deep MPC: what the output layer, the replay buffer and
the trainer need of a network, and the one place a network is made.

A feature map holds no weights that change: its hidden-layer parameters are
a flat float64 vector that lives in the Contexts (the layer's memory, the
trainer's state, the buffer's input), and every method takes them as an
argument. Two implementations: the built-in MLP
(:class:`~drake_deepmpc.learning.features.FeatureNetwork`, numpy, the
default) and :class:`~drake_deepmpc.learning.torch_feature_map.TorchFeatureMap`
for any ``torch.nn.Module``. Nothing outside ``learning/`` knows a network's
layout.
"""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np

from drake_deepmpc.learning.features import FeatureNetwork


class FeatureMap(Protocol):
    """φ_j: R^n → R^p, φ[0] = 1, of hidden-layer parameters ``params``.

    The output layer bounds u^a (eqs. (15)–(16), or the ℓ1 projection) on
    the assumption ``|φ_k| <= 1``: end the network in tanh, sin or cos. The
    layer clips u^a at the projection's bound should a feature exceed it.
    """

    num_states: int  # n
    num_features: int  # p = n_2 + 1, the constant 1 included
    num_parameters: int  # the size of ``params``

    def initial_parameters(self, seed: int) -> np.ndarray:
        """The parameters of φ_0.

        Args:
            seed: Seeds the draw of the initial parameters.
        """

    def features(self, params, x) -> np.ndarray:
        """φ(x) for one state: a (p,) array with φ[0] = 1.

        Args:
            params: The flat parameters of the hidden layers.
            x: The state, an n-vector.
        """

    def features_rows(self, params, X) -> np.ndarray:
        """φ for each row of a (K, n) X: a (K, p) array.

        Args:
            params: The flat parameters of the hidden layers.
            X: States, one per row (K, n).
        """

    def train(self, params, K, states, labels, settings, project=None):
        """One training round: minimize the mean of ||Kᵀφ(x) − label||² over
        ``settings.minibatches`` (a
        :class:`~drake_deepmpc.learning.training.TrainingSettings`); K
        frozen, or with ``project`` (the output layer's projection, K → K)
        trained too and projected every step.

        Args:
            params: The flat parameters to start from.
            K: The output layer K_{T_k} (p, m).
            states: The stored states, one per row (p̄, n).
            labels: Their labels, one per row (p̄, m).
            settings: The round's
                :class:`~drake_deepmpc.learning.training.TrainingSettings`.
            project: The output layer's projection (K → K), or None to freeze K.

        Returns:
            (params, K): new float64 arrays.
        """

    def check_optimizer(self, name, options):
        """ValueError naming ``learning.optimizer`` unless it can train this map.

        Args:
            name: ``learning.optimizer``, a ``torch.optim`` optimizer's name.
            options: ``learning.optimizer_options``, its keyword arguments.

        Raises:
            ValueError: naming ``learning.optimizer`` or its options.
        """

    def signature(self) -> str:
        """The architecture, as a checkpoint records it."""

    def state_dict(self, params) -> dict:
        """Named arrays of the network at ``params`` (a torch state_dict's
        names), as a checkpoint stores them.

        Args:
            params: The flat parameters.
        """

    def parameters_from_state_dict(self, arrays, source) -> np.ndarray:
        """``params`` of a :meth:`state_dict`; ValueError naming ``source``
        if the arrays are not this network's.

        Args:
            arrays: The named arrays, as :meth:`state_dict` gives them.
            source: What the error names as their origin, e.g. a checkpoint's path.

        Raises:
            ValueError: naming ``source`` when the arrays are not this network's.
        """


def load_factory(path):
    """The callable at ``path``, "package.module:name".

    Args:
        path: "package.module:name", as ``learning.network`` gives it.

    Raises:
        ValueError: naming ``learning.network`` when nothing callable is there.
    """
    module_name, _, name = path.partition(":")
    try:
        factory = getattr(importlib.import_module(module_name), name)
    except (ImportError, AttributeError, ValueError) as error:
        raise ValueError(
            f"learning.network={path!r} is invalid ({error}); allowed: "
            "'package.module:factory', a function of num_states returning a "
            "torch.nn.Module"
        ) from None
    if not callable(factory):
        raise ValueError(f"learning.network={path!r} is not callable")
    return factory


def make_feature_map(learning, num_states, network=None) -> FeatureMap:
    """The feature map of a controller: ``network`` (a :class:`FeatureMap`
    or a ``torch.nn.Module``), else the module ``learning.network``'s factory
    makes (called with torch's RNG seeded by ``learning.seed``), else the
    built-in MLP of ``learning.hidden_sizes``; checked against n and
    ``learning.optimizer``.

    Args:
        learning: The controller's
            :class:`~drake_deepmpc.config.LearningConfig`.
        num_states: n, the model's number of states.
        network: A :class:`FeatureMap` or a ``torch.nn.Module`` of (..., n)
            float64 states, or None.

    Raises:
        ValueError: naming ``network`` (or the field) if it does not fit.
    """
    if network is not None and learning.network:
        raise ValueError(
            f"network is given twice: as an argument and as "
            f"learning.network={learning.network!r}; allowed: one of them"
        )
    if network is None and learning.network:
        network = _module_from_factory(learning, num_states)
    if network is None:
        network = FeatureNetwork(num_states, learning.hidden_sizes)
    elif not hasattr(network, "features_rows"):
        from drake_deepmpc.learning.torch_feature_map import TorchFeatureMap

        network = TorchFeatureMap(network, num_states)
    if network.num_states != num_states:
        raise ValueError(
            f"network takes states of size {network.num_states}; allowed: the "
            f"model's n = {num_states}"
        )
    network.check_optimizer(learning.optimizer, learning.optimizer_options)
    return network


def _module_from_factory(learning, num_states):
    import torch

    factory = load_factory(learning.network)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(learning.seed)
        return factory(num_states)
