"""ActuatorEffects: τ_d = −b v_a − c tanh(v_a / ε) + τ_bias on the actuated
joints, evaluated on fixed states."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from drake_deepmpc.experiments.robots import ActuatorEffectsConfig
from drake_deepmpc.world.actuator_effects import ActuatorEffects
from drake_deepmpc.world.multibody_robot import parse_robot

CART_POLE = "package://drake/examples/multibody/cart_pole/cart_pole.sdf"
ACROBOT = "package://drake/examples/acrobot/Acrobot.urdf"


def _evaluate(effects, x):
    context = effects.CreateDefaultContext()
    effects.get_input_port().FixValue(context, x)
    return effects.get_output_port().Eval(context)


def test_friction_and_bias_at_known_velocities():
    plant = parse_robot(CART_POLE, MultibodyPlant(0.0))
    effects = ActuatorEffects(plant, [0.5], [0.3], 0.05, [0.1])
    assert effects.get_input_port().size() == 4  # [x, θ, ẋ, θ̇]
    assert effects.get_output_port().size() == 1
    # The cart's actuator drives the slider: v_a = ẋ, the pole's rate is
    # not actuated and must not enter.
    for xdot, expected in [
        (0.0, 0.1),  # at rest only the bias acts
        (0.05, -0.5 * 0.05 - 0.3 * np.tanh(1.0) + 0.1),  # |v| = ε: tanh(1)
        (-0.2, 0.5 * 0.2 + 0.3 * np.tanh(4.0) + 0.1),  # opposes the motion
        (10.0, -0.5 * 10.0 - 0.3 + 0.1),  # |v| >> ε: Coulomb's full c
    ]:
        x = np.array([0.3, 1.0, xdot, -7.0])
        np.testing.assert_allclose(_evaluate(effects, x), [expected], rtol=1e-14)
        np.testing.assert_allclose(effects.disturbance(x), [expected], rtol=1e-14)


def test_each_actuator_sees_its_own_joint():
    # The acrobot has two joints and one actuator, at the elbow.
    plant = parse_robot(ACROBOT, MultibodyPlant(0.0))
    assert (plant.num_velocities(), plant.num_actuators()) == (2, 1)
    effects = ActuatorEffects(plant, [2.0], [0.0], 0.05, [0.0])
    x = np.array([0.1, 0.2, 3.0, -0.25])  # shoulder rate 3, elbow rate −0.25
    np.testing.assert_allclose(_evaluate(effects, x), [0.5])


def test_the_output_follows_the_state_only():
    plant = parse_robot(CART_POLE, MultibodyPlant(0.0))
    effects = ActuatorEffects(plant, [1.0], [1.0], 0.05, [0.0])
    context = effects.CreateDefaultContext()
    port = effects.get_input_port()
    port.FixValue(context, np.array([0.0, 0.0, 0.1, 0.0]))
    first = effects.get_output_port().Eval(context).copy()
    port.FixValue(context, np.array([0.0, 0.0, -0.1, 0.0]))
    np.testing.assert_allclose(effects.get_output_port().Eval(context), -first)
    context.SetTime(5.0)  # no time dependence: the same value later
    np.testing.assert_allclose(effects.get_output_port().Eval(context), -first)


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"smoothing_velocity": 0.0}, "smoothing_velocity"),
        ({"viscous_friction": [0.1, -0.1]}, "viscous_friction"),
        ({"coulomb_friction": [-1.0]}, "coulomb_friction"),
    ],
)
def test_bad_effects_name_the_field(changes, field):
    with pytest.raises(ValueError, match=f"model.actuator_effects.{field}"):
        ActuatorEffectsConfig(**changes).validate()


def test_each_list_is_empty_or_one_entry_per_actuator():
    ActuatorEffectsConfig().check_actuators(2)
    ActuatorEffectsConfig(bias=[0.1, 0.2], viscous_friction=[1, 2]).check_actuators(2)
    with pytest.raises(ValueError, match="bias.*a list of 1 numbers"):
        ActuatorEffectsConfig(bias=[0.1, 0.2]).check_actuators(1)


def test_a_friction_list_of_the_wrong_length_is_refused():
    """One entry per actuator: a list of another length is no broadcast."""
    plant = parse_robot(CART_POLE, MultibodyPlant(0.0))
    assert plant.num_actuators() == 1
    with pytest.raises(ValueError, match=r"actuator_effects.viscous_friction"):
        ActuatorEffects(plant, [0.5, 0.2], [0.0], 0.1, [0.0])
    with pytest.raises(ValueError, match=r"smoothing_velocity"):
        ActuatorEffects(plant, [0.0], [0.0], 0.0, [0.0])
