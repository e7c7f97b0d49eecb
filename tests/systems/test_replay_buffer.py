"""The replay buffer: singular-value-maximizing selection, and the system on
fixed inputs."""

from functools import partial

import numpy as np
import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.learning.experience_selection import min_singular_value, rank_margin
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.systems.adaptive_output_layer import HiddenParameters
from drake_deepmpc.systems.replay_buffer import (
    BufferContents,
    BufferDiagnostics,
    record,
)
from tests.fixtures import feedthroughs, paper_controller, paper_learning, replay_buffer


def _buffer(robot, config):
    """The system, on the built-in MLP of the config's hidden_sizes."""
    network = FeatureNetwork(robot.num_states, config.learning.hidden_sizes)
    return replay_buffer(robot, config, network)


def test_selection_never_decreases_sigma_min_and_respects_capacity():
    rng = np.random.default_rng(3)
    capacity = 8
    contents = BufferContents(np.zeros((0, 5)), np.zeros((0, 2)), None)
    sigma = []
    for _ in range(200):
        x = rng.normal(size=5)
        contents = record(contents, x, rng.normal(size=2), capacity, 1e-3)
        assert contents.states.shape[0] <= capacity
        assert contents.labels.shape[0] == contents.states.shape[0]
        if contents.states.shape[0] == capacity:
            sigma.append(min_singular_value(contents.states))
    assert len(sigma) > 100
    assert np.all(np.diff(sigma) >= -1e-12)
    assert sigma[-1] > sigma[0]


def test_points_that_are_not_novel_are_skipped():
    contents = BufferContents(np.zeros((0, 2)), np.zeros((0, 1)), None)
    contents = record(contents, np.array([1.0, 0.0]), [0.5], 4, 0.1)
    contents = record(contents, np.array([1.01, 0.0]), [0.5], 4, 0.1)  # 1e-4/1.01 < ε
    assert contents.states.shape[0] == 1
    contents = record(contents, np.array([1.5, 0.0]), [0.7], 4, 0.1)
    assert contents.states.shape[0] == 2
    np.testing.assert_array_equal(contents.labels[:, 0], [0.5, 0.7])


def test_pairs_that_are_not_finite_are_never_recorded():
    contents = BufferContents(np.zeros((0, 2)), np.zeros((0, 1)), None)
    assert record(contents, np.array([np.nan, 0.0]), [0.5], 4, 0.0) is contents
    assert record(contents, np.array([1.0, 0.0]), [np.inf], 4, 0.0) is contents


def test_the_system_records_minus_the_learning_control(robot):
    config = replace(paper_controller(), learning=paper_learning(buffer_capacity=3))
    buffer = _buffer(robot, config)
    assert feedthroughs(buffer) == {("hidden_parameters", "buffer_diagnostics")}
    context = buffer.CreateDefaultContext()
    # Points in general position: on a line, σ_min would be rounding noise and
    # which one replaces which would depend on the LAPACK build.
    steps = 0.1 * (1 + np.arange(5))[:, None] * np.eye(5)
    for k in range(5):
        buffer.GetInputPort("state").FixValue(context, robot.initial_state + steps[k])
        buffer.GetInputPort("learning_control").FixValue(
            context, np.array([k, -k], dtype=float)
        )
        context.SetDiscreteState(buffer.EvalUniquePeriodicDiscreteUpdate(context))
    contents = buffer.GetOutputPort("replay_buffer").Eval(context)
    assert isinstance(contents, BufferContents)
    assert contents.states.shape == (3, 5)  # full at p̄ = 3
    np.testing.assert_array_equal(contents.labels[:, 0], -contents.labels[:, 1])
    np.testing.assert_array_equal(contents.last, robot.initial_state + steps[4])


def test_contents_round_trip_through_the_context(robot):
    buffer = _buffer(robot, paper_controller())
    context = buffer.CreateDefaultContext()
    empty = buffer.contents(context)
    assert empty.states.shape == (0, 5) and empty.last is None
    rng = np.random.default_rng(0)
    saved = BufferContents(rng.normal(size=(7, 5)), rng.normal(size=(7, 2)), None)
    saved.last = saved.states[-1]
    buffer.set_contents(context, saved)
    loaded = buffer.contents(context)
    for name in ("states", "labels", "last"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(saved, name))


