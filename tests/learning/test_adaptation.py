import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.learning.adaptation import (
    learning_control_bound,
    make_projection,
    project_columns,
    projection_bound,
    update_output_layer,
)
from drake_deepmpc.learning.disturbance_bounds import estimate_disturbance_bounds
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.learning.training import (
    TrainingSettings,
    feature_loss,
    train_hidden_layers,
    train_jointly,
)


def test_update_law_matches_a_hand_computation():
    K = np.array([[0.1, -0.2], [0.0, 0.3], [0.5, 0.0]])
    phi = np.array([1.0, 0.5, -0.5])  # ||φ||² = 1.5
    utilde = np.array([2.0, -1.0])
    params = 0.5
    expected = K + (0.5 / 1.5) * np.array([[2.0, -1.0], [1.0, -0.5], [-1.0, 0.5]])
    np.testing.assert_allclose(update_output_layer(K, phi, utilde, params), expected)


def test_update_law_moves_the_learning_control_towards_minus_h():
    # On the same features, −K_tᵀφ = (1 − θ)·u^a_{t−1} − θ·h: ũ shrinks by (1 − θ).
    rng = np.random.default_rng(0)
    K = rng.normal(size=(5, 2))
    phi = np.concatenate([[1.0], np.tanh(rng.normal(size=4))])
    h = rng.normal(size=2)
    ua = -K.T @ phi
    K_new = update_output_layer(K, phi, ua + h, 0.5)
    np.testing.assert_allclose(-K_new.T @ phi + h, 0.5 * (ua + h))


def test_projection_bound_eq16_for_the_paper():
    assert projection_bound(0.6, 2, 4) == pytest.approx(0.6 / np.sqrt(2 * 2))
    assert learning_control_bound(0.6, 2, 4) == pytest.approx(0.3 * np.sqrt(5))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.lists(st.floats(-10, 10), min_size=10, max_size=10),
    st.floats(0.01, 5.0),
)
def test_projection_keeps_columns_within_the_bound(values, bound):
    K_bar = np.array(values).reshape(5, 2)
    K, active = project_columns(K_bar, bound)
    norms = np.linalg.norm(K, axis=0)
    assert np.all(norms <= bound * (1 + 1e-12))
    # Inside up to rounding (see the next test), the column is kept as it is.
    inside = np.linalg.norm(K_bar, axis=0) <= bound * (1 + 20 * np.finfo(float).eps)
    np.testing.assert_array_equal(K[:, inside], K_bar[:, inside])  # identity inside
    np.testing.assert_array_equal(active, ~inside)
    # A scaled column keeps its direction and lands on the bound.
    for i in np.flatnonzero(active):
        expected = K_bar[:, i] * bound / np.linalg.norm(K_bar[:, i])
        # A subnormal entry (5e-324) scaled may round to 0 either way.
        np.testing.assert_allclose(K[:, i], expected, atol=1e-300)


@pytest.mark.parametrize("kind", ["paper", "l1"])
def test_projecting_twice_changes_no_bit(kind):
    # A projected column lies on the boundary only up to rounding; a second
    # projection (e.g. of a network handed to the next episode) must keep it.
    projection = make_projection(kind, 0.6, 2, 4)
    rng = np.random.default_rng(1)
    moved = 0
    for _ in range(500):
        K, active = projection.project(rng.normal(scale=2.0, size=(5, 2)))
        moved += int(active.any())
        again, active_again = projection.project(K)
        np.testing.assert_array_equal(again, K)
        assert not active_again.any()
    assert moved > 400


def test_features_start_with_one_and_are_bounded():
    network = FeatureNetwork(5, (8, 12, 4))
    assert network.num_parameters == 5 * 8 + 8 + 8 * 12 + 12 + 12 * 4 + 4
    params = network.initial_parameters(0)
    X = np.random.default_rng(0).normal(scale=3, size=(20, 5))
    phi = network.features_rows(params, X)
    assert phi.shape == (20, 5)
    np.testing.assert_array_equal(phi[:, 0], 1.0)
    assert np.all(np.abs(phi[:, 1:]) <= 1)
    np.testing.assert_array_equal(network.initial_parameters(0), params)
    assert not np.array_equal(network.initial_parameters(1), params)


def test_trainer_with_frozen_output_layer_reduces_the_loss():
    network = FeatureNetwork(5, (8, 12, 4))
    rng = np.random.default_rng(7)
    params = network.initial_parameters(0)
    K = rng.normal(size=(5, 2))
    X = rng.uniform(-1, 1, size=(40, 5))
    labels = np.stack([np.sin(2 * X[:, 0]), np.cos(X[:, 2]) - X[:, 1]], axis=1)

    def train():
        return train_hidden_layers(
            network, params, K, X, labels, TrainingSettings(300, 16, 0.01, (0, 1))
        )

    before = feature_loss(network, params, K, X, labels)
    trained = train()
    assert feature_loss(network, trained, K, X, labels) < 0.8 * before
    np.testing.assert_array_equal(trained, train())  # seeded minibatches


