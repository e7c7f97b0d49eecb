"""The scaffold of a sampled system, written once: a step per sample, the
outputs read from it, and a memory kept in the Context.

At each sample t = k·Ts a system computes its step from its inputs and the
memory the previous sample left, once (a cache entry that every output and
the update of the sample read), and leaves the memory of the next sample in
its discrete state (a periodic discrete update, applied together with every
other system's at t). A subclass declares its memory groups, the inputs of its
step and its outputs, and writes its step, its next memory, and how its
memory maps to the groups; the events, the cache entry and the port
prerequisites are :class:`SampledSystem`'s, as `LeafSystem`'s helpers hide
the event plumbing.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer


class SampledSystem(LeafSystem):
    """A `LeafSystem` sampled every Ts from t = 0 whose memory lives in the
    Context's discrete state.

    In its constructor a subclass calls :meth:`declare_memory` with the
    groups of its memory, :meth:`declare_step` with the input ports its step
    reads, and :meth:`declare_step_output` for each output read from the
    step (or declares a port of its own on :meth:`step_ticket`). It writes

    - :meth:`calc_step`: the sample's step from the Context and the memory;
    - :meth:`calc_next_memory`: the memory the next sample starts from;
    - :meth:`memory_vectors` and :meth:`memory_from_vectors`: its memory as
      the groups' vectors, and back.

    It then has :meth:`memory` and :meth:`set_memory` for a Context,
    :meth:`eval_step`, and :meth:`store_memory` for an event of its own
    (e.g. an initialization that computes the first memory).

    The step depends on the declared inputs and the memory only: an input it
    does not list (one that only :meth:`calc_next_memory` reads) has no
    direct feedthrough to any output declared on the step, so it closes no
    algebraic loop.

    Args:
        time_step: Ts [s], the period of the update.
    """

    def __init__(self, time_step):
        super().__init__()
        self._memory_slices = {}
        self._memory_index = None
        self._step_entry = None
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._store_next_memory)

    def declare_memory(self, **groups):
        """Declares the memory's groups, each given by its size (zeros at
        first) or its initial values. The groups are consecutive slices of one
        discrete-state vector, so that a sample reads and writes its memory
        in one call each."""
        initial, start = [], 0
        for name, value in groups.items():
            if np.ndim(value) == 0:
                value = np.zeros(int(value))
            value = np.asarray(value, dtype=float)
            self._memory_slices[name] = slice(start, start + value.size)
            start += value.size
            initial.append(value)
        self._memory_index = self.DeclareDiscreteState(
            BasicVector(np.concatenate(initial))
        )

    def declare_step(self, description, inputs=()):
        """Declares the step: :meth:`calc_step`, cached per Context, on the
        ``inputs`` (input ports) and the memory."""
        tickets = {port.ticket() for port in inputs} | {self.xd_ticket()}
        self._step_entry = self.DeclareCacheEntry(
            description=description,
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(object()), calc=self._calc_step
            ),
            prerequisites_of_calc=tickets,
        )

    def declare_step_output(self, name, size, value):
        """Declares the vector output ``name`` of ``size``: ``value(step)``."""
        return self.DeclareVectorOutputPort(
            name,
            size,
            lambda context, output: output.SetFromVector(
                value(self.eval_step(context))
            ),
            prerequisites_of_calc={self.step_ticket()},
        )

    def step_ticket(self):
        """The ticket of the step: what an output computed from it depends on."""
        return self._step_entry.ticket()

    def eval_step(self, context):
        """The step of ``context``'s sample (computed once, then cached)."""
        return self._step_entry.Eval(context)

    def memory(self, context):
        """The memory held in ``context``."""
        values = context.get_discrete_state(self._memory_index).CopyToVector()
        return self.memory_from_vectors(
            {name: values[part] for name, part in self._memory_slices.items()}
        )

    def set_memory(self, context, memory):
        """Stores ``memory`` in ``context`` (e.g. a saved one)."""
        self.store_memory(context.get_mutable_discrete_state(), memory)

    def store_memory(self, discrete_state, memory):
        """Writes ``memory`` into ``discrete_state`` (the `DiscreteValues` of
        an update, e.g. of an event of the subclass's own)."""
        vectors = self.memory_vectors(memory)
        values = discrete_state.get_mutable_value(self._memory_index)
        for name, part in self._memory_slices.items():
            values[part] = vectors[name]

    # What a subclass writes.
    def calc_step(self, context, memory):
        """The step of ``context``'s sample, from its inputs and ``memory``."""
        raise NotImplementedError

    def calc_next_memory(self, context, step):
        """The memory the next sample starts from, after ``step``."""
        raise NotImplementedError

    def memory_vectors(self, memory) -> dict:
        """``memory`` as {group name: vector}, one entry per group, of the
        group's size."""
        raise NotImplementedError

    def memory_from_vectors(self, vectors: dict):
        """The memory of {group name: vector} (copies, the memory's own)."""
        raise NotImplementedError

    def _calc_step(self, context, value):
        value.set_value(self.calc_step(context, self.memory(context)))

    def _store_next_memory(self, context, discrete_state):
        self.store_memory(
            discrete_state, self.calc_next_memory(context, self.eval_step(context))
        )
