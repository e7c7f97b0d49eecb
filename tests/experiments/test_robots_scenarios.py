"""Drake's own robots as scenarios: configs, the simulated robot, the CLI."""

import base64
import json
import re

import msgpack
import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.systems.analysis import Simulator

from drake_deepmpc.__main__ import main
from drake_deepmpc.closed_loop import build_closed_loop, set_initial_state, simulate
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import (
    build_deep_mpc_controller,
    build_tube_mpc_controller,
)
from drake_deepmpc.experiments.config import (
    SCENARIOS,
    ExperimentConfig,
    load_config,
)
from drake_deepmpc.experiments.robots import DrakeRobotConfig, QuadrotorConfig
from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel
from drake_deepmpc.visualization import start_meshcat


def _tube_and_deep_runs(config, model, steps):
    """``steps`` samples of tube and Deep MPC on the scenario ``config`` from
    its x_0, training in a thread (no worker process for a short test)."""
    controller_config = replace(
        config.controller,
        learning=replace(config.controller.learning, training_worker="thread"),
    )
    logs = {}
    for name, build in (
        ("tube", build_tube_mpc_controller),
        ("deep", build_deep_mpc_controller),
    ):
        controller = build(model, controller_config, continuous_plant=True)
        loop = build_closed_loop(
            model, controller, plant=config.model.make_plant(model)
        )
        context = loop.diagram.CreateDefaultContext()
        set_initial_state(loop, context, model.initial_state)
        logs[name] = simulate(loop, steps, context)
    return logs


@pytest.mark.parametrize("name", SCENARIOS)
def test_each_packaged_scenario_builds_its_model_and_plant(name):
    config = load_config(name)
    model = config.model.make_model()
    kind = MultibodyPlantModel if name != "quadrotor.yaml" else SystemModel
    assert type(model) is kind
    assert isinstance(config.model, (DrakeRobotConfig, QuadrotorConfig))
    # The robots' derivatives compile: the default, fast on every robot.
    assert model.derivatives == "symbolic"
    config.controller.validate(model)
    plant = config.model.make_plant(model)
    assert plant.num_continuous_states() == model.num_states
    assert plant.GetInputPort("control").size() == model.num_inputs


def test_a_scenario_run_stays_in_the_sets_and_repeats_bit_for_bit():
    config = load_config("pendulum.yaml")
    model = config.model.make_model()
    controller_config = replace(config.controller, learning_authority=0.5)
    logs = []
    for _ in range(2):
        controller = build_deep_mpc_controller(
            model, controller_config, continuous_plant=True
        )
        loop = build_closed_loop(
            model, controller, plant=config.model.make_plant(model)
        )
        context = loop.diagram.CreateDefaultContext()
        set_initial_state(loop, context, model.initial_state)
        logs.append(simulate(loop, 25, context))
    log = logs[0]
    assert max(model.state_violation(x) for x in log.states) == 0.0
    assert np.max(np.abs(log["control"])) <= model.u_max + 1e-9
    assert np.all(log["constraint_diagnostics"][:, 2:] == 0)  # no counted violations
    np.testing.assert_array_equal(log.states, logs[1].states)
    np.testing.assert_array_equal(log["control"], logs[1]["control"])


def test_the_quadrotor_never_pulls_and_learns_its_payload():
    config = load_config("quadrotor.yaml")
    model = config.model.make_model()
    np.testing.assert_array_equal(model.input_lower, np.zeros(4))
    np.testing.assert_array_equal(model.input_upper, np.full(4, 4.0))
    logs = _tube_and_deep_runs(config, model, 120)
    for log in logs.values():
        assert np.min(log["control"]) >= 0.0  # thrust >= 0, every sample
        assert np.max(log["control"]) <= 4.0 + 1e-9
        assert max(model.state_violation(x) for x in log.states) == 0.0
    # The payload makes the tube sag below the point; Deep MPC learns it.
    sag = {name: abs(log.states[-1][2] - 1.5) for name, log in logs.items()}
    assert sag["deep"] < 0.2 * sag["tube"]


def test_initialize_plans_from_a_state_set_in_the_robot():
    config = load_config("pendulum.yaml")
    model = config.model.make_model()
    controller = build_deep_mpc_controller(
        model, config.controller, continuous_plant=True
    )
    loop = build_closed_loop(model, controller, plant=config.model.make_plant(model))
    context = loop.diagram.CreateDefaultContext()
    x0 = model.initial_state + np.array([0.1, 0.2])
    set_initial_state(loop, context, x0)
    Simulator(loop.diagram, context).Initialize()
    governor = loop.controller.governor()
    plan = governor.get_plan(governor.GetMyContextFromRoot(context))
    np.testing.assert_allclose(plan.states[0], x0)


