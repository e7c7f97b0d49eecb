"""The sampled-system scaffold: a step computed once per sample, outputs
read from it, feedthrough only from the step's inputs, and the memory in the
Context."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_deepmpc.systems.sampled_system import SampledSystem


class Accumulator(SampledSystem):
    """Outputs total + u; the next sample starts from total + u + w (w is
    read by the update only)."""

    def __init__(self):
        super().__init__(0.1)
        # A size may be a numpy integer (e.g. a product of shapes).
        self.declare_memory(total=[1.0, 2.0], samples=np.int64(1))
        self.u = self.DeclareVectorInputPort("u", 2)
        self.w = self.DeclareVectorInputPort("w", 2)
        self.declare_step("accumulator step", [self.u])
        self.output = self.declare_step_output("sum", 2, lambda step: step)
        self.steps = 0

    def calc_step(self, context, memory):
        self.steps += 1
        return memory.total + self.u.Eval(context)

    def update_memory(self, context, step, memory):
        memory.total = step + self.w.Eval(context)
        memory.samples += 1  # the other groups hold the current memory


def _context(system, u, w):
    context = system.CreateDefaultContext()
    system.u.FixValue(context, u)
    system.w.FixValue(context, w)
    return context


def test_outputs_come_from_one_step_per_sample():
    system = Accumulator()
    context = _context(system, [0.5, -0.5], [10.0, 10.0])
    initial = system.memory(context)  # the declared initial values
    np.testing.assert_array_equal(initial.total, [1.0, 2.0])
    assert initial.samples == 0
    np.testing.assert_array_equal(system.output.Eval(context), [1.5, 1.5])
    np.testing.assert_array_equal(system.output.Eval(context), [1.5, 1.5])
    update = system.EvalUniquePeriodicDiscreteUpdate(context)
    assert system.steps == 1  # both outputs and the update read one step
    context.SetDiscreteState(update)
    memory = system.memory(context)
    np.testing.assert_array_equal(memory.total, [11.5, 11.5])
    assert memory.samples == 1
    np.testing.assert_array_equal(system.output.Eval(context), [12.0, 11.0])
    assert system.steps == 2


def test_only_the_steps_inputs_feed_through():
    system = Accumulator()
    assert system.HasDirectFeedthrough(system.u.get_index(), 0)
    assert not system.HasDirectFeedthrough(system.w.get_index(), 0)


def test_set_memory_writes_the_groups_and_renews_the_step():
    system = Accumulator()
    context = _context(system, [0.0, 0.0], [0.0, 0.0])
    np.testing.assert_array_equal(system.output.Eval(context), [1.0, 2.0])
    system.set_memory(context, total=[-3.0, 4.0], samples=7)
    memory = system.memory(context)
    np.testing.assert_array_equal(memory.total, [-3.0, 4.0])
    assert memory.samples == 7
    np.testing.assert_array_equal(system.output.Eval(context), [-3.0, 4.0])


def test_a_simulation_updates_every_time_step_from_zero():
    builder = DiagramBuilder()
    system = builder.AddSystem(Accumulator())
    for port, value in ((system.u, [1.0, 0.0]), (system.w, [0.0, 1.0])):
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), port)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.25)  # the samples at 0, 0.1 and 0.2
    memory = system.memory(system.GetMyContextFromRoot(simulator.get_context()))
    np.testing.assert_array_equal(memory.total, [4.0, 5.0])
    assert memory.samples == 3
