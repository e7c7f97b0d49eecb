"""The true plant of one closed loop, from an experiment's ``model`` section."""

import numpy as np

from drake_deepmpc.models.skid_steer import SkidSteerConfig
from drake_deepmpc.world.multibody_robot import MultibodyRobot
from drake_deepmpc.world.plant import DisturbanceJumpPlant


def make_plant(model_config, model):
    """A fresh true plant for one closed loop: a continuous
    :class:`~drake_deepmpc.world.multibody_robot.MultibodyRobot` for a
    Drake robot; for the skid-steer a
    :class:`~drake_deepmpc.world.plant.DisturbanceJumpPlant` if its
    ``disturbance_jump`` is set, else None (the loop then simulates eq. (1)
    with its h)."""
    if not isinstance(model_config, SkidSteerConfig):
        return make_robot_plant(model_config, model)
    if len(model_config.disturbance_jump):
        return DisturbanceJumpPlant(
            model, model_config.disturbance_jump, model_config.disturbance_jump_sample
        )
    return None


def make_robot_plant(config, model) -> MultibodyRobot:
    """A fresh simulated robot for one closed loop."""
    return MultibodyRobot(
        config.file,
        config.actuator_effects,
        model.actuation_scale,
        np.asarray(config.initial_state, dtype=float),
        config.link_mass_scale,
    )
