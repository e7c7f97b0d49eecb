"""The replay buffer of Deep MPC, with singular-value-maximizing selection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue

from drake_deepmpc.learning.experience_selection import (
    best_replacement,
    is_novel,
    rank_margin,
)
from drake_deepmpc.numerics import all_finite
from drake_deepmpc.systems.adaptive_output_layer import HiddenParameters
from drake_deepmpc.systems.context_scratch import declare_context_scratch
from drake_deepmpc.systems.sampled_system import SampledSystem


@dataclass
class BufferContents:
    """The recorded pairs: ``states`` (count, n) and ``labels`` (count, m)."""

    states: np.ndarray
    labels: np.ndarray
    last: np.ndarray | None  # x of the last recorded point


def _same(states):
    return states


def record(
    contents: BufferContents, x, label, capacity, threshold, features=None
) -> BufferContents:
    """Offers (x_t, label_t) to the buffer; returns the new contents.

    Non-finite pairs are never recorded. Each point's data-matrix column z is
    its state x, or with ``features`` (a function from a (k, n) array of
    states to their (k, d) columns, e.g. φ_j row by row) its image: the
    stored points' columns are computed afresh, so that replaced hidden
    layers are judged by their own features. The point is recorded when
    novel (||z − z_last||²/||z|| >= ε, z_last the column of the last
    recorded point): into a free slot while count < p̄, else into the slot
    that most increases the minimum singular value of the data matrix
    [z_1 … z_p̄]; it is dropped when no slot does. The buffer holds x either
    way.

    Args:
        contents: The buffer's :class:`BufferContents` before the offer.
        x: The offered state.
        label: Its label.
        capacity: p̄, the most points held.
        threshold: ε, the novelty threshold.
        features: The columns z of a (k, n) array of states, or None for
            z = x.
    """
    x = np.asarray(x, dtype=float)
    label = np.asarray(label, dtype=float)
    if not (all_finite(x) and all_finite(label)):
        return contents
    columns = _same if features is None else features
    z = columns(x[None])[0]
    last = None if contents.last is None else columns(contents.last[None])[0]
    if not is_novel(z, last, threshold):
        return contents
    states, labels = contents.states, contents.labels
    if states.shape[0] < capacity:
        # One row each, as np.vstack makes of a scalar or a vector.
        return BufferContents(
            np.concatenate((states, np.reshape(x, (1, -1)))),
            np.concatenate((labels, np.reshape(label, (1, -1)))),
            x,
        )
    slot = best_replacement(columns(states), z)
    if slot is None:
        return contents
    states, labels = states.copy(), labels.copy()
    states[slot], labels[slot] = x, label
    return BufferContents(states, labels, x)


_NO_PARAMETERS = np.zeros(0)


class _LastValue:
    """The value of a pure function at its last arguments (arrays), kept
    until they change."""

    def __init__(self):
        self._arguments, self._value = None, None

    def of(self, function, *arguments):
        last = self._arguments
        if last is None or not all(map(np.array_equal, last, arguments)):
            self._arguments = tuple(np.array(a) for a in arguments)
            self._value = function(*arguments)
        return self._value


#: The ``buffer_diagnostics`` output port: ``count`` (points held),
#: ``sigma_min_states`` and ``sigma_min_features``, σ_d of the data matrix of
#: the held states x and of their features φ_j(x) under the hidden layers in
#: the loop (:func:`~drake_deepmpc.learning.experience_selection.rank_margin`:
#: 0 while fewer than d points; NaN for the features when
#: ``hidden_parameters`` is not connected).
BufferDiagnostics = namedview(
    "BufferDiagnostics", ["count", "sigma_min_states", "sigma_min_features"]
)


class ReplayBuffer(SampledSystem):
    """Stores labelled states for the feature trainer: with
    ``learning.labels: output`` (the paper) (x_t, −u^a_t), −u^a_t = K_tᵀ
    φ_j(x_t) the main network's output; with ``disturbance``
    (x_{t−1}, ĥ(x_{t−1})), the disturbance the update law measured.

    .. pydrake_system::

        name: ReplayBuffer
        input_ports:
        - state (labels output)
        - learning_control (labels output)
        - previous_state (labels disturbance)
        - disturbance_estimate (labels disturbance)
        - hidden_parameters (optional with selection state)
        output_ports:
        - replay_buffer
        - buffer_diagnostics

    Each sample offers the pair to :func:`record` (capacity p̄, novelty
    threshold ε), which selects on z = x (``learning.selection: state``) or
    on z = φ_j(x) (``features``), with the hidden layers of
    ``hidden_parameters`` (an abstract
    :class:`~drake_deepmpc.systems.adaptive_output_layer.HiddenParameters`:
    the trainer's offer, the features the main loop uses in that sample).
    ``replay_buffer`` is the abstract :class:`BufferContents`; it depends
    only on the stored points (no feedthrough). ``buffer_diagnostics`` is a
    :data:`BufferDiagnostics` [count, sigma_min_states, sigma_min_features]
    of the stored points; it depends on them and on ``hidden_parameters``
    only. The points are discrete state, updated with the main loop's: an
    unrestricted update would run before the discrete updates of the sample
    and, applied together with the trainer's, make Drake recompute the
    sample's outputs.

    Args:
        model: The :class:`ControlAffineModel` (for n and m).
        learning: The ``learning`` section (``buffer_capacity``,
            ``novelty_threshold``, ``selection``, ``labels``).
        network: The feature map φ the layer uses, a
            :class:`~drake_deepmpc.learning.feature_map.FeatureMap`.
    """

    def __init__(self, model, learning, network):
        super().__init__(model.time_step)
        self._n, self._m = n, m = model.num_states, model.num_inputs
        self.capacity = learning.buffer_capacity
        self.threshold = learning.novelty_threshold
        self.selection = learning.selection
        self.network = network
        self.declare_memory(count=1, has_last=1, last=n, slots=self.capacity * (n + m))
        if learning.labels == "disturbance":
            self._state_port = self.DeclareVectorInputPort("previous_state", n)
            self._label_port = self.DeclareVectorInputPort("disturbance_estimate", m)
            self._sign = 1.0
        else:
            self._state_port = self.DeclareVectorInputPort("state", n)
            self._label_port = self.DeclareVectorInputPort("learning_control", m)
            self._sign = -1.0
        self._params_port = self.DeclareAbstractInputPort(
            "hidden_parameters",
            AbstractValue.Make(
                HiddenParameters(0, np.zeros(self.network.num_parameters))
            ),
        )
        # The diagnostics' rank margins, each an SVD, at the last contents
        # and hidden layers: the points change in few samples once the buffer
        # is full, and Drake's cache recomputes at every sample's update.
        self._margins = declare_context_scratch(
            self, _LastValue, "the rank margins of the last states and features held"
        )
        # The step is the pairs held: no input reaches the outputs but the
        # hidden layers, which only the diagnostics read.
        self.declare_step("replay buffer contents")
        empty = BufferContents(np.zeros((0, n)), np.zeros((0, m)), None)
        self.DeclareAbstractOutputPort(
            "replay_buffer",
            lambda: AbstractValue.Make(empty),
            lambda context, output: output.set_value(self.eval_step(context)),
            prerequisites_of_calc={self.step_ticket()},
        )
        self.DeclareVectorOutputPort(
            "buffer_diagnostics",
            len(BufferDiagnostics.get_fields()),
            self._calc_diagnostics,
            prerequisites_of_calc={self.step_ticket(), self._params_port.ticket()},
        )

    def features(self, context):
        """φ row by row under the hidden layers on ``hidden_parameters``.

        Args:
            context: This system's Context.

        Returns:
            A function from a (k, n) array of states to their features.

        Raises:
            RuntimeError: if ``hidden_parameters`` is not connected.
        """
        if not self._params_port.HasValue(context):
            raise RuntimeError(
                f"the input port 'hidden_parameters' of {self.GetSystemPathname()} "
                "is not connected; learning.selection 'features' needs the hidden "
                "layers in the loop (the FeatureTrainer's hidden_parameters)"
            )
        params = self._params_port.Eval(context).params
        return lambda states: self.network.features_rows(params, states)

    def contents(self, context) -> BufferContents:
        """The :class:`BufferContents` held in ``context``.

        Args:
            context: This system's Context.
        """
        return self.eval_step(context)

    def set_contents(self, context, contents: BufferContents):
        """Stores ``contents`` in ``context`` (e.g. a saved buffer's).

        Args:
            context: This system's Context, written.
            contents: The :class:`BufferContents` stored.
        """
        self.set_memory(context, **self._groups(contents))

    def _groups(self, contents):
        count, n = contents.states.shape[0], self._n
        slots = np.zeros((self.capacity, n + self._m))
        slots[:count, :n], slots[:count, n:] = contents.states, contents.labels
        has_last = contents.last is not None
        return {
            "count": float(count),
            "has_last": float(has_last),
            "last": contents.last if has_last else np.zeros(self._n),
            "slots": slots.ravel(),
        }

    def calc_step(self, context, memory):
        # The step is the pairs held.
        count = int(memory.count[0])
        slots = memory.slots.reshape(self.capacity, self._n + self._m)[:count]
        last = memory.last if memory.has_last[0] else None
        return BufferContents(slots[:, : self._n], slots[:, self._n :], last)

    def update_memory(self, context, step, memory):
        contents = record(
            step,
            self._state_port.Eval(context),
            self._sign * self._label_port.Eval(context),
            self.capacity,
            self.threshold,
            self.features(context) if self.selection == "features" else None,
        )
        if contents is not step:  # a pair recorded
            for name, value in self._groups(contents).items():
                setattr(memory, name, value)

    def _calc_diagnostics(self, context, output):
        states = self.eval_step(context).states
        # No parameters (an empty vector) when hidden_parameters is not
        # connected: then no features either.
        params = _NO_PARAMETERS
        if self._params_port.HasValue(context):
            params = self._params_port.Eval(context).params
        margins = self._margins(context).of(self._rank_margins, states, params)
        # In BufferDiagnostics' field order.
        output.SetFromVector([states.shape[0], *margins])

    def _rank_margins(self, states, params):
        """(σ_d of the states, σ_d of their features, NaN without ``params``)."""
        if not params.size:
            return rank_margin(states), np.nan
        features = self.network.features_rows(params, states)
        return rank_margin(states), rank_margin(features)
