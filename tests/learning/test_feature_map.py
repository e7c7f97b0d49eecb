"""The feature-map interface: the built-in MLP held equal to its torch twin,
a user's own torch modules trained by torch's autograd, and clear errors for
modules that do not fit."""

import numpy as np
import pytest
import torch

from drake_deepmpc.config import replace
from drake_deepmpc.learning.adaptation import make_projection
from drake_deepmpc.learning.feature_map import make_feature_map
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.learning.networks import skid_steer_fourier_features
from drake_deepmpc.learning.torch_feature_map import TorchFeatureMap
from drake_deepmpc.learning.training import TrainingSettings, loss_and_gradient
from drake_deepmpc.systems.adaptive_output_layer import (
    LearningDiagnostics,
    UnboundedFeaturesWarning,
)
from tests.fixtures import (
    Unbounded,
    elu_network,
    float32_network,
    one_dimensional_output,
    output_layer,
    paper_controller,
    paper_learning,
    relu_times_2,
    residual_softsign,
)

OWN_NETWORKS = [elu_network, residual_softsign, skid_steer_fourier_features]


def _twin():
    network = FeatureNetwork(5, (8, 12, 4))
    return network, TorchFeatureMap(network.torch_module(), 5)


def _problem(seed, count=30):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, size=(count, 5))
    return rng.normal(size=(5, 2)), X, rng.normal(size=(count, 2))


def test_the_builtin_mlp_equals_its_torch_twin():
    network, twin = _twin()
    assert (twin.num_features, twin.num_parameters) == (5, network.num_parameters)
    rng = np.random.default_rng(11)
    for seed in range(3):
        params = network.initial_parameters(seed) + rng.normal(scale=0.3, size=208)
        X = rng.normal(scale=2, size=(10, 5))
        expected = twin.features_rows(params, X)
        np.testing.assert_allclose(
            network.features_rows(params, X), expected, atol=1e-14
        )
        for x, row in zip(X, expected):
            np.testing.assert_allclose(network.features(params, x), row, atol=1e-14)
            np.testing.assert_allclose(twin.features(params, x), row, atol=1e-14)
    arrays = network.state_dict(params)
    assert list(arrays) == list(twin.state_dict(params))
    module = network.torch_module()
    module.load_state_dict({k: torch.from_numpy(v) for k, v in arrays.items()})
    with torch.no_grad():
        phi = module(torch.tensor(X)).numpy()
    np.testing.assert_allclose(phi, expected[:, 1:], atol=1e-14)


def test_the_builtin_gradient_is_torch_autograd():
    network, twin = _twin()
    params = network.initial_parameters(3)
    K, X, labels = _problem(12, 16)
    loss, gradient, K_gradient = loss_and_gradient(
        network, params, K, X, labels, output_gradient=True
    )
    # One step of plain SGD from torch's gradient, for both parameter sets.
    rate = 1.0
    settings = TrainingSettings(1, 16, rate, 0)
    identity = make_projection("l1", 1e9, 2, 4).project
    after, K_after = twin.train(params, K, X, labels, settings, identity)
    np.testing.assert_allclose((params - after) / rate, gradient, atol=1e-14)
    np.testing.assert_allclose((K - K_after) / rate, K_gradient, atol=1e-14)


@pytest.mark.parametrize("joint", [False, True])
def test_the_builtin_training_round_equals_the_twins(joint):
    network, twin = _twin()
    params = network.initial_parameters(0)
    project = make_projection("paper", 3.0, 2, 4).project if joint else None
    K, X, labels = _problem(12)
    K = make_projection("paper", 3.0, 2, 4).project(K)[0]
    settings = TrainingSettings(50, 8, 0.05, (1, 2))
    ours = network.train(params, K, X, labels, settings, project)
    torchs = twin.train(params, K, X, labels, settings, project)
    for a, b in zip(ours, torchs):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)
    assert not np.allclose(ours[0], params)
    assert joint != np.array_equal(ours[1], K)


@pytest.mark.parametrize("factory", OWN_NETWORKS)
def test_an_own_networks_training_step_is_torchs(factory):
    module = factory(5)
    network = TorchFeatureMap(module, 5)
    params = network.initial_parameters() + 0.01
    K, X, labels = _problem(4, 12)
    K = K[:1].repeat(network.num_features, 0) * 0.3
    after, _ = network.train(params, K, X, labels, TrainingSettings(1, 12, 0.1, 0))
    # The same step written with the module itself.
    reference = factory(5)
    network_of(reference, params)
    phi = reference(torch.tensor(X))
    error = torch.tensor(K[0]) + phi @ torch.tensor(K[1:]) - torch.tensor(labels)
    torch.mean(torch.sum(error**2, 1)).backward()
    expected = np.concatenate(
        [(p - 0.1 * p.grad).detach().numpy().ravel() for p in reference.parameters()]
    )
    np.testing.assert_allclose(after, expected, rtol=0, atol=1e-13)


def network_of(module, params):
    """Sets ``params`` (flat) into ``module``'s parameters."""
    torch.nn.utils.vector_to_parameters(torch.tensor(params), module.parameters())


def test_an_optimizer_by_name_trains_and_differs_from_sgd():
    network = TorchFeatureMap(elu_network(5), 5)
    params = network.initial_parameters()
    K, X, labels = _problem(5)
    K = np.tile(K[:1], (network.num_features, 1))

    def loss(p):
        phi = network.features_rows(p, X)
        return np.mean(np.sum((phi @ K - labels) ** 2, 1))

    adam = TrainingSettings(100, 16, 0.01, 0, "Adam", {"betas": (0.8, 0.99)})
    sgd = TrainingSettings(100, 16, 0.01, 0)
    trained = network.train(params, K, X, labels, adam)[0]
    assert loss(trained) < 0.9 * loss(params)
    assert not np.allclose(trained, network.train(params, K, X, labels, sgd)[0])
    np.testing.assert_array_equal(trained, network.train(params, K, X, labels, adam)[0])


