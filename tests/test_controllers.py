"""The controller diagrams: typed, with accessors, composable twice in one
builder, and safe to run from two threads on two contexts."""

import threading

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_deepmpc.closed_loop import build_closed_loop, set_initial_state, simulate
from drake_deepmpc.config import (
    EstimatorConfig,
    replace,
)
from drake_deepmpc.controllers import (
    CONTROLLERS,
    DeepMpcController,
    TubeMpcController,
    build_deep_mpc_controller,
    build_hybrid_mpc_controller,
    build_oracle_mpc_controller,
    build_tube_mpc_controller,
)
from drake_deepmpc.systems.adaptive_output_layer import AdaptiveOutputLayer
from drake_deepmpc.systems.feature_trainer import FeatureTrainer
from drake_deepmpc.systems.reference_governor import ReferenceGovernor
from drake_deepmpc.systems.replay_buffer import ReplayBuffer
from drake_deepmpc.systems.tracking_mpc import TrackingMPC
from drake_deepmpc.world.noisy_sensor import NoisySensor
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import (
    PendulumSystemModel,
    feedthroughs,
    packaged_pendulum,
    paper_controller,
    paper_learning,
    paper_mpc,
)

LEARNING = paper_learning(training_period=8, sgd_iterations=20, buffer_capacity=20)
SENSOR_STD = [0.02, 0.01, 0.02, 0.02, 0.05]
#: The extended Kalman filter with a disturbance state d.
DISTURBANCE_FILTER = EstimatorConfig(
    kind="ekf_disturbance",
    measurement_std=SENSOR_STD,
    process_std=SENSOR_STD,
    disturbance_std=[0.1, 0.1],
)


def _config(solver="clarabel"):
    return replace(
        paper_controller(),
        learning_authority=3.0,
        mpc=paper_mpc(solver=solver),
        learning=LEARNING,
    )


@pytest.fixture(scope="module")
def deep(robot):
    return build_deep_mpc_controller(robot, _config(), name="deep")


def test_deep_controller_is_typed_with_its_parts(deep):
    assert isinstance(deep, DeepMpcController) and deep.get_name() == "deep"
    parts = {
        "reference_governor": (deep.governor(), ReferenceGovernor),
        "tracking_mpc": (deep.mpc(), TrackingMPC),
        "adaptive_output_layer": (deep.layer(), AdaptiveOutputLayer),
        "replay_buffer": (deep.buffer(), ReplayBuffer),
        "feature_trainer": (deep.trainer(), FeatureTrainer),
    }
    for name, (part, kind) in parts.items():
        assert isinstance(part, kind)
        assert deep.GetSubsystemByName(name) is part


def test_port_accessors_name_the_ports(deep):
    assert deep.get_input_port_state().get_name() == "state"
    assert deep.get_input_port_target().get_name() == "target"
    names = [
        "control",
        "constraint_diagnostics",
        "mpc_control",
        "mpc_diagnostics",
        "predicted_states",
        "state_reference",
        "input_reference",
        "governor_diagnostics",
        "learning_control",
        "output_layer",
        "learning_diagnostics",
        "apparent_disturbance",
        "training_diagnostics",
        "buffer_diagnostics",
    ]
    for name in ("control", "constraint_diagnostics", "mpc_diagnostics"):
        assert getattr(deep, f"get_output_port_{name}")().get_name() == name
    exported = {
        deep.get_output_port(i).get_name() for i in range(deep.num_output_ports())
    }
    assert exported == set(names)


def test_tube_controller_and_learning_disabled(robot):
    tube = build_tube_mpc_controller(robot, _config())
    assert isinstance(tube, TubeMpcController) and tube.get_name() == ""
    off = replace(_config(), learning=replace(LEARNING, enabled=False))
    assert isinstance(build_deep_mpc_controller(robot, off), TubeMpcController)
    with pytest.raises(ValueError, match="learning.enabled"):
        DeepMpcController(robot, off)


def test_two_controllers_in_one_builder(robot):
    """Two unnamed controllers added with plain AddSystem build and run."""
    builder = DiagramBuilder()
    logs = []
    for make in (build_tube_mpc_controller, build_deep_mpc_controller):
        plant = builder.AddSystem(ControlAffinePlant(robot))
        controller = builder.AddSystem(make(robot, _config()))
        builder.Connect(plant.GetOutputPort("state"), controller.get_input_port_state())
        builder.Connect(
            controller.get_output_port_control(), plant.GetInputPort("control")
        )
        logs.append(
            LogVectorOutput(controller.get_output_port_control(), builder, 0.05)
        )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(4.5 * robot.time_step)
    context = simulator.get_context()
    tube, deep = (log.FindLog(context).data() for log in logs)
    assert tube.shape == deep.shape == (2, 5)
    np.testing.assert_array_equal(tube[:, 0], deep[:, 0])  # u^a_0 = 0
    assert not np.array_equal(tube, deep)


#: The outputs of the memory alone: no input reaches them in its sample.
_OF_THE_MEMORY = {
    "state_reference",
    "input_reference",
    "governor_diagnostics",
    "training_diagnostics",
    "buffer_diagnostics",
}


