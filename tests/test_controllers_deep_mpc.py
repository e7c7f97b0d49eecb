import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import (
    TubeMpcController,
    build_deep_mpc_controller,
    build_tube_mpc_controller,
)
from drake_deepmpc.experiments.plain_loop import run_plain_loop
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.metrics import learning_metrics
from drake_deepmpc.systems.adaptive_output_layer import (
    LearningDiagnostics,
)
from drake_deepmpc.systems.replay_buffer import BufferDiagnostics
from tests.fixtures import feedthroughs, output_layer, paper_controller, paper_learning

STEPS = 45  # trainings at T_1 = 20 and T_2 = 40
LEARNING = paper_learning(sgd_iterations=40, buffer_capacity=20)


def _deep_config(learning):
    return replace(paper_controller(), learning_authority=3.0, learning=learning)


def _deep_loop(robot, config):
    return build_closed_loop(robot, build_deep_mpc_controller(robot, config))


@pytest.fixture(scope="module")
def deep_config():
    return _deep_config(LEARNING)


@pytest.fixture(scope="module")
def deep_loop(robot, deep_config):
    return _deep_loop(robot, deep_config)


@pytest.fixture(scope="module")
def deep_log(deep_loop):
    return simulate(deep_loop, STEPS)


def _version(log):
    return LearningDiagnostics(log["learning_diagnostics"].T).feature_version


def test_control_is_direct_feedthrough_of_state(deep_loop):
    controller = deep_loop.controller
    assert controller.HasDirectFeedthrough(
        controller.GetInputPort("state").get_index(),
        controller.GetOutputPort("control").get_index(),
    )


def test_learning_control_starts_at_zero_and_sums_into_control(deep_log):
    np.testing.assert_array_equal(deep_log["learning_control"][0], 0.0)
    np.testing.assert_allclose(
        deep_log["control"], deep_log["learning_control"] + deep_log["mpc_control"]
    )


def test_new_hidden_layers_reach_the_loop_at_t_j(deep_log):
    version = _version(deep_log)
    # T_1 = 20, delay 1: φ_1 is used from t_1 = 21, φ_2 from t_2 = 41.
    np.testing.assert_array_equal(version[:21], 0)
    np.testing.assert_array_equal(version[21:41], 1)
    np.testing.assert_array_equal(version[41:], 2)


def test_transfer_delay_is_configurable(robot):
    config = replace(
        paper_controller(),
        learning_authority=3.0,
        learning=replace(LEARNING, transfer_delay=3),
    )
    loop = build_closed_loop(robot, build_deep_mpc_controller(robot, config))
    version = _version(simulate(loop, 26))
    np.testing.assert_array_equal(version[:23], 0)
    np.testing.assert_array_equal(version[23:], 1)


def test_diagram_equals_a_plain_python_algorithm3_loop(robot, deep_config, deep_log):
    plain = run_plain_loop(robot, deep_config, STEPS)
    np.testing.assert_allclose(deep_log.states, plain.states, rtol=0, atol=1e-8)
    np.testing.assert_allclose(deep_log["control"], plain.controls, rtol=0, atol=1e-8)
    assert plain.mpc_failures == 0


def test_two_contexts_interleaved_equal_separate_runs(deep_loop, deep_log):
    diagram = deep_loop.diagram
    contexts = [diagram.CreateDefaultContext() for _ in range(2)]
    simulators = [Simulator(diagram, c) for c in contexts]
    x0 = deep_loop.plant.GetMyContextFromRoot(contexts[1])
    x0 = x0.get_discrete_state_vector().CopyToVector()
    other = x0 + np.array([0.05, 0.05, -0.05, 0.0, 0.1])
    deep_loop.plant.GetMyMutableContextFromRoot(contexts[1]).SetDiscreteState(other)
    for s in simulators:
        s.Initialize()
    Ts = deep_loop.time_step
    for k in range(STEPS):
        for s in simulators:  # interleave the two runs sample by sample
            s.AdvanceTo((k + 0.5) * Ts)
    log0 = deep_loop.loggers["control"].FindLog(contexts[0]).data().T
    np.testing.assert_array_equal(log0, deep_log["control"])
    separate = diagram.CreateDefaultContext()
    deep_loop.plant.GetMyMutableContextFromRoot(separate).SetDiscreteState(other)
    alone = simulate(deep_loop, STEPS, separate)
    log1 = deep_loop.loggers["control"].FindLog(contexts[1]).data().T
    np.testing.assert_array_equal(log1, alone["control"])


def test_fresh_context_reproduces_bit_for_bit(deep_loop, deep_log):
    again = simulate(deep_loop, STEPS)
    np.testing.assert_array_equal(again.states, deep_log.states)
    np.testing.assert_array_equal(
        again["learning_control"], deep_log["learning_control"]
    )


@pytest.mark.parametrize(
    "learning",
    [dict(background_training=False), dict(training_worker="process")],
    ids=["in the sample", "in a worker process"],
)
def test_where_training_runs_changes_no_result(robot, deep_config, deep_log, learning):
    assert deep_config.learning.background_training  # the default: a thread
    assert deep_config.learning.training_worker == "thread"
    config = replace(deep_config, learning=replace(LEARNING, **learning))
    loop = build_closed_loop(robot, build_deep_mpc_controller(robot, config))
    log = simulate(loop, STEPS)
    np.testing.assert_array_equal(log.states, deep_log.states)


def test_zero_authority_deep_mpc_is_exactly_tube_mpc(robot):
    config = replace(paper_controller(), learning_authority=0.0, learning=LEARNING)
    deep = simulate(
        build_closed_loop(robot, build_deep_mpc_controller(robot, config)), 25
    )
    tube = simulate(
        build_closed_loop(robot, build_tube_mpc_controller(robot, config)), 25
    )
    np.testing.assert_array_equal(deep["learning_control"], 0.0)
    np.testing.assert_array_equal(deep.states, tube.states)
    np.testing.assert_array_equal(deep["control"], tube["control"])


