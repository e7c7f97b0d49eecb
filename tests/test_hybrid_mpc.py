"""The hybrid controller: the learned map plus a one-step observer on its
miss, on fixed inputs and in closed loop."""

import numpy as np
import pytest
from feedthrough import feedthroughs
from paper import paper_controller, paper_learning, paper_mpc

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    replace,
)
from drake_deepmpc.controllers import (
    CONTROLLERS,
    HybridMpcController,
    build_deep_mpc_controller,
    build_hybrid_mpc_controller,
    build_observer_mpc_controller,
)
from drake_deepmpc.experiments.config import ExperimentConfig
from drake_deepmpc.experiments.paper import run_episodes
from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics
from drake_deepmpc.systems.hybrid_learning_control import HybridLearningControl

UA_MAX = 3.0
STEPS = 60


def test_the_sum_is_clipped_and_the_residual_leaves_out_the_map():
    system = HybridLearningControl(2, UA_MAX)
    context = system.CreateDefaultContext()
    for name, value in [
        ("map_control", [1.0, -2.5]),
        ("observer_control", [0.5, -1.0]),
        ("control", [4.0, -6.0]),
    ]:
        system.GetInputPort(name).FixValue(context, np.array(value))
    ua = system.GetOutputPort("learning_control").Eval(context)
    np.testing.assert_array_equal(ua, [1.5, -3.0])  # −3.5 clipped at −u^a_max
    observer_part = system.GetOutputPort("observer_part").Eval(context)
    np.testing.assert_array_equal(observer_part, [0.5, -0.5])
    residual = system.GetOutputPort("residual_control").Eval(context)
    np.testing.assert_array_equal(residual, [3.0, -3.5])
    assert feedthroughs(system) == {
        ("map_control", "learning_control"),
        ("observer_control", "learning_control"),
        ("map_control", "observer_part"),
        ("observer_control", "observer_part"),
        ("map_control", "residual_control"),
        ("control", "residual_control"),
    }


def _config(**learning):
    return replace(
        paper_controller(),
        learning_authority=UA_MAX,
        mpc=paper_mpc(solver="daqp"),
        learning=paper_learning(projection="l1", **learning),
    )


@pytest.fixture(scope="module")
def runs(robot):
    config = _config()
    logs = {}
    for name, build in [
        ("hybrid", build_hybrid_mpc_controller),
        ("deep", build_deep_mpc_controller),
        ("observer", build_observer_mpc_controller),
    ]:
        loop = build_closed_loop(robot, build(robot, config))
        logs[name] = (loop, simulate(loop, STEPS))
    return logs


def _rms(log):
    error = log.states[:-1] - log["state_reference"][:, :5]
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def test_the_hybrid_is_a_typed_diagram_with_its_parts(runs):
    loop, _ = runs["hybrid"]
    controller = loop.controller
    assert isinstance(controller, HybridMpcController)
    assert CONTROLLERS["hybrid"] is build_hybrid_mpc_controller
    assert controller.observer().get_name() == "disturbance_observer"
    assert controller.hybrid().get_name() == "hybrid_learning_control"
    for port in ("map_control", "observer_part", "disturbance_estimate"):
        assert controller.HasOutputPort(port)


def test_u_a_is_the_two_parts_inside_the_authority(runs):
    _, log = runs["hybrid"]
    ua, learned, observed = (
        log[name] for name in ("learning_control", "map_control", "observer_part")
    )
    np.testing.assert_allclose(ua, learned + observed, rtol=0, atol=1e-12)
    assert np.max(np.abs(ua)) <= UA_MAX
    assert np.max(np.abs(learned[1:])) > 0.1 and np.max(np.abs(observed[1:])) > 0.1
    assert np.max(np.abs(log["control"])) <= 10.0 + 1e-9


def test_the_map_keeps_learning_the_disturbance(runs, robot):
    """The map's update law sees its own error: ũ_{t−1} = h(x_{t−1}) +
    u^map_{t−1}, the disturbance the observer's part does not enter."""
    _, log = runs["hybrid"]
    h = np.array([robot.h(x) for x in log.states[:-2]])
    expected = h + log["map_control"][:-1]
    np.testing.assert_allclose(
        log["apparent_disturbance"][1:], expected, rtol=0, atol=1e-9
    )
    training = TrainingDiagnostics(log["training_diagnostics"][-1])
    assert training.released >= 2 and training.rejected == 0
    K = log["output_layer"]
    assert np.linalg.norm(K[-1]) > 0.1


def test_the_hybrid_tracks_better_than_either_part_alone(runs):
    hybrid, deep, observer = (_rms(runs[name][1]) for name in ("hybrid", "deep",
                                                               "observer"))  # fmt: skip
    assert hybrid < observer and hybrid < deep


def test_run_episodes_hands_the_hybrids_map_to_the_next_episode():
    config = ExperimentConfig(steps=25, controller=_config(training_period=10))
    runs = run_episodes(config, 2, controllers=["hybrid"])
    first, second = (run["hybrid"] for run in runs)
    assert second.log["learning_control"][0].any()  # the learned map acts at once
    assert not first.log["map_control"][0].any()
    assert {"map_part_rms", "observer_part_rms", "utilde_rms"} <= set(second.metrics)


def test_the_oracle_cancels_the_true_disturbance(robot, runs):
    from drake_deepmpc.controllers import build_oracle_mpc_controller

    loop = build_closed_loop(robot, build_oracle_mpc_controller(robot, _config()))
    log = simulate(loop, STEPS)
    h = np.array([robot.h(x) for x in log.states[:-1]])
    np.testing.assert_allclose(log["disturbance"], h, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(
        log["learning_control"], np.clip(-log["disturbance"], -UA_MAX, UA_MAX)
    )
    assert _rms(log) < _rms(runs["hybrid"][1])