def test_a_torch_network_pickles_for_a_worker_process():
    import pickle

    network = TorchFeatureMap(skid_steer_fourier_features(5), 5)
    params = network.initial_parameters()
    network.features(params, np.zeros(5))  # this thread's copy exists
    copy = pickle.loads(pickle.dumps(network))
    X = np.random.default_rng(0).normal(size=(4, 5))
    np.testing.assert_array_equal(
        copy.features_rows(params, X), network.features_rows(params, X)
    )


def test_the_factory_of_learning_network_is_seeded():
    learning = paper_learning(network="tests.fixtures:elu_network", seed=3)
    first = make_feature_map(learning, 5).initial_parameters()
    np.testing.assert_array_equal(
        first, make_feature_map(learning, 5).initial_parameters()
    )
    other = make_feature_map(replace(learning, seed=4), 5).initial_parameters()
    assert not np.array_equal(first, other)


@pytest.mark.parametrize(
    "network, match",
    [
        (float32_network(5), "network tensor 0.weight is torch.float32"),
        (elu_network(3), r"network cannot evaluate a \(2, 5\) float64 batch"),
        (one_dimensional_output(5), r"network maps a \(2, 5\) batch to \(8,\)"),
        ("relu", "network is a str"),
        (FeatureNetwork(4), "network takes states of size 4"),
    ],
    ids=["float32", "input-size", "output-shape", "not-a-module", "states"],
)
def test_a_network_that_does_not_fit_is_a_clear_error(network, match):
    with pytest.raises(ValueError, match=match):
        make_feature_map(paper_learning(), 5, network)


def test_non_finite_parameters_are_a_clear_error():
    module = elu_network(5)
    with torch.no_grad():
        module[0].weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match="network has parameters that are not finite"):
        TorchFeatureMap(module, 5)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"optimizer": "Adamm"}, "learning.optimizer='Adamm' is invalid"),
        ({"optimizer": "Adam", "optimizer_options": {"momentum": 0.9}}, "options"),
    ],
)
def test_an_optimizer_that_does_not_exist_is_a_clear_error(changes, match):
    learning = replace(paper_learning(), **changes)
    with pytest.raises(ValueError, match=match):
        make_feature_map(learning, 5, elu_network(5))


def test_the_builtin_mlp_refuses_other_optimizers():
    learning = replace(paper_learning(), optimizer="Adam")
    with pytest.raises(ValueError, match="invalid for the built-in MLP"):
        make_feature_map(learning, 5)


def test_config_mistakes_name_the_field():
    with pytest.raises(ValueError, match="learning.hidden_sizes"):
        paper_learning(hidden_sizes=elu_network(5)).validate()
    with pytest.raises(ValueError, match="learning.network"):
        paper_learning(network=elu_network(5)).validate()
    with pytest.raises(ValueError, match="learning.network='nowhere:net' is invalid"):
        make_feature_map(paper_learning(network="nowhere:net"), 5)
    with pytest.raises(ValueError, match="network is given twice"):
        make_feature_map(paper_learning(network="tests.fixtures:elu_network"), 5,
                         elu_network(5))  # fmt: skip


def test_features_beyond_one_are_clipped_at_the_projections_bound(robot):
    config = replace(paper_controller(), learning_authority=2.0)
    network = TorchFeatureMap(Unbounded(5), 5)
    layer = output_layer(robot, config, network, network.initial_parameters())
    context = layer.CreateDefaultContext()
    K = np.full((network.num_features, 2), 0.2)  # inside the paper's ball
    memory = layer.learning_memory(context)
    memory.K = K
    layer.set_learning_memory(context, memory)
    x = np.array([1.0, 0.5, 0.3, 1.0, 2.0])
    layer.GetInputPort("state").FixValue(context, x)
    layer.GetInputPort("mpc_control").FixValue(context, np.zeros(2))
    ua = layer.GetOutputPort("learning_control").Eval(context)
    bound = layer.projection.learning_control_bound
    unclipped = -K.T @ network.features(network.initial_parameters(), x)
    assert np.max(np.abs(unclipped)) > bound
    np.testing.assert_allclose(np.abs(ua), np.minimum(np.abs(unclipped), bound))
    diagnostics = LearningDiagnostics(
        layer.GetOutputPort("learning_diagnostics").Eval(context)
    )
    assert diagnostics.clipped == 1.0
    phi = network.features(network.initial_parameters(), x)
    assert diagnostics.feature_peak == np.max(np.abs(phi[1:])) > 1


def test_features_beyond_one_are_counted_and_warned_about_unclipped(robot):
    """No tanh, weights ×2: u^a stays inside its bound while K is small, so
    nothing is clipped, yet the samples are counted and the run warns."""
    from drake_deepmpc.closed_loop import build_closed_loop, simulate
    from drake_deepmpc.controllers import build_deep_mpc_controller
    from drake_deepmpc.metrics import learning_metrics

    config = replace(paper_controller(), learning_authority=0.6)
    controller = build_deep_mpc_controller(
        robot, config, network=relu_times_2(5), name="own"
    )
    loop = build_closed_loop(robot, controller)
    with pytest.warns(UnboundedFeaturesWarning, match="features of own left") as w:
        log = simulate(loop, 12)
    metrics = learning_metrics(log, 0.6, controller.layer().projection)
    assert metrics["learning_control_clipped"] == 0
    assert metrics["features_beyond_one"] == 8  # of 12
    assert "in 8 of 12 samples" in str(w[0].message)
    assert "clipped u^a at its guaranteed bound in 0 of them" in str(w[0].message)
