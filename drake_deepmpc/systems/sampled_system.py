"""The scaffold of a sampled system, written once: a step per sample, the
outputs read from it, and a memory kept in the Context.

At each sample t = k·Ts a system computes its step from its inputs and the
memory the previous sample left, once (a cache entry that every output and
the update of the sample read), and writes the memory of the next sample
into its discrete state (a periodic discrete update, applied together with
every other system's at t). The memory is a set of named groups, slices of
one discrete-state vector: a step reads them and an update writes them in
place, with no copy of the memory in another form. A subclass declares the
groups, the inputs of its step and its outputs in its constructor, and
writes its step and its update; the events, the cache entry and the port
prerequisites are :class:`SampledSystem`'s, as `LeafSystem`'s helpers hide
the event plumbing.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    EventStatus,
    LeafSystem,
    ValueProducer,
)


class Memory:
    """The groups of a sampled system's memory by name (``memory.K``), each
    a view of its slice of the discrete-state vector: read in a step,
    assigned in an update (``memory.K = K.ravel()`` writes the slice). Each
    system's memory is an instance of its own subclass
    (:func:`memory_type`), which has a property per group.

    Args:
        values: The discrete-state vector the groups are slices of (a copy
            to read, or the update's mutable vector to write).
    """

    __slots__ = ("_values",)

    def __init__(self, values):
        self._values = values


def _group(where):
    def read(memory):
        return memory._values[where]

    def write(memory, value):
        memory._values[where] = value

    return property(read, write)


def memory_type(slices):
    """The :class:`Memory` subclass of the groups ``slices`` (name: `slice`
    of the vector), one property each: a group is an attribute of the
    class, found by the ordinary lookup, not by a ``__getattr__`` that
    every access of a group falls back to; a name that is no group raises
    AttributeError.

    Args:
        slices: Each group's name and its `slice` of the values.
    """
    groups = {name: _group(where) for name, where in slices.items()}
    return type("Memory", (Memory,), {"__slots__": (), **groups})


class SampledSystem(LeafSystem):
    """A `LeafSystem` sampled every Ts from t = 0 whose memory lives in the
    Context's discrete state.

    In its constructor a subclass calls :meth:`declare_memory` with the
    groups of its memory, :meth:`declare_step` with the input ports its step
    reads, and :meth:`declare_step_output` for each output read from the
    step (or declares a port of its own on :meth:`step_ticket`). It writes

    - :meth:`calc_step`: the sample's step from the Context and the
      :class:`Memory`;
    - :meth:`update_memory`: writes the memory the next sample starts from
      into the groups (which hold the current memory until written).

    It then has :meth:`memory` and :meth:`set_memory` for a Context,
    :meth:`eval_step`, and :meth:`discrete_memory` for an event of its own
    (e.g. an initialization that computes the first memory).

    The step depends on the declared inputs and the memory only: an input it
    does not list (one that only :meth:`update_memory` reads) has no direct
    feedthrough to any output declared on the step, so it closes no
    algebraic loop.

    Args:
        time_step: Ts [s], the period of the update.
    """

    def __init__(self, time_step):
        super().__init__()
        self._time_step = time_step
        self._memory_slices = {}
        self._memory_index = None
        self._abstract_index = None
        self._step_entry = None

    def declare_memory(self, **groups):
        """Declares the memory's groups, each given by its size (zeros at
        first) or its initial values, consecutive slices of one
        discrete-state vector."""
        initial, start = [], 0
        for name, value in groups.items():
            if np.ndim(value) == 0:
                value = np.zeros(int(value))
            value = np.asarray(value, dtype=float)
            self._memory_slices[name] = slice(start, start + value.size)
            start += value.size
            initial.append(value)
        # As an int: Drake's index type costs a conversion at every look-up.
        self._memory_index = int(
            self.DeclareDiscreteState(BasicVector(np.concatenate(initial)))
        )
        self._memory_type = memory_type(self._memory_slices)
        self.DeclarePeriodicDiscreteUpdateEvent(self._time_step, 0.0, self._update)

    def declare_abstract_memory(self, value):
        """Declares the memory as one abstract ``value`` instead of groups,
        for a memory no vector holds (a running job). Drake changes abstract
        state only in an unrestricted update, which copies the value at each
        sample: :meth:`update_memory` then returns the next memory, or None
        when the sample changes nothing (so that Drake keeps every cached
        output of the sample).

        Args:
            value: The initial memory (any Python object Drake can copy).
        """
        self._abstract_index = int(self.DeclareAbstractState(AbstractValue.Make(value)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._time_step, 0.0, self._update_abstract
        )

    def declare_step(self, description, inputs=(), on_time=False):
        """Declares the step: :meth:`calc_step`, cached per Context, on the
        ``inputs`` (input ports), the memory and, ``on_time``, the time.

        Args:
            description: The cache entry's description (Drake's diagnostics).
            inputs: The input ports the step reads; an input not listed has
                no direct feedthrough to the step's outputs.
            on_time: Whether the step also reads the Context's time.
        """
        abstract = self._abstract_index is not None
        tickets = {port.ticket() for port in inputs}
        tickets.add(self.xa_ticket() if abstract else self.xd_ticket())
        if on_time:
            tickets.add(self.time_ticket())
        self._step_entry = self.DeclareCacheEntry(
            description=description,
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(object()), calc=self._calc_step
            ),
            prerequisites_of_calc=tickets,
        )

    def declare_step_output(self, name, size, value):
        """Declares the vector output ``name`` of ``size``: ``value(step)``.

        Args:
            name: The output port's name.
            size: The output's dimension.
            value: The output's value from the step: ``value(step)``.

        Returns:
            The declared `OutputPort`.
        """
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
        """The step of ``context``'s sample (computed once, then cached).

        Args:
            context: This system's Context.
        """
        # Eval's own value, without its cast through the value's type.
        return self._step_entry.EvalAbstract(context).get_value()

    def memory(self, context) -> Memory:
        """The memory held in ``context``, group by group (of a copy: what a
        step keeps of it outlives the Context's next change); the abstract
        value of :meth:`declare_abstract_memory` as it is.

        Args:
            context: This system's Context.
        """
        if self._abstract_index is not None:
            return context.get_abstract_state(self._abstract_index).get_value()
        values = context.get_discrete_state(self._memory_index).CopyToVector()
        return self._memory_type(values)

    def set_memory(self, context, **groups):
        """Writes ``groups`` (name: values) into ``context``'s memory (e.g. a
        saved one); the groups not named keep their values.

        Args:
            context: This system's Context, written.
        """
        values = context.get_discrete_state(self._memory_index).CopyToVector()
        memory = self._memory_type(values)
        for name, value in groups.items():
            setattr(memory, name, np.ravel(value))
        context.SetDiscreteState(self._memory_index, values)

    def set_abstract_memory(self, state, value):
        """Writes the abstract memory ``value`` into ``state`` (a Context, or
        the `State` of an unrestricted update of the subclass's own).

        Args:
            state: The Context or `State` written.
            value: The memory written.
        """
        state.get_mutable_abstract_state(self._abstract_index).set_value(value)

    def discrete_memory(self, discrete_state) -> Memory:
        """The memory in ``discrete_state`` (the `DiscreteValues` of an
        update, e.g. of an event of the subclass's own), to write.

        Args:
            discrete_state: The update's `DiscreteValues`.
        """
        values = discrete_state.get_mutable_value(self._memory_index)
        return self._memory_type(values)

    # What a subclass writes.
    def calc_step(self, context, memory: Memory):
        """The step of ``context``'s sample, from its inputs and ``memory``.

        Args:
            context: This system's Context, whose declared inputs the step
                reads.
            memory: The memory the previous sample left (a :class:`Memory`,
                or the abstract memory).

        Returns:
            The step, cached for the sample's outputs and its update.
        """
        raise NotImplementedError

    def update_memory(self, context, step, memory: Memory):
        """Writes into ``memory`` the memory the next sample starts from,
        after ``step`` (an abstract memory: returns it, or None).

        Args:
            context: This system's Context at the sample.
            step: The sample's step (:meth:`eval_step`).
            memory: The groups to write, holding the current memory until
                written (an abstract memory: the current one, to read).
        """
        raise NotImplementedError

    def _calc_step(self, context, value):
        value.set_value(self.calc_step(context, self.memory(context)))

    def _update(self, context, discrete_state):
        step = self.eval_step(context)
        self.update_memory(context, step, self.discrete_memory(discrete_state))

    def _update_abstract(self, context, state):
        memory = self.update_memory(
            context, self.eval_step(context), self.memory(context)
        )
        if memory is None:
            return EventStatus.DidNothing()
        self.set_abstract_memory(state, memory)
        return EventStatus.Succeeded()
