"""HybridLearningControl on fixed inputs and in a loop through its own
``control``: the sum inside the bound, the residual, no state."""

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Gain

from drake_deepmpc.systems.hybrid_learning_control import HybridLearningControl


def _evaluated(system, **inputs):
    context = system.CreateDefaultContext()
    for name, value in inputs.items():
        system.GetInputPort(name).FixValue(context, np.array(value))
    return {
        name: system.GetOutputPort(name).Eval(context)
        for name in ("learning_control", "observer_part", "residual_control")
    }


def test_ports_are_of_size_m_and_the_system_has_no_state():
    system = HybridLearningControl(3, 2.0)
    assert [system.get_input_port(i).size() for i in range(3)] == [3, 3, 3]
    assert [system.get_output_port(i).size() for i in range(3)] == [3, 3, 3]
    context = system.CreateDefaultContext()
    assert context.num_continuous_states() == 0
    assert context.num_discrete_state_groups() == 0
    assert context.num_abstract_states() == 0


def test_inside_the_bound_the_sum_is_not_clipped_and_the_observer_adds_minus_w():
    out = _evaluated(
        HybridLearningControl(2, 3.0),
        map_control=[0.5, -1.0],
        disturbance_estimate=[0.25, -0.5],
        control=[2.0, 1.0],
    )
    np.testing.assert_array_equal(out["learning_control"], [0.25, -0.5])
    np.testing.assert_array_equal(out["observer_part"], [-0.25, 0.5])
    np.testing.assert_array_equal(out["residual_control"], [1.5, 2.0])


def test_the_residual_does_not_change_with_the_estimate():
    system = HybridLearningControl(2, 1.0)
    residuals = [
        _evaluated(
            system,
            map_control=[0.5, -0.25],
            disturbance_estimate=estimate,
            control=[1.0, 1.0],
        )["residual_control"]
        for estimate in ([0.0, 0.0], [5.0, -5.0])
    ]
    np.testing.assert_array_equal(residuals[0], [0.5, 1.25])
    np.testing.assert_array_equal(residuals[0], residuals[1])


def test_its_own_output_fed_back_as_control_closes_no_algebraic_loop():
    # u_t = u^a_t: the loop through ``control`` is broken because
    # ``learning_control`` does not read ``control``; the residual is then
    # u^a_t − u^map_t, the observer's part.
    builder = DiagramBuilder()
    system = builder.AddSystem(HybridLearningControl(2, 1.0))
    map_control = builder.AddSystem(ConstantVectorSource([0.75, -0.5]))
    estimate = builder.AddSystem(ConstantVectorSource([-0.5, 0.25]))
    identity = builder.AddSystem(Gain(1.0, 2))
    builder.Connect(map_control.get_output_port(), system.GetInputPort("map_control"))
    builder.Connect(
        estimate.get_output_port(), system.GetInputPort("disturbance_estimate")
    )
    builder.Connect(system.GetOutputPort("learning_control"), identity.get_input_port())
    builder.Connect(identity.get_output_port(), system.GetInputPort("control"))
    diagram = builder.Build()
    context = system.GetMyContextFromRoot(diagram.CreateDefaultContext())
    np.testing.assert_array_equal(
        system.GetOutputPort("learning_control").Eval(context), [1.0, -0.75]
    )
    np.testing.assert_array_equal(
        system.GetOutputPort("residual_control").Eval(context),
        system.GetOutputPort("observer_part").Eval(context),
    )
