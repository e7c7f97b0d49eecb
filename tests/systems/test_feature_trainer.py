"""The feature trainer on a fixed buffer and output layer: when rounds start
and hand over, what is rejected, and the background thread."""

import copy
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import Future

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from drake_deepmpc.config import (
    TRAINING_WORKERS,
    replace,
)
from drake_deepmpc.learning.features import FeatureNetwork
from drake_deepmpc.systems.adaptive_output_layer import HiddenParameters
from drake_deepmpc.systems.feature_trainer import (
    FeatureTrainer,
    TrainingDiagnostics,
    TrainingJob,
    training_process,
)
from drake_deepmpc.systems.replay_buffer import BufferContents
from tests.fixtures import feature_trainer, paper_controller, paper_learning, paper_mpc

LEARNING = paper_learning(
    training_period=5, transfer_delay=2, sgd_iterations=20, background_training=False
)


@pytest.fixture(scope="module")
def network():
    return FeatureNetwork(5, LEARNING.hidden_sizes)


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(4)
    states = rng.uniform(-1, 1, size=(12, 5))
    contents = BufferContents(states, rng.normal(size=(12, 2)), states[-1])
    return contents, rng.normal(scale=0.3, size=(5, 2))


def _run(robot, network, inputs, steps, learning=LEARNING, patch=None):
    """Simulates the trainer alone on fixed inputs; returns the offers and
    diagnostics of samples 0..steps−1."""
    trainer = feature_trainer(
        robot,
        replace(paper_controller(), learning=learning),
        network,
        network.initial_parameters(0),
    )
    if patch is not None:
        trainer.train = patch
    contents, K = inputs
    context = trainer.CreateDefaultContext()
    trainer.GetInputPort("replay_buffer").FixValue(
        context, AbstractValue.Make(contents)
    )
    trainer.GetInputPort("output_layer").FixValue(context, K.ravel())
    simulator = Simulator(trainer, context)
    offers, diagnostics = [], []
    for t in range(steps):
        simulator.AdvanceTo(t * robot.time_step)
        offers.append(trainer.GetOutputPort("hidden_parameters").Eval(context))
        diagnostics.append(
            TrainingDiagnostics(
                trainer.GetOutputPort("training_diagnostics").Eval(context)
            )
        )
    return trainer, offers, diagnostics


def test_no_feedthrough(robot, network):
    params = network.initial_parameters(0)
    trainer = feature_trainer(robot, paper_controller(), network, params)
    assert not trainer.HasAnyDirectFeedthrough()


def test_rounds_start_at_each_t_k_and_reach_the_loop_at_t_j(robot, network, inputs):
    trainer, offers, diagnostics = _run(robot, network, inputs, 13)
    versions = [offer.version for offer in offers]
    # T_k: 5 and 10; t_j: 7 and 12.
    assert versions == [0] * 7 + [1] * 5 + [2]
    contents, K = inputs
    first = trainer.train(
        network.initial_parameters(0), K, contents.states, contents.labels, 1
    )
    np.testing.assert_array_equal(offers[7].params, first)
    second = trainer.train(first, K, contents.states, contents.labels, 2)
    np.testing.assert_array_equal(
        offers[12].params, second
    )  # the trainer's own persist
    assert [d.released for d in diagnostics] == [0] * 8 + [1] * 5
    assert all(d.rejected == 0 for d in diagnostics)


def test_a_round_that_is_not_finite_is_rejected_and_counted(robot, network, inputs):
    def diverged(params, *args):
        return np.full_like(params, np.nan)

    _, offers, diagnostics = _run(robot, network, inputs, 14, patch=diverged)
    assert all(offer.version == 0 for offer in offers)
    np.testing.assert_array_equal(offers[-1].params, network.initial_parameters(0))
    # Counted by the update at t_j, so seen from the next sample on.
    assert [d.rejected for d in diagnostics] == [0] * 8 + [1] * 5 + [2]
    assert all(d.released == 0 for d in diagnostics)


@pytest.mark.parametrize("worker", TRAINING_WORKERS)
def test_background_training_offers_the_same_parameters(robot, network, inputs, worker):
    _, serial, _ = _run(robot, network, inputs, 13)
    background = replace(LEARNING, background_training=True, training_worker=worker)
    _, threaded, _ = _run(robot, network, inputs, 13, learning=background)
    for a, b in zip(serial, threaded):
        assert isinstance(b, HiddenParameters) and a.version == b.version
        np.testing.assert_array_equal(a.params, b.params)