@pytest.mark.parametrize("kind", ["none", "ekf_disturbance"])
def test_only_the_state_reaches_the_outputs_in_its_sample(robot, kind):
    """Every controller's direct feedthrough is from ``state`` (the
    oracle's from ``disturbance`` too), never from ``target``: the governor
    reads a target in its update only, so a target computed from the
    plant's state closes no algebraic loop; the references and the
    trainer's and the buffer's diagnostics depend on the memory alone."""
    estimator = EstimatorConfig()
    if kind != "none":
        estimator = DISTURBANCE_FILTER
    config = replace(_config(), estimator=estimator)
    plan = build_tube_mpc_controller(robot, config).governor().default_plan
    for build in (*CONTROLLERS.values(), build_oracle_mpc_controller):
        controller = build(robot, config, reference_plan=plan)
        pairs = feedthroughs(controller)
        inputs = {"state"} | (
            {"disturbance"} if build is build_oracle_mpc_controller else set()
        )
        assert {i for i, _ in pairs} == inputs, build.__name__
        assert ("state", "control") in pairs, build.__name__
        assert not {o for _, o in pairs} & _OF_THE_MEMORY, build.__name__


def _skid_steer_loop(robot):
    controller = build_deep_mpc_controller(robot, _config("snopt"), name="deep")
    shifted = robot.initial_state + [0.05, 0.05, -0.05, 0, 0.1]
    # A training round at T_1 = 8, handed over at t_1 = 9.
    return build_closed_loop(robot, controller), [robot.initial_state, shifted], 18


def _filtered_loop(robot, build, estimator):
    """The controller ``build`` makes behind ``estimator``, on a noisy sensor."""
    config = replace(_config(), estimator=estimator)
    controller = build(robot, config, name="controller")
    sensor = NoisySensor(robot.time_step, SENSOR_STD, seed=3)
    shifted = robot.initial_state + [0.05, 0.05, -0.05, 0, 0.1]
    loop = build_closed_loop(robot, controller, sensor=sensor)
    return loop, [robot.initial_state, shifted], 18


def _estimated_loop(robot):
    """Deep MPC behind an extended Kalman filter."""
    std = SENSOR_STD
    estimator = EstimatorConfig(kind="ekf", measurement_std=std, process_std=std)
    return _filtered_loop(robot, build_deep_mpc_controller, estimator)


def _hybrid_disturbance_filter_loop(robot):
    """The hybrid (the map and the observer) behind the filter with a
    disturbance state: the observer and d̂ are in no other case here."""
    return _filtered_loop(robot, build_hybrid_mpc_controller, DISTURBANCE_FILTER)


def _torch_network_loop(robot):
    from tests.fixtures import residual_softsign

    controller = build_deep_mpc_controller(
        robot, _config(), name="deep", network=residual_softsign(5)
    )
    shifted = robot.initial_state + [0.05, 0.05, -0.05, 0, 0.1]
    return build_closed_loop(robot, controller), [robot.initial_state, shifted], 18


def _pendulum_config(config):
    return replace(config, learning=replace(LEARNING, projection="l1"))


def _multibody_pendulum_loop(robot):
    model, config, plant = packaged_pendulum()
    controller = build_deep_mpc_controller(
        model, _pendulum_config(config.controller), continuous_plant=True
    )
    loop = build_closed_loop(model, controller, plant=plant)
    return loop, [model.initial_state, model.initial_state + [0.1, 0.2]], 40


def _system_pendulum_loop(robot):
    model = PendulumSystemModel()
    config = _pendulum_config(packaged_pendulum()[1].controller)
    loop = build_closed_loop(model, build_deep_mpc_controller(model, config))
    return loop, [model.initial_state, model.initial_state + [0.1, 0.2]], 40


@pytest.mark.parametrize(
    "make_loop",
    [
        _skid_steer_loop,
        _estimated_loop,
        _hybrid_disturbance_filter_loop,
        _torch_network_loop,
        _multibody_pendulum_loop,
        _system_pendulum_loop,
    ],
    ids=[
        "skid-steer",
        "skid-steer-ekf",
        "skid-steer-hybrid-ekf-disturbance",
        "torch-network",
        "multibody-plant-model",
        "system-model",
    ],
)
def test_two_contexts_in_two_threads_equal_the_serial_runs(
    robot, make_loop, switch_often
):
    """Every solver program, every model's evaluation scratch and a torch
    network's module is per context (per thread): two contexts of one
    diagram simulated at once from two threads give the serial results bit
    for bit."""
    loop, starts, steps = make_loop(robot)

    def context_from(x0):
        context = loop.diagram.CreateDefaultContext()
        set_initial_state(loop, context, x0)
        return context

    serial = [simulate(loop, steps, context_from(x0)) for x0 in starts]
    contexts = [context_from(x0) for x0 in starts]
    barrier = threading.Barrier(2)
    errors = []

    def run(context):
        try:
            simulator = Simulator(loop.diagram, context)
            simulator.Initialize()
            barrier.wait()
            for k in range(steps):  # sample by sample, so the threads interleave
                simulator.AdvanceTo((k + 0.5) * loop.time_step)
        except Exception as error:  # reported below, not lost in the thread
            errors.append(error)
            barrier.abort()  # the other thread, at the barrier, fails too

    threads = [threading.Thread(target=run, args=(c,)) for c in contexts]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors
    for context, alone in zip(contexts, serial):
        logged = {"state": alone.states[:-1]} | alone.signals
        names = ("state", "control", "learning_control", "mpc_diagnostics")
        # The estimator's and the hybrid's observer's, where the loop has them.
        names += tuple(
            name
            for name in ("estimated_state", "disturbance_estimate", "observer_part")
            if name in loop.loggers
        )
        for name in names:
            data = loop.loggers[name].FindLog(context).data().T
            expected = logged[name]
            if name == "mpc_diagnostics":  # all but the wall time
                data, expected = np.delete(data, 2, 1), np.delete(expected, 2, 1)
            np.testing.assert_array_equal(data, expected)