def test_disturbance_labels_record_the_previous_state_and_h(robot):
    learning = paper_learning(buffer_capacity=3, labels="disturbance")
    buffer = _buffer(robot, replace(paper_controller(), learning=learning))
    assert not buffer.HasInputPort("state")
    context = buffer.CreateDefaultContext()
    buffer.GetInputPort("previous_state").FixValue(context, robot.initial_state)
    buffer.GetInputPort("disturbance_estimate").FixValue(context, [0.5, -0.25])
    context.SetDiscreteState(buffer.EvalUniquePeriodicDiscreteUpdate(context))
    contents = buffer.contents(context)
    np.testing.assert_array_equal(contents.states, [robot.initial_state])
    np.testing.assert_array_equal(contents.labels, [[0.5, -0.25]])


def _square_features(X):
    """A known φ: [1, x_0², x_1] (x and its mirror in x_0 look alike)."""
    X = np.atleast_2d(X)
    return np.column_stack([np.ones(len(X)), X[:, 0] ** 2, X[:, 1]])


def _shifted_features(X):
    """Another known φ, for hidden layers replaced halfway."""
    X = np.atleast_2d(X)
    return np.column_stack([np.ones(len(X)), np.sin(X[:, 0]), X[:, 0] * X[:, 1]])


def test_feature_selection_keeps_the_points_maximizing_sigma_min_of_phi():
    rng = np.random.default_rng(5)
    capacity = 4
    contents = BufferContents(np.zeros((0, 2)), np.zeros((0, 1)), None)
    disagreements = 0
    for k in range(60):
        phi = _square_features if k < 30 else _shifted_features
        x = rng.normal(size=2)
        new = record(contents, x, [k], capacity, 0.0, phi)
        if contents.states.shape[0] == capacity:
            # Brute force over the p̄ swaps, on φ of the stored states now.
            Z = phi(contents.states)
            swapped = [np.vstack([Z[:i], phi(x), Z[i + 1 :]]) for i in range(capacity)]
            sigma = [min_singular_value(S) for S in swapped]
            best = int(np.argmax(sigma))
            if sigma[best] > min_singular_value(Z):
                expected = contents.states.copy()
                expected[best] = x
                np.testing.assert_array_equal(new.states, expected)
                assert new.labels[best, 0] == k
            else:
                np.testing.assert_array_equal(new.states, contents.states)
            by_state = record(contents, x, [k], capacity, 0.0)
            disagreements += not np.array_equal(by_state.states, new.states)
        contents = new
    assert disagreements > 0  # selecting on φ is not selecting on x


def test_feature_novelty_is_judged_on_phi():
    empty = BufferContents(np.zeros((0, 2)), np.zeros((0, 1)), None)
    first = record(empty, np.array([1.0, 0.5]), [0.0], 4, 0.1, _square_features)
    mirror = np.array([-1.0, 0.5])  # another x, the same φ
    assert record(first, mirror, [1.0], 4, 0.1, _square_features) is first
    np.testing.assert_array_equal(record(first, mirror, [1.0], 4, 0.1).last, mirror)
    np.testing.assert_array_equal(first.last, [1.0, 0.5])  # x is stored, not φ


def test_rank_margin_is_zero_until_the_points_span():
    Z = np.eye(3)
    assert rank_margin(Z[:2]) == 0.0
    assert rank_margin(Z) == 1.0


def _offer(buffer, context, x, ua):
    buffer.GetInputPort("state").FixValue(context, x)
    buffer.GetInputPort("learning_control").FixValue(context, ua)
    context.SetDiscreteState(buffer.EvalUniquePeriodicDiscreteUpdate(context))


