"""The true plant of one closed loop, from an experiment's ``model`` section."""

from drake_deepmpc.models.skid_steer import SkidSteerConfig
from drake_deepmpc.world.actuator_dynamics import ActuatedPlant, ActuatorDynamics
from drake_deepmpc.world.plant import ControlAffinePlant, DisturbanceJumpPlant


def make_plant(model_config, model):
    """A fresh true plant for one closed loop: for a Drake robot the
    continuous plant its config makes (``model_config.make_plant(model)``:
    a :class:`~drake_deepmpc.world.multibody_robot.MultibodyRobot`, a
    :class:`~drake_deepmpc.world.quadrotor_robot.QuadrotorRobot`); for the
    skid-steer a
    :class:`~drake_deepmpc.world.plant.DisturbanceJumpPlant` if its
    ``disturbance_jump`` is set, else None (the loop then simulates eq. (1)
    with its h), behind
    :class:`~drake_deepmpc.world.actuator_dynamics.ActuatorDynamics` in an
    :class:`~drake_deepmpc.world.actuator_dynamics.ActuatedPlant` if its
    ``input_delay`` or ``input_lag`` is set.

    Args:
        model_config: The experiment's model section
            (:mod:`drake_deepmpc.experiments.config`).
        model: The control model made from it.
    """
    if not isinstance(model_config, SkidSteerConfig):
        return model_config.make_plant(model)
    plant = make_skid_steer_plant(model_config, model)
    if not (model_config.input_delay or model_config.input_lag):
        return plant
    actuator = ActuatorDynamics(
        model.time_step,
        model.num_inputs,
        model_config.input_delay,
        model_config.input_lag,
    )
    return ActuatedPlant(plant or ControlAffinePlant(model), actuator)


def make_skid_steer_plant(config, model):
    """The skid-steer's plant without its actuator dynamics: a
    :class:`~drake_deepmpc.world.plant.DisturbanceJumpPlant` if h jumps,
    else None (eq. 1 with the model's h).

    Args:
        config: A :class:`~drake_deepmpc.experiments.config.SkidSteerConfig`.
        model: The skid-steer model made from it.
    """
    if len(config.disturbance_jump):
        return DisturbanceJumpPlant(
            model, config.disturbance_jump, config.disturbance_jump_sample
        )
    return None
