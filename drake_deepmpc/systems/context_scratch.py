"""Scratch memory per Context: one `MathematicalProgram` each, for one.

Drake treats a System as const: its Calc and update callbacks may run for two
contexts at once, from two threads. A program whose bounds and coefficients
each sample rewrites is scratch memory, so each Context gets its own, in a
cache entry that no input or state invalidates. Drake allocates the entry's
value once per Context (and once more for a cloned one); the value is built
the first time that Context needs it. The same holds for a model that
evaluates in Drake Contexts of its own (a
:class:`~drake_deepmpc.models.SystemModel`) and for any bookkeeping that only
guards a Context's own evaluations (the MPC's record of off-sample solves).
"""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import ValueProducer

from drake_deepmpc.models.control_affine import ControlAffineModel


class _Scratch:
    def __init__(self, make):
        self._make = make
        self._value = None

    def value(self):
        if self._value is None:
            self._value = self._make()
        return self._value

    def __deepcopy__(self, memo):
        # Scratch carries nothing from one sample to the next: the copy of a
        # scratch is a fresh scratch.
        return _Scratch(self._make)


def declare_context_scratch(system, make, description):
    """Declares on ``system`` a cache entry holding one ``make()`` per Context.

    Args:
        system: The LeafSystem being constructed.
        make: Builds the value (called at most once per Context).
        description: The cache entry's description.

    Returns:
        A function ``context -> value``.
    """
    entry = system.DeclareCacheEntry(
        description=description,
        value_producer=ValueProducer(
            allocate=lambda: AbstractValue.Make(_Scratch(make)),
            calc=lambda context, value: None,
        ),
        prerequisites_of_calc={system.nothing_ticket()},
    )
    return lambda context: entry.Eval(context).value()


def declare_program_scratch(system, make_program):
    """:func:`declare_context_scratch` of one `MathematicalProgram` per
    Context (the governor's and the MPC's solver scratch).

    Args:
        system: The LeafSystem being constructed.
        make_program: Builds the system's `MathematicalProgram`.

    Returns:
        A function ``context -> program``.
    """
    return declare_context_scratch(
        system, make_program, "solver scratch: one MathematicalProgram per Context"
    )


def declare_model_scratch(system, model):
    """:func:`declare_context_scratch` of ``model.with_own_scratch()``: the
    model that the callbacks of each Context evaluate. A model whose
    ``with_own_scratch`` is the base class's keeps no scratch: every Context
    evaluates it itself, with no cache entry to look up at each call.

    Args:
        system: The LeafSystem being constructed.
        model: The :class:`~drake_deepmpc.models.ControlAffineModel` copied
            per Context.

    Returns:
        A function ``context -> model``.
    """
    if type(model).with_own_scratch is ControlAffineModel.with_own_scratch:
        return lambda context: model
    return declare_context_scratch(
        system, model.with_own_scratch, "model evaluation scratch: one per Context"
    )
