"""The adaptive output layer on fixed inputs: eqs. (14)–(16) and the switch
to new features, without a closed loop or an MPC solve."""

import numpy as np
import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.learning.adaptation import project_columns
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.systems.adaptive_output_layer import (
    HiddenParameters,
    LearningDiagnostics,
    LearningMemory,
)
from tests.fixtures import output_layer, paper_controller, paper_learning


@pytest.fixture(scope="module")
def network():
    return FeatureNetwork(5, (8, 12, 4))


@pytest.fixture(scope="module")
def layer(robot, network):
    config = replace(paper_controller(), learning_authority=3.0)
    return output_layer(robot, config, network, network.initial_parameters(0))


def _context(layer, x, um=(0.0, 0.0), memory=None):
    context = layer.CreateDefaultContext()
    layer.GetInputPort("state").FixValue(context, np.asarray(x, dtype=float))
    layer.GetInputPort("mpc_control").FixValue(context, np.asarray(um, dtype=float))
    if memory is not None:
        layer.set_learning_memory(context, memory)
    return context


def _outputs(layer, context):
    return {
        name: layer.GetOutputPort(name).Eval(context)
        for name in (
            "learning_control",
            "output_layer",
            "learning_diagnostics",
            "apparent_disturbance",
        )
    }


def _previous_sample(robot, network, rng):
    params = network.initial_parameters(0)
    x_prev = robot.initial_state + rng.normal(scale=0.1, size=5)
    um_prev = rng.normal(size=2)
    K = rng.normal(scale=0.2, size=(5, 2))
    memory = LearningMemory(
        K, params, 0, (x_prev, um_prev, network.features(params, x_prev))
    )
    x = robot.true_dynamics(x_prev, um_prev)
    return memory, x


def test_ports_feedthrough_and_sizes(layer):
    ua = layer.GetOutputPort("learning_control").get_index()
    for name in ("state", "hidden_parameters"):
        assert layer.HasDirectFeedthrough(layer.GetInputPort(name).get_index(), ua)
    assert not layer.HasDirectFeedthrough(
        layer.GetInputPort("mpc_control").get_index(), ua
    )
    assert layer.GetOutputPort("output_layer").size() == 5 * 2
    assert layer.GetOutputPort("learning_diagnostics").size() == 7
    assert layer.GetOutputPort("apparent_disturbance").size() == 2


def test_first_sample_has_no_learning_control(layer, robot):
    out = _outputs(layer, _context(layer, robot.initial_state))
    np.testing.assert_array_equal(out["learning_control"], 0.0)
    np.testing.assert_array_equal(out["apparent_disturbance"], 0.0)
    diagnostics = LearningDiagnostics(out["learning_diagnostics"])
    assert diagnostics.feature_version == 0 and diagnostics.state_fault == 0
    assert diagnostics.projection_active == 0


def test_one_sample_applies_eqs_14_to_16(layer, robot, network):
    memory, x = _previous_sample(robot, network, np.random.default_rng(0))
    out = _outputs(layer, _context(layer, x, memory=memory))
    x_prev, um_prev, phi_prev = memory.previous
    # On the plant of eq. (1), ũ_{t−1} is h(x_{t−1}) (u^a_{t−1} = 0 here).
    np.testing.assert_allclose(out["apparent_disturbance"], robot.h(x_prev))
    utilde = robot.g_pinv(x_prev) @ (x - robot.nominal_dynamics(x_prev, um_prev))
    K_bar = memory.K + 0.5 / (phi_prev @ phi_prev) * np.outer(phi_prev, utilde)
    K, active = project_columns(K_bar, layer.bound)
    np.testing.assert_allclose(out["output_layer"], K.ravel(), atol=1e-14)
    phi = network.features(memory.params, x)
    np.testing.assert_allclose(out["learning_control"], -K.T @ phi, atol=1e-14)
    diagnostics = LearningDiagnostics(out["learning_diagnostics"])
    assert diagnostics.projection_active == float(np.any(active))


