"""The replay buffer: singular-value-maximizing selection, and the system on
fixed inputs."""

import numpy as np

from drake_deepmpc.config import ControllerConfig, LearningConfig, replace
from drake_deepmpc.learning.experience_selection import min_singular_value
from drake_deepmpc.systems.replay_buffer import BufferContents, ReplayBuffer, record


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
    config = replace(ControllerConfig(), learning=LearningConfig(buffer_capacity=3))
    buffer = ReplayBuffer(robot, config)
    assert not buffer.HasAnyDirectFeedthrough()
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
    buffer = ReplayBuffer(robot, ControllerConfig())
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
    learning = LearningConfig(buffer_capacity=3, labels="disturbance")
    buffer = ReplayBuffer(robot, replace(ControllerConfig(), learning=learning))
    assert not buffer.HasInputPort("state")
    context = buffer.CreateDefaultContext()
    buffer.GetInputPort("previous_state").FixValue(context, robot.initial_state)
    buffer.GetInputPort("disturbance_estimate").FixValue(context, [0.5, -0.25])
    context.SetDiscreteState(buffer.EvalUniquePeriodicDiscreteUpdate(context))
    contents = buffer.contents(context)
    np.testing.assert_array_equal(contents.states, [robot.initial_state])
    np.testing.assert_array_equal(contents.labels, [[0.5, -0.25]])