def test_the_system_selects_on_the_features_of_its_hidden_parameters(robot):
    learning = paper_learning(buffer_capacity=6, selection="features")
    buffer = _buffer(robot, replace(paper_controller(), learning=learning))
    # Only the diagnostics read θ in the sample; x and u^a are only stored.
    assert feedthroughs(buffer) == {("hidden_parameters", "buffer_diagnostics")}
    network = FeatureNetwork(5, learning.hidden_sizes)
    context = buffer.CreateDefaultContext()
    port = buffer.GetInputPort("hidden_parameters")
    rng = np.random.default_rng(2)
    expected = buffer.contents(context)
    for k in range(30):
        # The hidden layers are replaced every 10 samples, as at t_j.
        params = network.initial_parameters(k // 10)
        port.FixValue(context, HiddenParameters(k // 10, params))
        x, ua = robot.initial_state + rng.normal(scale=0.3, size=5), rng.normal(size=2)
        features = partial(network.features_rows, params)
        expected = record(expected, x, -ua, 6, learning.novelty_threshold, features)
        _offer(buffer, context, x, ua)
        contents = buffer.contents(context)
        for name in ("states", "labels", "last"):
            np.testing.assert_array_equal(
                getattr(contents, name), getattr(expected, name)
            )
    diagnostics = BufferDiagnostics(
        buffer.GetOutputPort("buffer_diagnostics").Eval(context)
    )
    assert diagnostics.count == 6
    assert diagnostics.sigma_min_states == rank_margin(expected.states)
    phi = network.features_rows(params, expected.states)
    assert diagnostics.sigma_min_features == rank_margin(phi) > 0


def test_features_selection_needs_the_hidden_parameters(robot):
    learning = paper_learning(selection="features")
    buffer = _buffer(robot, replace(paper_controller(), learning=learning))
    context = buffer.CreateDefaultContext()
    with pytest.raises(RuntimeError, match="hidden_parameters.*features"):
        _offer(buffer, context, robot.initial_state, np.zeros(2))


def test_state_selection_ignores_the_hidden_parameters(robot):
    """The default path: the buffer, whatever its hidden_parameters, holds
    what the pre-φ selection (record without features) holds, bit for bit."""
    config = replace(paper_controller(), learning=paper_learning(buffer_capacity=5))
    buffer = _buffer(robot, config)
    network = FeatureNetwork(5, config.learning.hidden_sizes)
    unconnected, connected = (
        buffer.CreateDefaultContext(),
        buffer.CreateDefaultContext(),
    )
    rng = np.random.default_rng(4)
    expected = buffer.contents(unconnected)
    for k in range(25):
        params = network.initial_parameters(k)
        buffer.GetInputPort("hidden_parameters").FixValue(
            connected, HiddenParameters(k, params)
        )
        x, ua = robot.initial_state + rng.normal(scale=0.3, size=5), rng.normal(size=2)
        expected = record(expected, x, -ua, 5, config.learning.novelty_threshold)
        for context in (unconnected, connected):
            _offer(buffer, context, x, ua)
            contents = buffer.contents(context)
            np.testing.assert_array_equal(contents.states, expected.states)
            np.testing.assert_array_equal(contents.labels, expected.labels)
    view = BufferDiagnostics(
        buffer.GetOutputPort("buffer_diagnostics").Eval(unconnected)
    )
    assert view.count == 5 and np.isnan(view.sigma_min_features)
    view = BufferDiagnostics(buffer.GetOutputPort("buffer_diagnostics").Eval(connected))
    phi = network.features_rows(params, expected.states)
    assert view.sigma_min_features == rank_margin(phi)


def test_a_scalar_state_and_label_are_recorded_as_rows():
    # n = m = 1 given as scalars, as np.vstack took them.
    contents = BufferContents(np.zeros((0, 1)), np.zeros((0, 1)), None)
    for x, label in ((0.5, -1.0), (1.5, 2.0)):
        contents = record(contents, x, label, capacity=4, threshold=1e-3)
    np.testing.assert_array_equal(contents.states, [[0.5], [1.5]])
    np.testing.assert_array_equal(contents.labels, [[-1.0], [2.0]])
