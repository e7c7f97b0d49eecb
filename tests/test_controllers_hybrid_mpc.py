"""The hybrid controller: the learned map plus a one-step observer on its
miss, on fixed inputs and in closed loop."""

import numpy as np
import pytest

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    ObserverConfig,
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
from drake_deepmpc.systems.adaptive_output_layer import LearningDiagnostics
from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics
from drake_deepmpc.systems.hybrid_learning_control import HybridLearningControl
from tests.fixtures import feedthroughs, paper_controller, paper_learning, paper_mpc

UA_MAX = 3.0
STEPS = 60


def test_the_sum_is_clipped_once_and_the_residual_leaves_out_the_map():
    system = HybridLearningControl(2, UA_MAX)
    context = system.CreateDefaultContext()
    for name, value in [
        ("map_control", [1.0, -2.5]),
        ("disturbance_estimate", [4.0, 1.0]),
        ("control", [4.0, -6.0]),
    ]:
        system.GetInputPort(name).FixValue(context, np.array(value))
    ua = system.GetOutputPort("learning_control").Eval(context)
    # clip(map − ŵ): 1 − 4 = −3 (clipping −ŵ first would give 1 − 3 = −2),
    # −3.5 clipped at −u^a_max.
    np.testing.assert_array_equal(ua, [-3.0, -3.0])
    observer_part = system.GetOutputPort("observer_part").Eval(context)
    np.testing.assert_array_equal(observer_part, [-4.0, -0.5])
    residual = system.GetOutputPort("residual_control").Eval(context)
    np.testing.assert_array_equal(residual, [3.0, -3.5])
    assert feedthroughs(system) == {
        ("map_control", "learning_control"),
        ("disturbance_estimate", "learning_control"),
        ("map_control", "observer_part"),
        ("disturbance_estimate", "observer_part"),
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
    ua, learned, estimate = (
        log[name]
        for name in ("learning_control", "map_control", "disturbance_estimate")
    )
    np.testing.assert_array_equal(ua, np.clip(learned - estimate, -UA_MAX, UA_MAX))
    np.testing.assert_array_equal(log["observer_part"], ua - learned)
    assert np.max(np.abs(learned[1:])) > 0.1 and np.max(np.abs(estimate[1:])) > 0.01
    assert np.max(np.abs(log["control"])) <= 10.0 + 1e-9


def test_the_observer_estimates_what_the_updated_map_misses(robot):
    """ŵ_t = (1 − γ)(ŵ_{t−1} − δ_t) + γ (h(x_{t−1}) − K_tᵀφ(x_{t−1})), δ_t =
    (K_t − K_{t−1})ᵀφ(x_{t−1}): the observer of the map K_t has after its
    update at t, recomputed here from the true h, the logged K_t and the
    network's features."""
    gain, steps = 0.5, 20
    config = replace(_config(adaptation_rate=0.9), observer=ObserverConfig(gain=gain))
    controller = build_hybrid_mpc_controller(robot, config)
    log = simulate(build_closed_loop(robot, controller), steps)
    network = controller.layer().network
    params = network.initial_parameters(config.learning.seed)
    assert not LearningDiagnostics(log["learning_diagnostics"].T).feature_version.any()
    m = robot.num_inputs
    K = log["output_layer"].reshape(steps, -1, m)
    expected = np.zeros(m)
    for t in range(1, steps):
        phi = network.features(params, log.states[t - 1])
        correction = (K[t] - K[t - 1]).T @ phi
        miss = log["disturbance"][t - 1] - K[t].T @ phi
        expected = (1 - gain) * (expected - correction) + gain * miss
        np.testing.assert_allclose(
            log["disturbance_estimate"][t], expected, rtol=0, atol=1e-9
        )


def test_no_error_is_corrected_twice_in_the_first_samples(runs):
    """x_0 and x_1 are those of the observer alone (u^a_0 = 0 in both): the
    map's update at t = 1 corrects part of h(x_0), the observer the rest, so
    |h(x_t) + u^a_t| is that of the observer alone (a hybrid that counted
    the map's correction again left 0.67 at t = 1 against the observer's
    0.18)."""
    error = {}
    for name in ("hybrid", "observer"):
        log = runs[name][1]
        residual = log["disturbance"] + log["learning_control"]
        error[name] = np.max(np.abs(residual), axis=1)
    np.testing.assert_array_equal(
        runs["hybrid"][1].states[:2], runs["observer"][1].states[:2]
    )
    assert np.all(error["hybrid"][1:3] <= error["observer"][1:3] + 0.01)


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


def test_the_hybrid_tracks_better_than_either_part_alone_once_the_map_learned():
    """Episode 1 from fresh features: the observer on the map's miss is the
    observer (no worse); episode 2, the map carried over, beats both."""
    config = ExperimentConfig(steps=STEPS, controller=_config())
    runs = run_episodes(config, 2, controllers=["hybrid", "deep", "observer"])
    first, second = (
        {name: run[name].metrics["tracking_rms"] for name in run} for run in runs
    )
    assert first["hybrid"] <= 1.01 * first["observer"]
    assert second["hybrid"] < 0.9 * second["observer"]
    assert second["hybrid"] < second["deep"]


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
