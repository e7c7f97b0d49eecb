import re

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed

from drake_deepmpc.config import (
    AUTHORITY_SHARE,
    SGD_ITERATIONS_PER_SECOND,
    TERMINAL_WEIGHT_FACTOR,
    ControllerConfig,
    LearningConfig,
    ReferenceGovernorConfig,
    TrackingMpcConfig,
    replace,
)
from drake_deepmpc.experiments.config import (
    ExperimentConfig,
    dump_config,
    load_config,
)
from drake_deepmpc.optimization.backends import Qp, Sqp


def test_packaged_paper_config_is_the_default_but_for_its_controller():
    paper, default = load_config(), ExperimentConfig()
    pinned = replace(
        paper,
        controller=default.controller,
        authority_estimation=default.authority_estimation,
    )
    assert pinned == default


def test_the_paper_numbers_have_one_source(robot):
    config = load_config()
    shared = {name: getattr(config.model, name) for name in vars(robot.config)}
    assert vars(robot.config) == shared and robot.config.mass == 15.0
    np.testing.assert_array_equal(config.model.initial_state, robot.initial_state)
    controller = config.controller
    assert controller.mpc.terminal_weights == [1e5] * 5
    assert controller.learning.hidden_sizes == [8, 12, 4]
    assert (controller.learning_authority, controller.mpc.backend()) == (0.6, Sqp())
    learning = controller.learning
    assert (learning.training_worker, learning.transfer_delay) == ("thread", 1)
    assert (learning.sgd_iterations, learning.projection) == (200, "paper")


def test_the_defaults_are_derived_from_the_model(robot):
    config = ControllerConfig().resolved(robot)
    half_x = 0.5 * (robot.state_upper - robot.state_lower)
    half_u = 0.5 * (robot.input_upper - robot.input_lower)
    np.testing.assert_allclose(config.mpc.state_weights, 1 / half_x**2)  # Bryson
    np.testing.assert_allclose(config.mpc.input_weights, 1 / half_u**2)
    np.testing.assert_allclose(
        config.mpc.terminal_weights, TERMINAL_WEIGHT_FACTOR / half_x**2
    )
    assert config.learning_authority == AUTHORITY_SHARE * robot.input_half_width
    # The skid-steer pickles: its re-plans run in the worker process.
    assert config.governor.replan_worker == "process"
    # A round's window is the training period: 20 samples of 50 ms, 1 s,
    # room for the paper's 200 iterations at SGD_ITERATIONS_PER_SECOND.
    assert (config.learning.transfer_delay, config.learning.sgd_iterations) == (20, 200)
    # Given fields are kept, and resolving twice changes nothing.
    given = replace(ControllerConfig(), learning_authority=1.0)
    assert given.resolved(robot).learning_authority == 1.0
    assert config.resolved(robot) == config


def test_the_sgd_budget_follows_the_window():
    learning = LearningConfig(training_period=10).resolved(time_step=0.01)
    # 10 samples of 10 ms: 0.1 s at SGD_ITERATIONS_PER_SECOND.
    assert learning.transfer_delay == 10
    assert learning.sgd_iterations == round(0.1 * SGD_ITERATIONS_PER_SECOND)


def test_dumped_config_loads_back_equal():
    config = replace(ExperimentConfig(), steps=7)
    assert yaml_load_typed(schema=ExperimentConfig, data=dump_config(config)) == config


def test_tightening_center_loads_from_yaml_and_defaults_to_the_box_center():
    assert ReferenceGovernorConfig().tightening_center == "box_center"
    assert load_config().controller.governor.tightening_center == "origin"
    loaded = yaml_load_typed(
        schema=ControllerConfig, data="governor: {tightening_center: setpoint}"
    )
    assert loaded.governor.tightening_center == "setpoint"
    loaded.governor.tightening_center = "middle"
    with pytest.raises(ValueError, match="one of .'origin', 'box_center', 'setpoint'"):
        loaded.governor.validate()


def test_spread_length_follows_the_model():
    config = replace(
        ExperimentConfig(),
        authority_estimation=replace(
            ExperimentConfig().authority_estimation, initial_state_spread=[0.1] * 4
        ),
    )
    with pytest.raises(ValueError, match="a list of 5 numbers"):
        config.validate()


def test_an_empty_spread_is_a_share_of_x_for_any_robot():
    for name in ("paper.yaml", "two_link_arm.yaml", "quadrotor.yaml"):
        config = load_config(name)
        estimation = replace(config.authority_estimation, initial_state_spread=[])
        replace(config, authority_estimation=estimation).validate()
        model = config.model.make_model()
        half_width = 0.5 * (model.state_upper - model.state_lower)
        np.testing.assert_allclose(estimation.spread(model), 0.02 * half_width)


