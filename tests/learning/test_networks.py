"""A torch network of the user's own in closed loop: in their own
DiagramBuilder, in a worker process, in `run` and `sweep`, trained,
checkpointed and reloaded, and refused when the checkpoint is another
network's."""

import json

import numpy as np
import pytest

from drake_deepmpc.__main__ import main
from drake_deepmpc.checkpoint import load_network, network_state, save_network
from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    replace,
)
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.learning.networks import FourierFeatures, skid_steer_fourier_features
from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics
from tests.fixtures import (
    elu_network,
    paper_controller,
    paper_learning,
    paper_mpc,
    residual_softsign,
)

LEARNING = paper_learning(training_period=8, sgd_iterations=20, buffer_capacity=20)
STEPS = 18  # a round at T_1 = 8, handed over at t_1 = 9; T_2 = 16, t_2 = 17


def _config(**learning):
    return replace(
        paper_controller(),
        learning_authority=3.0,
        mpc=paper_mpc(solver="clarabel"),
        learning=replace(LEARNING, **learning),
    )


def _run(robot, module, **learning):
    controller = build_deep_mpc_controller(robot, _config(**learning), network=module)
    loop = build_closed_loop(robot, controller)
    return loop, simulate(loop, STEPS)


@pytest.fixture(
    scope="module",
    params=[elu_network, residual_softsign, skid_steer_fourier_features],
    ids=["elu", "residual-softsign", "fourier"],
)
def own_run(request, robot):
    factory = request.param
    return factory, *_run(robot, factory(5))


def test_an_own_network_runs_trains_and_hands_over(own_run):
    factory, loop, log = own_run
    # The log's last sample is t_2 = 17, before its hand-over.
    training = TrainingDiagnostics(log["training_diagnostics"][-1])
    assert (training.released, training.rejected) == (1, 0)
    layer = loop.controller.layer()
    memory = layer.learning_memory(layer.GetMyContextFromRoot(log.context))
    assert memory.feature_version == 2
    assert not np.allclose(memory.params, layer.network.initial_parameters())
    assert np.all(np.isfinite(log.states))
    assert np.max(np.abs(log["control"])) <= 10.0 + 1e-9
    assert np.any(log["learning_control"][-1] != 0)


def test_an_own_network_checkpoints_and_reloads(own_run, robot, tmp_path):
    factory, loop, log = own_run
    path = save_network(tmp_path / "own.npz", loop.controller, log.context)
    other = build_deep_mpc_controller(robot, _config(), network=factory(5))
    context = other.CreateDefaultContext()
    load_network(path, other, context)
    saved, loaded = (
        network_state(loop.controller, log.context),
        network_state(other, context),
    )
    for name in saved:
        np.testing.assert_array_equal(loaded[name], saved[name])


def test_a_checkpoint_of_another_network_is_refused(own_run, robot, tmp_path):
    factory, loop, log = own_run
    path = save_network(tmp_path / "own.npz", loop.controller, log.context)
    mismatched = elu_network if factory is not elu_network else residual_softsign
    other = build_deep_mpc_controller(robot, _config(), network=mismatched(5))
    with pytest.raises(ValueError, match="was saved from the network"):
        load_network(path, other, other.CreateDefaultContext())


def test_a_checkpoint_with_other_constants_is_refused(robot, tmp_path):
    scales = [16.0, 1, 1, 1, 1]
    loop = build_closed_loop(
        robot,
        build_deep_mpc_controller(
            robot, _config(), network=FourierFeatures(5, 24, scales, 8, seed=0)
        ),
    )
    path = save_network(
        tmp_path / "f.npz", loop.controller, loop.diagram.CreateDefaultContext()
    )
    reseeded = FourierFeatures(5, 24, scales, 8, seed=1)
    other = build_deep_mpc_controller(robot, _config(), network=reseeded)
    with pytest.raises(ValueError, match="buffer projection differs"):
        load_network(path, other, other.CreateDefaultContext())


def test_a_worker_process_trains_it_to_the_same_bits(robot):
    module = elu_network(5)
    _, thread = _run(robot, module)
    _, process = _run(robot, module, training_worker="process")
    for name in ("control", "learning_control", "output_layer"):
        np.testing.assert_array_equal(process[name], thread[name])


def test_a_network_that_cannot_reach_the_worker_is_a_clear_error(robot):
    import torch

    class Local(torch.nn.Module):  # not importable by a spawned process
        def __init__(self):
            super().__init__()
            self.linear = torch.nn.Linear(5, 3).double()

        def forward(self, x):
            return torch.tanh(self.linear(x))

    with pytest.raises(ValueError, match="network does not reach the training"):
        build_deep_mpc_controller(
            robot, _config(training_worker="process"), network=Local()
        )


def _yaml(tmp_path, factory):
    path = tmp_path / "own.yaml"
    path.write_text(
        "controller:\n"
        "  mpc: {solver: daqp}\n"
        f"  learning: {{network: '{factory}', training_period: 8, "
        "sgd_iterations: 20}\n"
    )
    return str(path)


def test_run_and_sweep_take_a_network_by_its_factory(tmp_path, capsys):
    config = _yaml(
        tmp_path, "drake_deepmpc.learning.networks:skid_steer_fourier_features"
    )
    saved = tmp_path / "net.npz"
    common = ["--steps", "10", "--quiet"]
    run = ["run", config, *common]
    assert main([*run, "--out", str(tmp_path / "a"), "--save-network", str(saved)]) == 0
    first = json.loads((tmp_path / "a" / "metrics.json").read_text())["deep"]
    assert first["training_rejections"] == 0
    assert main([*run, "--out", str(tmp_path / "b"), "--load-network", str(saved)]) == 0
    again = json.loads((tmp_path / "b" / "metrics.json").read_text())["deep"]
    assert again["tracking_rms"] != first["tracking_rms"]
    sweep = ["sweep", config, *common, "--ua-values", "0.6", "--seeds", "1"]
    assert main([*sweep, "--jobs", "2", "--out", str(tmp_path / "c")]) == 0
    assert "0.600" in capsys.readouterr().out


def test_the_builtin_mlp_and_its_torch_twin_give_the_same_u(robot):
    """The same architecture and weights in closed loop, with two training
    rounds handed over: u to 1e-10."""
    from drake_deepmpc.learning.features import FeatureNetwork

    builtin = FeatureNetwork(5, LEARNING.hidden_sizes)
    twin = builtin.torch_module(builtin.initial_parameters(LEARNING.seed))
    _, ours = _run(robot, None)
    _, torchs = _run(robot, twin)
    np.testing.assert_allclose(torchs["control"], ours["control"], rtol=0, atol=1e-10)
    assert np.max(np.abs(ours["learning_control"][-1])) > 0.1