def test_newer_hidden_parameters_switch_features_after_the_update(
    layer, robot, network
):
    memory, x = _previous_sample(robot, network, np.random.default_rng(1))
    new_params = network.initial_parameters(5)
    old = _outputs(layer, _context(layer, x, memory=memory))
    context = _context(layer, x, memory=memory)
    port = layer.GetInputPort("hidden_parameters")
    port.FixValue(context, HiddenParameters(1, new_params))
    new = _outputs(layer, context)
    # K_t is updated with φ_0(x_{t−1}) either way; only u^a uses φ_1(x_t).
    np.testing.assert_array_equal(new["output_layer"], old["output_layer"])
    K = new["output_layer"].reshape(5, 2)
    expected = -K.T @ network.features(new_params, x)
    np.testing.assert_allclose(new["learning_control"], expected, atol=1e-14)
    assert LearningDiagnostics(new["learning_diagnostics"]).feature_version == 1
    port.FixValue(context, HiddenParameters(0, new_params))  # not newer: ignored
    np.testing.assert_array_equal(
        layer.GetOutputPort("learning_control").Eval(context), old["learning_control"]
    )


def test_the_update_stores_the_sample_for_the_next_one(layer, robot, network):
    memory, x = _previous_sample(robot, network, np.random.default_rng(2))
    um = np.array([0.3, -0.4])
    context = _context(layer, x, um, memory)
    K = layer.GetOutputPort("output_layer").Eval(context).reshape(5, 2)
    context.SetDiscreteState(layer.EvalUniquePeriodicDiscreteUpdate(context))
    stored = layer.learning_memory(context)
    np.testing.assert_array_equal(stored.K, K)
    np.testing.assert_array_equal(stored.previous[0], x)
    np.testing.assert_array_equal(stored.previous[1], um)
    np.testing.assert_array_equal(
        stored.previous[2], network.features(memory.params, x)
    )


def test_a_state_that_is_not_finite_gives_no_learning_control(layer, robot, network):
    memory, _ = _previous_sample(robot, network, np.random.default_rng(3))
    context = _context(layer, np.full(5, np.nan), memory=memory)
    out = _outputs(layer, context)
    np.testing.assert_array_equal(out["learning_control"], 0.0)
    np.testing.assert_array_equal(out["output_layer"], memory.K.ravel())
    assert LearningDiagnostics(out["learning_diagnostics"]).state_fault == 1
    context.SetDiscreteState(layer.EvalUniquePeriodicDiscreteUpdate(context))
    # The next sample starts afresh.
    assert layer.learning_memory(context).previous is None


def test_the_l1_projection_keeps_the_learning_control_within_the_authority(
    robot, network
):
    config = replace(
        paper_controller(),
        learning_authority=3.0,
        learning=replace(paper_controller().learning, projection="l1"),
    )
    layer = output_layer(robot, config, network, network.initial_parameters(0))
    assert layer.projection.kind == "l1" and layer.bound == 3.0
    memory, x = _previous_sample(robot, network, np.random.default_rng(4))
    memory.K = np.full((5, 2), 5.0)  # far outside the ball
    out = _outputs(layer, _context(layer, x, memory=memory))
    K = out["output_layer"].reshape(5, 2)
    np.testing.assert_allclose(np.abs(K).sum(axis=0), 3.0)
    assert np.max(np.abs(out["learning_control"])) <= 3.0 + 1e-12


def test_the_disturbance_estimate_is_h_at_the_previous_state(layer, robot, network):
    rng = np.random.default_rng(5)
    memory, _ = _previous_sample(robot, network, rng)
    x_prev, um_prev, phi_prev = memory.previous
    ua_prev = -memory.K.T @ phi_prev  # what the layer applied at t−1
    x = robot.true_dynamics(x_prev, um_prev + ua_prev)
    context = _context(layer, x, memory=memory)
    np.testing.assert_array_equal(
        layer.GetOutputPort("previous_state").Eval(context), x_prev
    )
    np.testing.assert_allclose(
        layer.GetOutputPort("disturbance_estimate").Eval(context),
        robot.h(x_prev),
        atol=1e-12,
    )
    first = _context(layer, robot.initial_state)  # no previous sample yet
    assert np.all(np.isnan(layer.GetOutputPort("disturbance_estimate").Eval(first)))