def test_learning_disabled_builds_the_tube_controller(robot):
    config = replace(paper_controller(), learning=replace(LEARNING, enabled=False))
    controller = build_deep_mpc_controller(robot, config)
    assert isinstance(controller, TubeMpcController)


def test_update_law_uses_the_previous_sample(robot, deep_config, deep_log):
    """Eq. (14) from the logs: ũ_{t−1} = g†(x_t − f̄(x_{t−1}, u^m_{t−1})) equals
    u^a_{t−1} + h(x_{t−1}), and K_t = Proj(K_{t−1} + θ/||φ||² φ ũᵀ) with
    φ = φ_{j−1}(x_{t−1}), the features in use at t−1, also at t_1 = 21."""
    utilde = deep_log["apparent_disturbance"]
    expected = deep_log["learning_control"][:-1] + deep_log["disturbance"][:-1]
    np.testing.assert_allclose(utilde[1:], expected, atol=1e-12)
    network = FeatureNetwork(5, deep_config.learning.hidden_sizes)
    params0 = network.initial_parameters(deep_config.learning.seed)
    layer = output_layer(robot, deep_config, network, params0)
    K = deep_log["output_layer"].reshape(-1, 5, 2)
    for t in (5, 21):  # an ordinary sample, and the first transfer t_1
        phi = network.features(params0, deep_log.states[t - 1])
        K_bar = K[t - 1] + 0.5 / (phi @ phi) * np.outer(phi, utilde[t])
        scale = np.minimum(1.0, layer.bound / np.linalg.norm(K_bar, axis=0))
        np.testing.assert_allclose(K[t], K_bar * scale, atol=1e-12)


def test_disturbance_labels_diagram_equals_its_plain_loop(robot):
    config = replace(
        paper_controller(),
        learning_authority=3.0,
        learning=replace(LEARNING, labels="disturbance", projection="l1"),
    )
    log = simulate(
        build_closed_loop(robot, build_deep_mpc_controller(robot, config)), 25
    )
    plain = run_plain_loop(robot, config, 25)
    np.testing.assert_allclose(log.states, plain.states, rtol=0, atol=1e-8)
    assert np.max(np.abs(log["learning_control"])) <= 3.0 + 1e-12
    np.testing.assert_array_equal(_version(log)[21:], 1)  # a round trained on it


# φ moves about 1000 times less per sample than x: ε = 1e-3 would keep
# only a few points (docs/learning.md).
FEATURES = replace(LEARNING, selection="features", novelty_threshold=1e-6)


@pytest.fixture(scope="module")
def features_config():
    return _deep_config(FEATURES)


@pytest.fixture(scope="module")
def features_loop(robot, features_config):
    return _deep_loop(robot, features_config)


@pytest.fixture(scope="module")
def features_log(features_loop):
    return simulate(features_loop, STEPS)


def test_features_selection_diagram_equals_its_plain_loop(
    robot, features_config, features_log, deep_log
):
    # The buffer's φ comes from the trainer's offer, the layer's from its own
    # switch at t_j: the plain loop selects on the layer's.
    plain = run_plain_loop(robot, features_config, STEPS)
    np.testing.assert_allclose(features_log.states, plain.states, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(_version(features_log)[41:], 2)
    # The buffers differ, so the second round trains on other points.
    assert not np.array_equal(features_log.states, deep_log.states)
    np.testing.assert_array_equal(features_log.states[:22], deep_log.states[:22])


def test_features_selection_reruns_bit_for_bit(features_loop, features_log):
    again = simulate(features_loop, STEPS)
    for name in ("learning_control", "output_layer", "buffer_diagnostics"):
        np.testing.assert_array_equal(again[name], features_log[name])
    np.testing.assert_array_equal(again.states, features_log.states)


def test_buffer_diagnostics_are_logged_and_raised_by_selection(features_log, deep_log):
    state, features = (
        BufferDiagnostics(log["buffer_diagnostics"].T)
        for log in (deep_log, features_log)
    )
    np.testing.assert_array_equal(state.count[[0, 1, 2]], [0, 1, 2])
    np.testing.assert_array_equal(state.sigma_min_states[:5], 0.0)  # d = 5
    assert state.count[-1] == features.count[-1] == LEARNING.buffer_capacity
    # Each selection keeps the points that span its own columns best.
    assert features.sigma_min_features[-1] > state.sigma_min_features[-1]
    assert state.sigma_min_states[-1] > features.sigma_min_states[-1]


def test_selection_changes_no_feedthrough(robot, deep_loop, features_loop):
    """The buffer reads θ from the trainer (no feedthrough): the controller's
    direct feedthroughs are the same with either selection, state → control
    among them, and the closed loops build (no algebraic loop)."""

    state, features = (
        feedthroughs(loop.controller) for loop in (deep_loop, features_loop)
    )
    assert state == features
    assert ("state", "control") in state
    assert not any(output == "buffer_diagnostics" for _, output in state)


def test_learning_metrics_report_the_buffer_sigma_min(robot, deep_log, deep_loop):
    layer = deep_loop.controller.layer()
    metrics = learning_metrics(deep_log, 3.0, layer.projection)
    buffer = BufferDiagnostics(deep_log["buffer_diagnostics"].T)
    assert metrics["buffer_sigma_min_states_final"] == buffer.sigma_min_states[-1] > 0
    assert metrics["buffer_sigma_min_features_median"] == np.median(
        buffer.sigma_min_features
    )