def test_algorithm1_recovers_a_known_bound(robot):
    rng = np.random.default_rng(5)
    trajectories = []
    largest_wa, largest_w = 0.0, 0.0
    for _ in range(3):
        states = [rng.uniform(robot.state_lower, robot.state_upper)]
        inputs = []
        for _ in range(20):
            x, u = states[-1], rng.uniform(-5, 5, size=2)
            wa = rng.uniform(-1.5, 1.5, size=2)  # a matched disturbance, known
            largest_wa = max(largest_wa, np.max(np.abs(wa)))
            largest_w = max(largest_w, np.linalg.norm(robot.g(x) @ wa))
            states.append(robot.nominal_dynamics(x, u) + robot.g(x) @ wa)
            inputs.append(u)
        trajectories.append((np.array(states), np.array(inputs)))
    w_max, ua_max = estimate_disturbance_bounds(trajectories, robot)
    assert ua_max == pytest.approx(largest_wa, abs=1e-9)
    assert w_max == pytest.approx(largest_w, abs=1e-12)


@pytest.mark.parametrize(
    "states, inputs, message",
    [
        ((5, 5), (3, 2), "trajectory 0 has 5 states and 3 inputs; allowed: one more"),
        ((3, 5), (4, 2), "trajectory 0 has 3 states and 4 inputs"),
        ((0, 5), (0, 2), "0 states and 0 inputs; allowed: .* at least one"),
        ((3, 4), (2, 2), r"states have shape \(3, 4\); expected \(samples, 5\)"),
        ((3, 5), (2,), r"inputs have shape \(2,\); expected \(samples, 2\)"),
    ],
)
def test_algorithm1_rejects_inconsistent_trajectories(robot, states, inputs, message):
    with pytest.raises(ValueError, match=message):
        estimate_disturbance_bounds([(np.zeros(states), np.zeros(inputs))], robot)


@pytest.fixture(scope="module")
def tube_run(robot, controller_config, governor):
    """A few samples of the paper's tube-MPC loop on the true plant."""
    controller = build_tube_mpc_controller(
        robot, controller_config, reference_plan=governor.default_plan
    )
    loop = build_closed_loop(robot, controller)
    return loop, simulate(loop, 6)


def test_algorithm1_reads_a_simulation_log(robot, tube_run):
    _, log = tube_run
    # The plant is eq. (1), so w^a_j = h(x_j), which the loop logs.
    expected = estimate_disturbance_bounds([(log.states, log["control"])], robot)
    assert expected[1] == pytest.approx(np.max(np.abs(log["disturbance"])), abs=1e-9)
    assert estimate_disturbance_bounds(log, robot) == expected
    assert estimate_disturbance_bounds([log, log], robot) == expected


def test_algorithm1_reads_logs_with_equal_counts(robot, tube_run):
    loop, log = tube_run
    x_log = loop.loggers["state"].FindLog(log.context)
    u_log = loop.loggers["control"].FindLog(log.context)
    assert x_log.num_samples() == u_log.num_samples() == 6  # no x_6 logged
    # x_0..x_5 and u_0..u_4: the transitions j = 0..4 of the run.
    expected = estimate_disturbance_bounds(
        [(log.states[:6], log["control"][:5])], robot
    )
    assert expected[1] == pytest.approx(
        np.max(np.abs(log["disturbance"][:5])), abs=1e-9
    )
    assert estimate_disturbance_bounds([(x_log, u_log)], robot) == expected
    arrays = (x_log.data().T, u_log.data().T)
    assert estimate_disturbance_bounds([arrays], robot) == expected


