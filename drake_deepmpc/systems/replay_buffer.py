"""The replay buffer of Deep MPC, with singular-value-maximizing selection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import LeafSystem

from drake_deepmpc.learning.experience_selection import best_replacement, is_novel


@dataclass
class BufferContents:
    """The recorded pairs: ``states`` (count, n) and ``labels`` (count, m)."""

    states: np.ndarray
    labels: np.ndarray
    last: np.ndarray | None  # z of the last recorded point


def record(contents: BufferContents, x, label, capacity, threshold) -> BufferContents:
    """Offers (x_t, label_t) to the buffer; returns the new contents.

    Non-finite pairs are never recorded. The point is recorded when novel
    (||z − z_last||²/||z|| >= ε, z = x_t): into a free slot while count < p̄,
    else into the slot that most increases the minimum singular value of the
    data matrix [z_1 … z_p̄]; it is dropped when no slot does.
    """
    z = np.asarray(x, dtype=float)
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(label))):
        return contents
    if not is_novel(z, contents.last, threshold):
        return contents
    states, labels = contents.states, contents.labels
    if states.shape[0] < capacity:
        return BufferContents(np.vstack([states, z]), np.vstack([labels, label]), z)
    slot = best_replacement(states, z)
    if slot is None:
        return contents
    states, labels = states.copy(), labels.copy()
    states[slot], labels[slot] = z, label
    return BufferContents(states, labels, z)


class ReplayBuffer(LeafSystem):
    """Stores (x_t, label_t), label_t = −u^a_t = K_tᵀ φ_j(x_t), the main
    network's output, for the feature trainer.

    .. pydrake_system::

        name: ReplayBuffer
        input_ports:
        - state
        - learning_control
        output_ports:
        - replay_buffer

    Each sample offers the pair to :func:`record` (capacity p̄, novelty
    threshold ε). ``replay_buffer`` = [count, x_1, label_1, …, x_p̄,
    label_p̄] (unused slots zero) depends only on the stored points: no
    feedthrough.

    Args:
        model: The :class:`ControlAffineModel` (for n and m).
        config: A :class:`ControllerConfig` (``learning.buffer_capacity``,
            ``learning.novelty_threshold``).
    """

    def __init__(self, model, config):
        super().__init__()
        self._n, self._m = model.num_states, model.num_inputs
        self.capacity = config.learning.buffer_capacity
        self.threshold = config.learning.novelty_threshold
        width = self._n + self._m
        # [count, has last, z_last (n), slots (p̄ · (n + m))]
        self._data = self.DeclareDiscreteState(2 + self._n + self.capacity * width)
        self.DeclarePeriodicDiscreteUpdateEvent(model.time_step, 0.0, self._update)
        self._state_port = self.DeclareVectorInputPort("state", self._n)
        self._ua_port = self.DeclareVectorInputPort("learning_control", self._m)
        self.DeclareVectorOutputPort(
            "replay_buffer",
            1 + self.capacity * width,
            self._calc_output,
            prerequisites_of_calc={self.xd_ticket()},
        )

    def contents(self, context) -> BufferContents:
        """The pairs held in ``context``."""
        return unpack_buffer(
            context.get_discrete_state(self._data).CopyToVector(), self._n, self._m
        )

    def set_contents(self, context, contents: BufferContents):
        """Stores ``contents`` in ``context`` (e.g. a saved buffer)."""
        context.SetDiscreteState(self._data, self._pack(contents))

    def _update(self, context, discrete_state):
        label = -self._ua_port.Eval(context)
        contents = record(
            self.contents(context),
            self._state_port.Eval(context),
            label,
            self.capacity,
            self.threshold,
        )
        discrete_state.get_mutable_vector(self._data).SetFromVector(
            self._pack(contents)
        )

    def _pack(self, contents):
        count = contents.states.shape[0]
        slots = np.zeros((self.capacity, self._n + self._m))
        slots[:count] = np.hstack([contents.states, contents.labels])
        has_last = contents.last is not None
        last = contents.last if has_last else np.zeros(self._n)
        return np.concatenate([[count, float(has_last)], last, slots.ravel()])

    def _calc_output(self, context, output):
        data = context.get_discrete_state(self._data).CopyToVector()
        output.SetFromVector(np.concatenate([data[:1], data[2 + self._n :]]))


def unpack_buffer(data, n, m):
    """:class:`BufferContents` from the buffer's state vector."""
    count = int(data[0])
    last = data[2 : 2 + n].copy() if data[1] else None
    slots = data[2 + n :].reshape(-1, n + m)[:count]
    return BufferContents(slots[:, :n].copy(), slots[:, n:].copy(), last)


def buffer_pairs(port_value, n, m):
    """(states, labels) from a ``replay_buffer`` output value."""
    count = int(port_value[0])
    slots = np.asarray(port_value[1:]).reshape(-1, n + m)[:count]
    return slots[:, :n], slots[:, n:]
