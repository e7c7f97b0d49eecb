"""One `MathematicalProgram` per Context.

Drake treats a System as const: its Calc and update callbacks may run for two
contexts at once, from two threads. A program whose bounds and coefficients
each sample rewrites is scratch memory, so each Context gets its own, in a
cache entry that no input or state invalidates. Drake allocates the entry's
value once per Context (and once more for a cloned one); the program is built
the first time that Context needs it.
"""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import ValueProducer


class _ProgramScratch:
    def __init__(self, make_program):
        self._make_program = make_program
        self._program = None

    def program(self):
        if self._program is None:
            self._program = self._make_program()
        return self._program

    def __deepcopy__(self, memo):
        # A program carries nothing from one sample to the next: the copy of
        # a scratch is a fresh scratch.
        return _ProgramScratch(self._make_program)


def declare_program_scratch(system, make_program):
    """Declares on ``system`` a cache entry holding one program per Context.

    Args:
        system: The LeafSystem being constructed.
        make_program: Builds the program (called at most once per Context).

    Returns:
        A function ``context -> program``.
    """
    entry = system.DeclareCacheEntry(
        description="solver scratch: one MathematicalProgram per Context",
        value_producer=ValueProducer(
            allocate=lambda: AbstractValue.Make(_ProgramScratch(make_program)),
            calc=lambda context, value: None,
        ),
        prerequisites_of_calc={system.nothing_ticket()},
    )
    return lambda context: entry.Eval(context).program()
