import pytest

from drake_deepmpc.config import (
    ControllerConfig,
    ExperimentConfig,
    LearningConfig,
    ReferenceGovernorConfig,
    TrackingMpcConfig,
    load_config,
    replace,
    validate_controller_config,
)


def test_packaged_paper_config_is_the_default():
    assert load_config() == ExperimentConfig()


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
        (dict(mpc=TrackingMpcConfig(sqp_iterations=0)), "mpc.sqp_iterations"),
        (dict(mpc=TrackingMpcConfig(sqp_tolerance=-1.0)), "mpc.sqp_tolerance"),
        (dict(governor=ReferenceGovernorConfig(solver="osqp")), "governor.solver"),
        (dict(governor=ReferenceGovernorConfig(tightening=1.5)), "governor.tightening"),
        (
            dict(learning=LearningConfig(adaptation_rate=1.0)),
            "learning.adaptation_rate",
        ),
        (dict(learning=LearningConfig(transfer_delay=0)), "learning.transfer_delay"),
        (dict(learning=LearningConfig(buffer_capacity=0)), "learning.buffer_capacity"),
    ],
)
def test_invalid_controller_config_names_the_field(robot, change, field):
    config = replace(ControllerConfig(), **change)
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        validate_controller_config(config, robot)
