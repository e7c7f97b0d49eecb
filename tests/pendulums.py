"""Pendulums whose models evaluate in Drake Contexts, for the tests: the
packaged scenario's MultibodyPlantModel and a SystemModel of Drake's
PendulumPlant."""

import math

import numpy as np
from pydrake.examples import PendulumPlant

from drake_deepmpc.experiments.config import load_config, make_model
from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.world.plants import make_plant


class PendulumSystemModel(SystemModel):
    """Drake's PendulumPlant (1 kg at 0.5 m, damping 0.1 N·m·s), explicit
    Euler at Ts = 0.05 s, raised from 0.6 rad below upright; h is a matched
    disturbance, so ControlAffinePlant simulates it."""

    def __init__(self, jacobians="autodiff"):
        super().__init__(
            PendulumPlant(),
            time_step=0.05,
            state_lower=[math.pi - 1.5, -6.0],
            state_upper=[math.pi + 1.5, 6.0],
            u_max=5.0,
            initial_state=[math.pi - 0.6, 0.0],
            state_setpoint=[math.pi, 0.0],
            jacobians=jacobians,
        )

    def h(self, x):
        return 0.4 + 0.3 * np.sin(x[:1])


def packaged_pendulum():
    """(model, config, plant) of ``pendulum.yaml``: the MultibodyPlantModel,
    the ExperimentConfig and its continuous MultibodyRobot."""
    config = load_config("pendulum.yaml")
    model = make_model(config.model)
    return model, config, make_plant(config.model, model)
