"""Any ``torch.nn.Module`` as Deep MPC's feature map, trained by autograd.

The module maps a batch of states, a (B, n) float64 tensor, to its hidden
features, (B, n_2); the map adds the constant feature φ[0] = 1. Its
parameters are not the module's: they are a flat float64 vector held in the
Contexts, laid out as ``module.named_parameters()`` in order, each tensor
row-major, and ``torch.func.functional_call`` evaluates the module with
them. The module's buffers (e.g. a fixed random projection) are constants
of the map.
"""

from __future__ import annotations

import copy
import threading

import numpy as np
import torch


def _fail(what, expected):
    raise ValueError(f"network {what}; expected {expected}")


class TorchFeatureMap:
    """φ(x) = [1; module(x)] of a user's module (see the module doc).

    The module is evaluated in eval mode (dropout off, batch norms on their
    running statistics), so φ is a function of x and the parameters alone.
    Its own parameters are φ_0's (a pretrained module keeps its weights); it
    is copied, never called itself. ``torch.func.functional_call`` swaps the
    parameters into the module it calls for the duration of the call, so
    each thread (the Simulator's, a second Context's, the training worker's)
    calls its own copy.

    Args:
        module: A ``torch.nn.Module`` with float64 parameters, mapping a
            (B, n) float64 tensor to a (B, n_2) one.
        num_states: n.

    Raises:
        ValueError: naming ``network`` if the module does not fit.
    """

    def __init__(self, module, num_states):
        if not isinstance(module, torch.nn.Module):
            _fail(f"is a {type(module).__name__}", "a torch.nn.Module or a FeatureMap")
        self.num_states = int(num_states)
        self._module = copy.deepcopy(module).eval()
        named = list(self._module.named_parameters())
        if not named:
            _fail("has no parameters", "a module with trainable parameters")
        for name, tensor in [*named, *self._module.named_buffers()]:
            if tensor.is_floating_point() and tensor.dtype != torch.float64:
                _fail(f"tensor {name} is {tensor.dtype}", "float64 (module.double())")
        self._names = [name for name, _ in named]
        self._shapes = [tuple(p.shape) for _, p in named]
        self._sizes = [p.numel() for _, p in named]
        self._initial = np.concatenate([p.detach().numpy().ravel() for _, p in named])
        if not np.all(np.isfinite(self._initial)):
            _fail("has parameters that are not finite", "finite parameters")
        self.num_parameters = self._initial.size
        self._local = threading.local()
        self.num_features = self._probe() + 1

    def _probe(self):
        try:
            with torch.no_grad():
                out = self._call(
                    torch.from_numpy(self._initial),
                    torch.zeros(2, self.num_states, dtype=torch.float64),
                )
        except (RuntimeError, TypeError, ValueError) as error:
            _fail(
                f"cannot evaluate a (2, {self.num_states}) float64 batch ({error})",
                f"a module of inputs of size n = {self.num_states}",
            )
        if not isinstance(out, torch.Tensor) or out.ndim != 2 or out.shape[0] != 2:
            shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out)
            _fail(f"maps a (2, {self.num_states}) batch to {shape}", "(2, n_2)")
        if out.dtype != torch.float64:
            _fail(f"outputs {out.dtype}", "float64")
        if out.shape[1] < 1:
            _fail("outputs no features", "n_2 >= 1")
        return out.shape[1]

    def __getstate__(self):
        # A worker process gets the module, not this thread's copies.
        state = self.__dict__.copy()
        del state["_local"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._local = threading.local()

    def _thread_module(self):
        module = getattr(self._local, "module", None)
        if module is None:
            module = self._local.module = copy.deepcopy(self._module)
        return module

    def _call(self, flat, X):
        pieces = torch.split(flat, self._sizes)
        tensors = {
            name: piece.view(shape)
            for name, piece, shape in zip(self._names, pieces, self._shapes)
        }
        return torch.func.functional_call(self._thread_module(), tensors, (X,))

    def initial_parameters(self, seed=None) -> np.ndarray:
        """The module's own parameters, flat (``seed`` is not used: a module
        is seeded when it is made, see
        :func:`~drake_deepmpc.learning.feature_map.make_feature_map`).

        Args:
            seed: Unused.
        """
        return self._initial.copy()

    def features_rows(self, params, X) -> np.ndarray:
        """φ for each row of a (K, n) X: a (K, n_2+1) array.

        Args:
            params: The module's flat parameters.
            X: States, one per row (K, n).
        """
        X = np.asarray(X, dtype=float).reshape(-1, self.num_states)
        with torch.no_grad():
            H = self._call(torch.tensor(params, dtype=torch.float64), torch.tensor(X))
        return np.hstack([np.ones((X.shape[0], 1)), H.numpy()])

    def features(self, params, x) -> np.ndarray:
        """φ(x) for one state: an (n_2+1,) array with φ[0] = 1.

        Args:
            params: The module's flat parameters.
            x: The state, an n-vector.
        """
        return self.features_rows(params, x)[0]

    def train(self, params, K, states, labels, settings, project=None):
        """The round of :meth:`FeatureMap.train
        <drake_deepmpc.learning.feature_map.FeatureMap.train>` with torch's
        autograd and ``torch.optim.<settings.optimizer>`` (default SGD: the
        paper's plain step).

        The round trains this thread's copy of the module in place, not
        through ``functional_call``, whose re-parametrization every step
        costs more than the step; evaluation always passes every parameter,
        so what the copy holds afterwards changes no φ.

        Args:
            params, K, states, labels, settings, project: As for
                :meth:`FeatureMap.train
                <drake_deepmpc.learning.feature_map.FeatureMap.train>`.
        """
        module = self._thread_module()
        weights = list(module.parameters())
        torch.nn.utils.vector_to_parameters(
            torch.tensor(params, dtype=torch.float64), weights
        )
        output = torch.tensor(K, dtype=torch.float64, requires_grad=project is not None)
        X, Y = torch.tensor(states, dtype=torch.float64), torch.tensor(labels)
        variables = [*weights, output] if project is not None else weights
        optimizer = getattr(torch.optim, settings.optimizer)(
            variables, lr=settings.learning_rate, **settings.optimizer_options
        )
        for batch in settings.minibatches(X.shape[0]):
            optimizer.zero_grad()
            error = output[0] + module(X[batch]) @ output[1:] - Y[batch]
            (torch.sum(error**2) / len(batch)).backward()
            optimizer.step()
            if project is not None:
                with torch.no_grad():
                    output.copy_(torch.from_numpy(project(output.detach().numpy())[0]))
        trained = torch.nn.utils.parameters_to_vector(weights).detach().numpy()
        return trained.copy(), output.detach().numpy().copy()

    def check_optimizer(self, name, options):
        """ValueError naming ``learning.optimizer`` (or its options) unless
        ``torch.optim.<name>(..., **options)`` can be made.

        Args:
            name: ``learning.optimizer``, a ``torch.optim`` optimizer's name.
            options: ``learning.optimizer_options``, its keyword arguments.

        Raises:
            ValueError: naming ``learning.optimizer`` when ``name`` is not an
                optimizer, or ``learning.optimizer_options`` when it rejects them.
        """
        kind = getattr(torch.optim, str(name), None)
        if not (isinstance(kind, type) and issubclass(kind, torch.optim.Optimizer)):
            raise ValueError(
                f"learning.optimizer={name!r} is invalid; allowed: the name of a "
                "torch.optim optimizer, e.g. 'SGD' (the paper's), 'Adam'"
            )
        weight = torch.zeros(1, requires_grad=True)
        try:
            optimizer = kind([weight], lr=1.0, **dict(options))
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"learning.optimizer_options={dict(options)!r} is invalid for "
                f"torch.optim.{name} ({error})"
            ) from None
        # torch imports its optimizers' machinery at the first step (≈ 2.5
        # s): now, not in the first training round, which would overrun.
        weight.sum().backward()
        optimizer.step()

    def signature(self) -> str:
        """The architecture, as a checkpoint records it."""
        kind = type(self._module)
        layout = ", ".join(f"{n} {list(s)}" for n, s in zip(self._names, self._shapes))
        buffers = ", ".join(
            f"{n} {list(b.shape)}" for n, b in self._module.named_buffers()
        )
        return (
            f"{kind.__module__}.{kind.__qualname__}(n={self.num_states}; "
            f"parameters {layout}; buffers [{buffers}])"
        )

    def state_dict(self, params) -> dict:
        """The module's state_dict arrays at ``params`` (numpy), as a
        checkpoint stores them.

        Args:
            params: The module's flat parameters.
        """
        pieces = np.split(np.asarray(params, dtype=float), np.cumsum(self._sizes)[:-1])
        arrays = {
            name: piece.reshape(shape)
            for name, piece, shape in zip(self._names, pieces, self._shapes)
        }
        for name, buffer in self._module.named_buffers():
            arrays[name] = buffer.numpy().copy()
        return arrays

    def parameters_from_state_dict(self, arrays, source) -> np.ndarray:
        """``params`` of a :meth:`state_dict`; ValueError naming ``source``
        if the arrays are not this network's.

        Args:
            arrays: The named arrays, as :meth:`state_dict` gives them.
            source: What the error names as their origin, e.g. a checkpoint's path.

        Raises:
            ValueError: naming ``source`` when the tensors' names or shapes, or the
                buffers' values, are not this module's.
        """
        expected = self.state_dict(self._initial)
        if set(arrays) != set(expected):
            raise ValueError(
                f"{source}: its network has the tensors {sorted(arrays)}; this "
                f"controller's network has {sorted(expected)}"
            )
        for name, value in expected.items():
            if arrays[name].shape != value.shape:
                raise ValueError(
                    f"{source}: tensor {name} has shape {arrays[name].shape}; this "
                    f"controller's network expects {value.shape}"
                )
        for name, buffer in self._module.named_buffers():
            if not np.array_equal(arrays[name], buffer.numpy()):
                raise ValueError(
                    f"{source}: buffer {name} differs from this controller's "
                    "network's: it was saved from a network with other constants"
                )
        return np.concatenate([arrays[name].ravel() for name in self._names])