def test_unknown_yaml_key_is_refused(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("steps: 10\nstepz: 3\n")
    with pytest.raises(ValueError, match="stepz"):
        load_config(path)


def test_missing_config_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(learning_authority=10.0), "learning_authority"),
        (dict(learning_authority=-0.1), "learning_authority"),
        (dict(mpc=TrackingMpcConfig(horizon=0)), "mpc.horizon"),
        (dict(mpc=TrackingMpcConfig(input_weights=[1.0, 0.0])), "mpc.input_weights"),
        (dict(mpc=TrackingMpcConfig(state_weights=[1.0] * 4)), "mpc.state_weights"),
        (dict(mpc=TrackingMpcConfig(solver="magic")), "mpc.solver"),
        (dict(mpc=TrackingMpcConfig(solver=Qp(iterations=0))), "solver.iterations"),
        (dict(mpc=TrackingMpcConfig(solver=Qp(tolerance=-1.0))), "solver.tolerance"),
        (dict(mpc=TrackingMpcConfig(solver=Qp(solver="magic"))), "mpc.solver.solver"),
        (dict(mpc=TrackingMpcConfig(solver=Sqp(iterations=0))), "solver.iterations"),
        (dict(mpc=TrackingMpcConfig(solver=Sqp(qp="magic"))), "mpc.solver.qp"),
        (dict(governor=ReferenceGovernorConfig(solver="osqp")), "governor.solver"),
        (dict(governor=ReferenceGovernorConfig(solver=Qp())), "governor.solver"),
        (
            dict(governor=ReferenceGovernorConfig(solver=Sqp(qp="daqp"))),
            "governor.solver.qp",
        ),
        (
            dict(
                governor=ReferenceGovernorConfig(
                    solver=Sqp(qp="clarabel", tolerance=0.0)
                )
            ),
            "governor.solver.tolerance",
        ),
        (dict(governor=ReferenceGovernorConfig(tightening=1.5)), "governor.tightening"),
        (
            dict(governor=ReferenceGovernorConfig(tightening_center="middle")),
            "governor.tightening_center",
        ),
        (
            dict(governor=ReferenceGovernorConfig(replan_delay=-1)),
            "governor.replan_delay",
        ),
        (
            dict(governor=ReferenceGovernorConfig(replan_worker="gpu")),
            "governor.replan_worker",
        ),
        (
            dict(learning=LearningConfig(adaptation_rate=1.0)),
            "learning.adaptation_rate",
        ),
        (dict(learning=LearningConfig(transfer_delay=0)), "learning.transfer_delay"),
        (
            dict(learning=LearningConfig(transfer_delay=21)),
            "learning.transfer_delay=21 is invalid; allowed: [1, training_period=20]",
        ),
        (dict(learning=LearningConfig(buffer_capacity=0)), "learning.buffer_capacity"),
        (dict(learning=LearningConfig(selection="phi")), "learning.selection"),
        (
            dict(learning=LearningConfig(training_worker="gpu")),
            "learning.training_worker",
        ),
        (
            dict(learning=LearningConfig(training_target="all")),
            "learning.training_target",
        ),
        (dict(learning=LearningConfig(handover="smooth")), "learning.handover"),
    ],
)
def test_invalid_controller_config_names_the_field(robot, change, field):
    config = replace(ControllerConfig(), **change)
    with pytest.raises(ValueError, match=re.escape(field)):
        config.validate(robot)


def test_solver_backends_load_from_yaml_and_shorthands_resolve():
    text = """
mpc:
  solver: !Sqp {qp: clarabel, iterations: 7, qp_options: {max_iter: 50}}
governor:
  solver: !Snopt {options: {Major iterations limit: 10}}
"""
    config = yaml_load_typed(schema=ControllerConfig, data=text)
    backend = config.mpc.backend()
    assert isinstance(backend, Sqp)
    assert (backend.qp, backend.iterations, backend.qp_options) == (
        "clarabel",
        7,
        {"max_iter": 50},
    )
    governor = config.governor.backend()
    assert governor.options["Major iterations limit"] == 10
    # The YAML's options merge into the defaults.
    assert governor.options["Major feasibility tolerance"] == 1e-9
    shorthand = yaml_load_typed(schema=ControllerConfig, data="mpc: {solver: osqp}")
    assert shorthand.mpc.backend() == Qp("osqp")
    assert ControllerConfig().mpc.backend() == Qp("daqp")


def test_the_tuned_preset_is_the_paper_with_the_studys_picks():
    from drake_deepmpc.experiments.authority import estimate_learning_authority
    from drake_deepmpc.experiments.config import load_config

    paper, tuned = load_config(), load_config("deep_mpc_tuned.yaml")
    picked = {
        "adaptation_rate": 0.9,
        "buffer_capacity": 200,
        "projection": "l1",
        "training_target": "joint",
        "handover": "continuous",
    }
    assert tuned.controller.learning == replace(paper.controller.learning, **picked)
    assert (tuned.model, tuned.steps) == (paper.model, paper.steps)
    # Its u^a_max is Algorithm 1's with its own solver (daqp), to 4 decimals.
    model = tuned.model.make_model()
    _, ua_max = estimate_learning_authority(
        model, tuned.controller, tuned.authority_estimation
    )
    assert tuned.controller.learning_authority == round(ua_max, 4)
    # The paper's defaults stay the paper's.
    assert tuned.controller.mpc == replace(paper.controller.mpc, solver="daqp")
    assert paper.controller.learning.adaptation_rate == 0.5
    assert paper.controller.learning.projection == "paper"