def test_robot_config_errors_name_the_field():
    def load(text):
        text += "\nauthority_estimation: {initial_state_spread: [0.1, 0.1]}"
        config = yaml_load_typed(schema=ExperimentConfig, data=text)
        config.validate()
        return config

    base = (
        "model: !DrakeRobotConfig {file: package://drake/examples/pendulum/"
        "Pendulum.urdf, initial_state: [0, 0], state_setpoint: [0, 0]"
    )
    with pytest.raises(ValueError, match="model.jacobians"):
        load(base + ", jacobians: exact}")
    with pytest.raises(ValueError, match="model.state_lower"):
        load(base + ", state_lower: [0]}")
    with pytest.raises(ValueError, match=r"model.link_mass_scale\['arm'\]"):
        load(base + ", link_mass_scale: {arm: 0}}")
    with pytest.raises(ValueError, match="model.actuator_effects.smoothing_velocity"):
        load(base + ", actuator_effects: {smoothing_velocity: 0}}")
    config = load(
        base + ", state_lower: [-1, -1], state_upper: [1, 1], effort_limits: [1],"
        " actuator_effects: {bias: [0.1, 0.2]}}"
    )
    with pytest.raises(ValueError, match="model.actuator_effects.bias"):
        config.model.make_model()


def test_cli_runs_a_packaged_scenario(tmp_path, capsys):
    html = tmp_path / "robot.html"
    args = ["run", "pendulum.yaml", "--steps", "6", "--out", str(tmp_path)]
    assert main([*args, "--quiet", "--meshcat-html", str(html)]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(metrics) == {"tube", "deep", "observer", "hybrid"}
    for name, values in metrics.items():
        assert values["max_state_violation"] == 0.0
        assert np.load(tmp_path / f"{name}.npz")["states"].shape == (7, 2)
    page = html.read_text()
    # The page embeds the robot's meshes and the recording: larger than an
    # empty scene's.
    assert page.startswith("<!DOCTYPE html>")
    assert len(page) > len(start_meshcat().StaticHtml()) + 10_000


def test_sweep_refuses_a_robot_scenario(capsys):
    assert main(["sweep", "pendulum.yaml", "--quiet"]) == 2
    assert "Drake robot" in capsys.readouterr().err


def _meshcat_commands(html):
    """The Meshcat commands a static page replays: the msgpack payloads of
    its ``fetch("data:application/octet-binary;base64,…")`` calls."""
    payloads = re.findall(
        r'fetch\("data:application/octet-binary;base64,([^"]+)"\)', html
    )
    return [
        msgpack.unpackb(base64.b64decode(p), strict_map_key=False) for p in payloads
    ]


def test_cli_records_the_quadrotor(tmp_path):
    """The page the CLI wrote draws each run's quadrotor (not the skid-steer's
    lane) and flies it through that run's logged positions."""
    html = tmp_path / "quadrotor.html"
    args = ["run", "quadrotor.yaml", "--steps", "5", "--out", str(tmp_path)]
    assert main([*args, "--quiet", "--meshcat-html", str(html)]) == 0
    commands = _meshcat_commands(html.read_text())
    objects = {c["path"] for c in commands if c["type"] == "set_object"}
    assert not any("lane" in path for path in objects)
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    tracks = {a["path"]: a["clip"]["tracks"] for a in animation["animations"]}
    runs = ("tube", "deep", "observer", "hybrid")
    for name in runs:
        for part in ("arm_0", "arm_1", "rotor_0", "rotor_3"):
            assert f"/drake/robots/{name}/body/{part}" in objects
        (position,) = [
            t for t in tracks[f"/drake/robots/{name}/body"] if t["name"] == ".position"
        ]
        flown = np.array([key["value"] for key in position["keys"]])
        logged = np.load(tmp_path / f"{name}.npz")["states"]
        np.testing.assert_array_equal(flown, logged[:, :3])
    assert len(tracks) == len(runs)


def test_the_acrobot_balances_its_biased_elbow_with_deep_mpc():
    """acrobot.yaml: caught 0.05 rad off upright, Deep MPC holds both links
    within 0.1 rad of it over the last 2 s of 4, inside X and U; tube MPC,
    which leaves the elbow motor's friction and bias to its tube, drifts
    away (0.52 rad at the end)."""
    config = load_config("acrobot.yaml")
    model = config.model.make_model()
    error = {}
    for name, log in _tube_and_deep_runs(config, model, config.steps).items():
        assert max(model.state_violation(x) for x in log.states) == 0.0
        assert np.max(np.abs(log["control"])) <= model.u_max + 1e-9
        angles = log.states[:, :2] - model.state_setpoint[:2]
        error[name] = np.max(np.abs(angles[-100:]))
    assert error["deep"] < 0.1
    assert error["tube"] > 3 * error["deep"]