def _handover(robot, network, learning, offer):
    layer = output_layer(
        robot,
        replace(paper_controller(), learning_authority=3.0, learning=learning),
        network,
        network.initial_parameters(0),
    )
    memory, x = _previous_sample(robot, network, np.random.default_rng(3))
    old = _outputs(layer, _context(layer, x, memory=memory))
    context = _context(layer, x, memory=memory)
    layer.GetInputPort("hidden_parameters").FixValue(context, offer)
    return layer, x, old, _outputs(layer, context)


def test_an_offered_output_layer_replaces_k_at_the_hand_over(robot, network):
    new_params = network.initial_parameters(5)
    K_new = np.random.default_rng(4).normal(scale=0.1, size=(5, 2))
    offer = HiddenParameters(1, new_params, K_new.ravel())
    _, x, _, new = _handover(robot, network, paper_learning(), offer)
    np.testing.assert_array_equal(new["output_layer"], K_new.ravel())
    expected = -K_new.T @ network.features(new_params, x)
    np.testing.assert_allclose(new["learning_control"], expected, atol=1e-14)


@pytest.mark.parametrize("joint", [False, True])
def test_a_continuous_hand_over_keeps_the_learning_control(robot, network, joint):
    new_params = network.initial_parameters(5)
    K_new = np.random.default_rng(4).normal(scale=0.1, size=(5, 2))
    offer = HiddenParameters(1, new_params, K_new.ravel() if joint else None)
    learning = paper_learning(handover="continuous")
    layer, x, old, new = _handover(robot, network, learning, offer)
    # Inside the projection's set the old u^a_t is kept exactly...
    np.testing.assert_allclose(
        new["learning_control"], old["learning_control"], atol=1e-12
    )
    assert LearningDiagnostics(new["learning_diagnostics"]).feature_version == 1
    # ...by the smallest change of K, along φ_1(x_t).
    start = K_new if joint else old["output_layer"].reshape(5, 2)
    change = new["output_layer"].reshape(5, 2) - start
    phi = network.features(new_params, x)
    np.testing.assert_allclose(
        change, np.outer(phi, phi @ change) / (phi @ phi), atol=1e-12
    )
    # The switch (the paper) keeps K and lets u^a_t jump.
    _, _, _, switched = _handover(robot, network, paper_learning(), offer)
    assert not np.allclose(switched["learning_control"], old["learning_control"])


def test_features_that_are_not_finite_give_no_learning_control(layer, robot, network):
    memory, x = _previous_sample(robot, network, np.random.default_rng(4))
    context = _context(layer, x, memory=memory)
    broken = np.full_like(memory.params, np.nan)
    layer.GetInputPort("hidden_parameters").FixValue(
        context, HiddenParameters(1, broken)
    )
    out = _outputs(layer, context)
    np.testing.assert_array_equal(out["learning_control"], 0.0)
    diagnostics = LearningDiagnostics(out["learning_diagnostics"])
    assert diagnostics.feature_fault == 1 and diagnostics.state_fault == 0
    np.testing.assert_array_equal(
        layer.GetOutputPort("map_correction").Eval(context), 0
    )
    context.SetDiscreteState(layer.EvalUniquePeriodicDiscreteUpdate(context))
    assert layer.learning_memory(context).previous is None  # no update with a NaN φ


@pytest.mark.parametrize("switch", [False, True])
def test_the_map_correction_is_how_far_the_update_moved_the_map_at_x_prev(
    layer, robot, network, switch
):
    """δ_t = K_tᵀφ_j(x_{t−1}) − K_{t−1}ᵀφ_{j'}(x_{t−1}), with the features
    of t (φ_j, new ones after a switch) and of t−1 (φ_{j'})."""
    memory, x = _previous_sample(robot, network, np.random.default_rng(5))
    context = _context(layer, x, memory=memory)
    params = memory.params
    if switch:
        params = network.initial_parameters(7)
        port = layer.GetInputPort("hidden_parameters")
        port.FixValue(context, HiddenParameters(1, params))
    K = layer.GetOutputPort("output_layer").Eval(context).reshape(5, 2)
    x_prev, _, phi_prev = memory.previous
    expected = K.T @ network.features(params, x_prev) - memory.K.T @ phi_prev
    np.testing.assert_allclose(
        layer.GetOutputPort("map_correction").Eval(context), expected, atol=1e-14
    )
    assert np.max(np.abs(expected)) > 0.01
