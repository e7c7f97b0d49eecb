"""The 100 Hz two-link arm of configs/two_link_arm.yaml, on
ControllerConfig()'s defaults, and those defaults on models of any size."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.config import ControllerConfig, replace
from drake_deepmpc.controllers import CONTROLLERS
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import run_experiment
from drake_deepmpc.world.setpoint_schedule import TargetChange


def test_the_arm_runs_its_set_point_change_with_every_controller():
    config = load_config("two_link_arm.yaml")
    # The scenario leaves the controller to the defaults.
    assert config.controller == ControllerConfig()
    change = config.targets[0]
    Ts = config.model.make_model().time_step
    config = replace(
        config, steps=8, targets=[TargetChange(4 * Ts, change.setpoint)]
    )
    results = run_experiment(config)
    assert list(results) == list(CONTROLLERS)
    model = config.model.make_model()
    for name, result in results.items():
        log = result.log
        assert log.states.shape == (9, 4), name
        assert np.all(np.isfinite(log.states)), name
        assert result.metrics["mpc_failures"] == 0, name
        # τ = S u within the effort limits 25 and 12 N·m.
        torque = log["control"] * model.actuation_scale
        assert np.all(np.abs(torque) <= [25 + 1e-9, 12 + 1e-9]), name
        # The run ends at the new set-point's target: its error is to it.
        error = np.linalg.norm(log.states[-1] - change.setpoint)
        assert result.metrics["final_error"] == error, name


def test_the_arm_holds_for_200_samples_then_changes_its_set_point():
    config = load_config("two_link_arm.yaml")
    assert [(c.time, len(c.setpoint)) for c in config.targets] == [(2.0, 4)]
    bad = TargetChange(2.0, [1.0, 0.0])
    with pytest.raises(ValueError, match=r"targets\[0\]"):
        replace(config, targets=[bad]).validate()


@pytest.mark.parametrize("scenario", ["two_link_arm.yaml", "pendulum.yaml"])
def test_default_controller_config_builds_for_a_4_and_a_2_state_model(scenario):
    model = load_config(scenario).model.make_model()
    assert model.num_states in (4, 2)
    config = ControllerConfig().resolved(model)
    assert len(config.mpc.state_weights) == model.num_states
    assert len(config.mpc.input_weights) == model.num_inputs
    assert 0 < config.learning_authority < model.input_half_width
    # A Drake model pickles from its recipe (the URDF text, the factory):
    # its re-plans run in a worker process.
    assert config.governor.replan_worker == "process"
    for name, build in CONTROLLERS.items():
        controller = build(model, ControllerConfig(), continuous_plant=True)
        context = controller.CreateDefaultContext()
        controller.get_input_port_state().FixValue(context, model.initial_state)
        simulator = Simulator(controller, context)
        simulator.Initialize()
        simulator.AdvanceTo(1.5 * model.time_step)
        u = controller.GetOutputPort("control_sample").Eval(context)
        assert u.shape == (model.num_inputs,) and np.all(np.isfinite(u)), name
