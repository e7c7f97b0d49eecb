import re

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed

from drake_deepmpc.config import (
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


def test_packaged_paper_config_is_the_default():
    assert load_config() == ExperimentConfig()


def test_the_paper_numbers_have_one_source(robot):
    config = ExperimentConfig()
    assert robot.config == config.model and robot.config.mass == 15.0
    np.testing.assert_array_equal(config.model.initial_state, robot.initial_state)
    assert config.controller.mpc.terminal_weights == [1e5] * 5
    assert config.controller.learning.hidden_sizes == [8, 12, 4]


def test_dumped_config_loads_back_equal():
    config = replace(ExperimentConfig(), steps=7)
    assert yaml_load_typed(schema=ExperimentConfig, data=dump_config(config)) == config


def test_tightening_center_loads_from_yaml_and_defaults_to_the_origin():
    assert ReferenceGovernorConfig().tightening_center == "origin"
    loaded = yaml_load_typed(
        schema=ControllerConfig, data="governor: {tightening_center: box_center}"
    )
    assert loaded.governor.tightening_center == "box_center"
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
    assert ControllerConfig().mpc.backend() == Sqp(qp="daqp")


def test_the_tuned_preset_is_the_paper_with_the_studys_picks():
    from drake_deepmpc.experiments.authority import estimate_learning_authority
    from drake_deepmpc.experiments.config import load_config, make_model

    paper, tuned = load_config(), load_config("deep_mpc_tuned.yaml")
    picked = {
        "adaptation_rate": 0.9,
        "projection": "l1",
        "training_target": "joint",
        "handover": "continuous",
    }
    assert tuned.controller.learning == replace(paper.controller.learning, **picked)
    assert (tuned.model, tuned.steps) == (paper.model, paper.steps)
    # Its u^a_max is Algorithm 1's with its own solver (daqp), to 4 decimals.
    model = make_model(tuned.model)
    _, ua_max = estimate_learning_authority(
        model, tuned.controller, tuned.authority_estimation
    )
    assert tuned.controller.learning_authority == round(ua_max, 4)
    # The paper's defaults stay the paper's.
    assert paper.controller.learning.adaptation_rate == 0.5
    assert paper.controller.learning.projection == "paper"
