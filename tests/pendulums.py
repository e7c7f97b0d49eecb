"""Pendulums for the tests: whose models evaluate in Drake Contexts (the
packaged scenario's MultibodyPlantModel and a SystemModel of Drake's
PendulumPlant), and one written by hand, balanced upright, whose X excludes
the origin."""

import math

import numpy as np
from pydrake.examples import PendulumPlant

from drake_deepmpc.config import (
    ControllerConfig,
    ReferenceGovernorConfig,
    TrackingMpcConfig,
)
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.models import ControlAffineModel
from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel


class PendulumSystemModel(SystemModel):
    """Drake's PendulumPlant (1 kg at 0.5 m, damping 0.1 N·m·s), explicit
    Euler at Ts = 0.05 s, raised from 0.6 rad below upright; h is a matched
    disturbance, so ControlAffinePlant simulates it. Built from the class
    PendulumPlant (a factory) it pickles; from an instance it does not."""

    def __init__(self, jacobians="autodiff", system=PendulumPlant):
        super().__init__(
            system,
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
    model = config.model.make_model()
    return model, config, config.model.make_plant(model)


def live_plant_pendulum():
    """The packaged pendulum's MultibodyPlantModel built from its live
    plant, which has no recipe to pickle."""
    model = packaged_pendulum()[0]
    return MultibodyPlantModel(
        model.plant,
        time_step=model.time_step,
        initial_state=model.initial_state,
        state_setpoint=model.state_setpoint,
        state_lower=model.state_lower,
        state_upper=model.state_upper,
        effort_limits=model.effort_limits,
    )


class UprightPendulum(ControlAffineModel):
    """A pendulum balanced upright at θ = π: its X excludes the origin. At
    θ = π + δ it is held by u^s = 2.4525 sin δ (the torque against gravity)."""

    def __init__(self, setpoint_offset=0.0, u_max=3.0):
        super().__init__(
            time_step=0.05,
            state_lower=[np.pi - 0.6, -1.5],
            state_upper=[np.pi + 1.0, 1.5],
            u_max=u_max,
            initial_state=[np.pi - 0.5, 0.0],
            state_setpoint=[np.pi + setpoint_offset, 0.0],
        )

    def f(self, x):
        q, qd = x
        acc = -9.81 / 0.5 * np.sin(q) - 0.1 * qd
        return np.array([q + 0.05 * qd, qd + 0.05 * acc])

    def g(self, x):
        return np.array([[0.0], [0.05 / (0.5 * 0.5**2)]])

    def h(self, x):
        return np.array([-0.2 * x[1]])


def upright_config(center):
    """A controller config for :class:`UprightPendulum`, X_r shrunk about ``center``."""
    return ControllerConfig(
        learning_authority=0.5,
        mpc=TrackingMpcConfig(
            state_weights=[10.0, 0.1], input_weights=[0.1], terminal_weights=[1e3] * 2
        ),
        governor=ReferenceGovernorConfig(horizon=40, tightening_center=center),
    )


class PendulumWithAWeakSpot(UprightPendulum):
    """g vanishes at θ = π + 0.3 (X's random sample for the model's check
    misses that point)."""

    def g(self, x):
        return np.array([[0.0], [0.4 * (x[0] - np.pi - 0.3)]])