def test_initial_parameters_are_torch_linear_init_bit_for_bit():
    import torch

    network = FeatureNetwork(5, (8, 12, 4))
    generator = torch.Generator().manual_seed(7)
    pieces = []
    for rows, cols in [(8, 5), (12, 8), (4, 12)]:
        bound = 1.0 / np.sqrt(cols)
        for shape in ((rows, cols), (rows,)):
            u = torch.rand(shape, generator=generator, dtype=torch.float64)
            pieces.append(((2 * u - 1) * bound).reshape(-1))
    np.testing.assert_array_equal(
        network.initial_parameters(7), torch.cat(pieces).numpy()
    )


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    values=st.lists(st.floats(-50, 50), min_size=10, max_size=10),
    features=st.lists(st.floats(-1, 1), min_size=4, max_size=4),
    ua_max=st.floats(0.01, 9.0),
)
def test_l1_projection_bounds_the_learning_control_by_the_authority(
    values, features, ua_max
):
    """For every K̄ and every feature vector the network can output
    (φ_0 = 1, tanh units in [−1, 1]), ||−Kᵀφ||_inf <= u^a_max."""
    projection = make_projection("l1", ua_max, 2, 4)
    K, active = projection.project(np.reshape(values, (5, 2)))
    phi = np.concatenate([[1.0], features])
    assert np.max(np.abs(K.T @ phi)) <= ua_max * (1 + 1e-12)
    assert np.all(np.abs(K).sum(axis=0) <= ua_max * (1 + 1e-12))
    K_bar = np.reshape(values, (5, 2))
    inside = np.abs(K_bar).sum(axis=0) <= ua_max
    np.testing.assert_array_equal(active, ~inside)
    np.testing.assert_array_equal(K[:, inside], K_bar[:, inside])
    # The Euclidean projection onto a convex set: nothing in the ball is closer.
    for i in np.flatnonzero(active):
        assert np.abs(K[:, i]).sum() == pytest.approx(ua_max)
        rng = np.random.default_rng(i)
        for _ in range(20):
            other = rng.uniform(-1, 1, 5)
            other *= ua_max / max(np.abs(other).sum(), ua_max)
            assert (
                np.linalg.norm(K_bar[:, i] - K[:, i])
                <= np.linalg.norm(K_bar[:, i] - other) + 1e-9
            )


@pytest.mark.parametrize("kind", ["paper", "l1"])
def test_an_authority_of_zero_projects_every_column_to_zero(kind):
    K_bar = np.arange(10.0).reshape(5, 2) - 4.0
    K, active = make_projection(kind, 0.0, 2, 4).project(K_bar)
    np.testing.assert_array_equal(K, np.zeros_like(K_bar))
    np.testing.assert_array_equal(active, [True, True])
    K, active = make_projection(kind, 0.0, 2, 4).project(np.zeros((5, 2)))
    np.testing.assert_array_equal(K, np.zeros((5, 2)))
    np.testing.assert_array_equal(active, [False, False])


def test_the_l1_bound_is_reached_and_the_paper_one_is_not():
    ua_max = 3.0
    K_bar = np.zeros((5, 2))
    K_bar[0] = [10.0, -10.0]  # all weight on the bias
    phi = np.array([1.0, 0.3, -0.2, 0.9, -0.5])
    l1 = make_projection("l1", ua_max, 2, 4)
    K, _ = l1.project(K_bar)
    np.testing.assert_allclose(np.abs(K.T @ phi), ua_max)
    assert l1.learning_control_bound == ua_max
    paper = make_projection("paper", ua_max, 2, 4)
    K, _ = paper.project(K_bar)
    np.testing.assert_allclose(np.abs(K.T @ phi), ua_max / 2)  # W̄ = u^a_max/2
    assert paper.learning_control_bound == pytest.approx(ua_max * np.sqrt(5) / 2)
    with pytest.raises(ValueError, match="projection"):
        make_projection("linf", ua_max, 2, 4)


@pytest.mark.parametrize("kind", ["paper", "l1"])
def test_joint_training_fits_better_and_keeps_k_in_the_projection_set(kind):
    network = FeatureNetwork(5, (8, 12, 4))
    rng = np.random.default_rng(7)
    params = network.initial_parameters(0)
    projection = make_projection(kind, 3.0, 2, 4)
    K = projection.project(rng.normal(size=(5, 2)))[0]
    X = rng.uniform(-1, 1, size=(40, 5))
    labels = np.stack([np.sin(2 * X[:, 0]), np.cos(X[:, 2]) - X[:, 1]], axis=1)
    settings = TrainingSettings(300, 16, 0.01, (0, 1))
    trained, K_trained = train_jointly(
        network, params, K, X, labels, settings, projection.project
    )
    frozen = train_hidden_layers(network, params, K, X, labels, settings)
    joint_loss = feature_loss(network, trained, K_trained, X, labels)
    assert joint_loss < feature_loss(network, frozen, K, X, labels)
    assert np.all(projection.norms(K_trained) <= projection.radius * (1 + 1e-12))
    again = train_jointly(network, params, K, X, labels, settings, projection.project)
    np.testing.assert_array_equal(trained, again[0])  # seeded minibatches
    np.testing.assert_array_equal(K_trained, again[1])


def test_algorithm1_takes_one_pair_of_arrays(robot, tube_run):
    _, log = tube_run
    pair = (log.states, log["control"])
    assert estimate_disturbance_bounds(pair, robot) == estimate_disturbance_bounds(
        [pair], robot
    )