def test_a_round_whose_worker_process_dies_is_rejected_and_the_next_trains(
    robot, network, inputs
):
    learning = replace(LEARNING, background_training=True, training_worker="process")
    trainer = feature_trainer(
        robot,
        replace(paper_controller(), learning=learning),
        network,
        network.initial_parameters(0),
    )
    contents, K = inputs
    state = trainer.initial_state(network.initial_parameters(0))
    training_process().submit(time.sleep, 60)  # the round waits behind it
    state = trainer.advance(state, 5, lambda: (K, contents))  # T_1 = 5
    os.kill(training_process().pid, signal.SIGKILL)
    state = trainer.advance(state, 7, lambda: (K, contents))  # t_1 = 7
    assert state.rejected == 1 and state.released_version == 0
    state = trainer.advance(state, 10, lambda: (K, contents))  # T_2, a new worker
    state = trainer.advance(state, 12, lambda: (K, contents))
    assert state.rejected == 1 and state.released_version == 1
    expected = trainer.train(
        network.initial_parameters(0), K, contents.states, contents.labels, 2
    )
    np.testing.assert_array_equal(state.released, expected)


def test_copying_a_running_training_job_does_not_wait_for_it():
    running = Future()  # not finished: a copy that waited for it would block
    copies = []
    worker = threading.Thread(
        target=lambda: copies.append(copy.deepcopy(TrainingJob(future=running)))
    )
    worker.start()
    worker.join(timeout=30)
    blocked = worker.is_alive()
    running.set_result((np.ones(3), 0.01))  # (params, duration); frees a blocked copy
    worker.join()
    assert not blocked, "deepcopy waited for the training thread"
    np.testing.assert_array_equal(copies[0].result(), np.ones(3))


def test_a_slow_round_is_counted_and_its_wait_reported_apart(robot):
    """A round longer than its window (transfer_delay·Ts = 50 ms) is an
    overrun; the loop's wait for it at t_j is reported, not counted as the
    controller's computation."""
    import time

    from drake_deepmpc.closed_loop import build_closed_loop, simulate
    from drake_deepmpc.controllers import build_deep_mpc_controller
    from drake_deepmpc.systems.feature_trainer import TrainingDiagnostics

    config = replace(
        paper_controller(),
        learning_authority=3.0,
        mpc=paper_mpc(solver="clarabel"),
        learning=paper_learning(training_period=5, sgd_iterations=5),
    )
    controller = build_deep_mpc_controller(robot, config)
    real_train = controller.trainer().train

    def slow_train(*args):
        time.sleep(0.2)
        return real_train(*args)

    controller.trainer().train = slow_train
    log = simulate(build_closed_loop(robot, controller), 8)
    # T_1 = 5, t_1 = 6: the hand-over at sample 6 waited for the thread.
    assert log.training_wait_ms[6] >= 150
    np.testing.assert_array_equal(np.delete(log.training_wait_ms, 6), 0.0)
    assert np.all(log.step_ms > 0)
    diagnostics = TrainingDiagnostics(log["training_diagnostics"][-1])
    assert diagnostics.overruns == 1 and diagnostics.round_ms_max >= 200


def test_a_joint_round_offers_its_output_layer_inside_the_projection_set(
    robot, network, inputs
):
    learning = replace(LEARNING, training_target="joint", projection="l1")
    trainer, offers, _ = _run(robot, network, inputs, 13, learning=learning)
    assert [offer.output_layer is None for offer in offers[:7]] == [True] * 7
    contents, K = inputs
    params, K_joint = offers[7].params, offers[7].output_layer.reshape(K.shape)
    assert offers[7].version == 1 and params.size == network.num_parameters
    assert not np.allclose(K_joint, K)
    bound = trainer.projection.radius + 1e-12
    assert np.all(trainer.projection.norms(K_joint) <= bound)
    # The same round as a pure function: the parameters, then K.
    state = FeatureTrainer.initial_state(network.initial_parameters(0))
    result = trainer.train(state.params, K, contents.states, contents.labels, 1)
    np.testing.assert_array_equal(result, np.concatenate([params, K_joint.ravel()]))


def test_a_script_without_a_main_guard_gets_a_clear_error(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(
        "from drake_deepmpc.config import ControllerConfig, LearningConfig, replace\n"
        "from drake_deepmpc.controllers import build_deep_mpc_controller\n"
        "from drake_deepmpc.models.skid_steer import SkidSteerRobot\n"
        "learning = LearningConfig(training_worker='process')\n"
        "config = replace(ControllerConfig(), learning=learning)\n"
        "build_deep_mpc_controller(SkidSteerRobot(), config)\n"
    )
    run = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120
    )
    assert run.returncode != 0
    assert "could not start its worker process" in run.stderr
