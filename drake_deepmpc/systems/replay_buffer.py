"""The replay buffer of Deep MPC, with singular-value-maximizing selection."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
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


# The buffer's bookkeeping in its discrete state, beside z_last and the slots.
_Book = namedview("Book", ["count", "has_last"])


class ReplayBuffer(LeafSystem):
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
        output_ports:
        - replay_buffer

    Each sample offers the pair to :func:`record` (capacity p̄, novelty
    threshold ε). ``replay_buffer`` is the abstract :class:`BufferContents`;
    it depends only on the stored points (no feedthrough). The points are
    discrete state, updated with the main loop's: an unrestricted update
    would run before the discrete updates of the sample and, applied
    together with the trainer's, make Drake recompute the sample's outputs.

    Args:
        model: The :class:`ControlAffineModel` (for n and m).
        config: A :class:`ControllerConfig` (``learning.buffer_capacity``,
            ``learning.novelty_threshold``).
    """

    def __init__(self, model, config):
        super().__init__()
        self._n, self._m = n, m = model.num_states, model.num_inputs
        self.capacity = config.learning.buffer_capacity
        self.threshold = config.learning.novelty_threshold
        self._book = self.DeclareDiscreteState(len(_Book.get_fields()))
        self._last = self.DeclareDiscreteState(n)
        self._slots = self.DeclareDiscreteState(self.capacity * (n + m))
        self.DeclarePeriodicDiscreteUpdateEvent(model.time_step, 0.0, self._update)
        if config.learning.labels == "disturbance":
            self._state_port = self.DeclareVectorInputPort("previous_state", n)
            self._label_port = self.DeclareVectorInputPort("disturbance_estimate", m)
            self._sign = 1.0
        else:
            self._state_port = self.DeclareVectorInputPort("state", n)
            self._label_port = self.DeclareVectorInputPort("learning_control", m)
            self._sign = -1.0
        empty = BufferContents(np.zeros((0, n)), np.zeros((0, m)), None)
        self.DeclareAbstractOutputPort(
            "replay_buffer",
            lambda: AbstractValue.Make(empty),
            lambda context, output: output.set_value(self.contents(context)),
            prerequisites_of_calc={self.xd_ticket()},
        )

    def contents(self, context) -> BufferContents:
        """The pairs held in ``context``."""
        book = _Book(context.get_discrete_state(self._book).CopyToVector())
        count = int(book.count)
        slots = context.get_discrete_state(self._slots).CopyToVector()
        slots = slots.reshape(self.capacity, self._n + self._m)[:count]
        last = None
        if book.has_last:
            last = context.get_discrete_state(self._last).CopyToVector()
        return BufferContents(slots[:, : self._n], slots[:, self._n :], last)

    def set_contents(self, context, contents: BufferContents):
        """Stores ``contents`` in ``context`` (e.g. a saved buffer)."""
        for group, value in zip(self._groups(), self._vectors(contents)):
            context.SetDiscreteState(group, value)

    def _groups(self):
        return self._book, self._last, self._slots

    def _vectors(self, contents):
        count = contents.states.shape[0]
        book = _Book(np.zeros(len(_Book.get_fields())))
        book.count, book.has_last = count, float(contents.last is not None)
        last = np.zeros(self._n) if contents.last is None else contents.last
        slots = np.zeros((self.capacity, self._n + self._m))
        slots[:count] = np.hstack([contents.states, contents.labels])
        return book[:], last, slots.ravel()

    def _update(self, context, discrete_state):
        contents = record(
            self.contents(context),
            self._state_port.Eval(context),
            self._sign * self._label_port.Eval(context),
            self.capacity,
            self.threshold,
        )
        for group, value in zip(self._groups(), self._vectors(contents)):
            discrete_state.get_mutable_vector(group).SetFromVector(value)
