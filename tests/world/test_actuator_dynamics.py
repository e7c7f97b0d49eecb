"""The skid-steer's unmodelled actuator: an input delay of d samples and a
first-order lag, in front of the plant."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import run_episodes
from drake_deepmpc.experiments.robots import SkidSteerConfig
from drake_deepmpc.world.actuator_dynamics import ActuatedPlant, ActuatorDynamics
from drake_deepmpc.world.plant import ControlAffinePlant, DisturbanceJumpPlant
from tests.fixtures import paper_controller, paper_mpc

TS = 0.05


def _commands(samples):
    """u_0..u_{samples−1}: a different command at every sample."""
    k = np.arange(1.0, samples + 1.0)
    return np.column_stack([k, -(k**2)])


def _applied(system, commands):
    """v_0..v_{K−1}: ``applied_control`` at each t_k, which is what a plant
    sampled at t_k reads (the state after sample k−1's update, input u_k)."""
    context = system.CreateDefaultContext()
    simulator = Simulator(system, context)
    applied = []
    for k, u in enumerate(commands):
        system.GetInputPort("control").FixValue(context, u)
        applied.append(system.GetOutputPort("applied_control").Eval(context).copy())
        simulator.AdvanceTo((k + 0.5) * TS)  # sample k's update
    return np.array(applied)


def _lagged(w, tau):
    """v_k = a v_{k−1} + (1 − a) w_k, v_{−1} = 0, a = exp(−Ts/τ)."""
    a, v, out = math.exp(-TS / tau), np.zeros(w.shape[1]), []
    for w_k in w:
        v = a * v + (1 - a) * w_k
        out.append(v)
    return np.array(out)


def test_a_delay_of_two_samples_applies_zeros_then_u0_u1():
    u = _commands(6)
    system = ActuatorDynamics(TS, 2, delay=2)
    assert not system.HasDirectFeedthrough(0, 0)
    np.testing.assert_array_equal(
        _applied(system, u), np.vstack([np.zeros((2, 2)), u[:4]])
    )


def test_a_lag_follows_its_recursion_and_sees_the_current_command():
    u = _commands(8)
    system = ActuatorDynamics(TS, 2, lag=0.1)
    assert system.HasDirectFeedthrough(0, 0)  # v_k depends on u_k
    np.testing.assert_allclose(_applied(system, u), _lagged(u, 0.1), rtol=1e-15)


def test_a_delay_then_a_lag_lags_the_delayed_command():
    u = _commands(8)
    system = ActuatorDynamics(TS, 2, delay=1, lag=0.2)
    assert not system.HasDirectFeedthrough(0, 0)
    delayed = np.vstack([np.zeros((1, 2)), u[:-1]])
    np.testing.assert_allclose(_applied(system, u), _lagged(delayed, 0.2), rtol=1e-15)


def test_no_delay_and_no_lag_is_the_command_itself():
    u = _commands(4)
    np.testing.assert_array_equal(_applied(ActuatorDynamics(TS, 2), u), u)


def test_the_plant_behind_the_actuator_is_driven_by_v_k():
    config = SkidSteerConfig(
        input_delay=1,
        input_lag=0.1,
        disturbance_jump=[1.5, -0.5],
        disturbance_jump_sample=2,
    )
    robot = config.make_model()
    plant = config.make_plant(robot)
    assert isinstance(plant, ActuatedPlant)
    assert isinstance(plant.plant(), DisturbanceJumpPlant)  # composed with h's jump
    assert plant.get_input_port(0).get_name() == "control"
    assert [plant.get_output_port(i).get_name() for i in range(2)] == [
        "state",
        "disturbance",
    ]
    assert not plant.HasAnyDirectFeedthrough()
    u = _commands(5)
    context = plant.CreateDefaultContext()
    simulator = Simulator(plant, context)
    states = [plant.GetOutputPort("state").Eval(context).copy()]
    for k, u_k in enumerate(u):
        plant.GetInputPort("control").FixValue(context, u_k)
        simulator.AdvanceTo((k + 0.5) * TS)
        states.append(plant.GetOutputPort("state").Eval(context).copy())
    v = _lagged(np.vstack([np.zeros((1, 2)), u[:-1]]), 0.1)
    expected = [np.asarray(robot.initial_state, dtype=float)]
    for k, v_k in enumerate(v):
        jump = np.array([1.5, -0.5]) if k >= 2 else np.zeros(2)
        expected.append(robot.true_dynamics(expected[-1], v_k + jump))
    np.testing.assert_allclose(states, expected, atol=1e-14)


def test_the_default_plant_is_unchanged():
    config = SkidSteerConfig()
    assert config.make_plant(config.make_model()) is None
    paper = load_config().model
    assert (paper.input_delay, paper.input_lag) == (0, 0.0)
    assert paper.make_plant(paper.make_model()) is None
    jump = SkidSteerConfig(disturbance_jump=[1.0, 1.0])
    assert type(jump.make_plant(jump.make_model())) is DisturbanceJumpPlant
    lag = SkidSteerConfig(input_lag=0.1)
    plant = lag.make_plant(lag.make_model())
    assert type(plant.plant()) is ControlAffinePlant


def test_a_delayed_tube_mpc_loop_runs_on_the_delayed_plant():
    base = replace(load_config(), steps=10)
    delayed = replace(base, model=replace(base.model, input_delay=1))
    (nominal,) = run_episodes(base, 1, controllers=["tube"])
    (late,) = run_episodes(delayed, 1, controllers=["tube"])
    states, u = late["tube"].log.states, late["tube"].log.inputs
    assert states.shape == (11, 5) and np.all(np.isfinite(states))
    assert not np.allclose(states, nominal["tube"].log.states)
    # x_{k+1} is eq. (1) with u_{k−1} (0 at k = 0), not with u_k.
    robot = delayed.model.make_model()
    applied = np.vstack([np.zeros((1, 2)), u[:-1]])
    for k in range(10):
        np.testing.assert_allclose(
            states[k + 1], robot.true_dynamics(states[k], applied[k]), atol=1e-12
        )


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"input_delay": -1}, "input_delay"),
        ({"input_delay": 1.5}, "input_delay"),
        ({"input_lag": -0.1}, "input_lag"),
        ({"input_lag": float("nan")}, "input_lag"),
        ({"input_lag": float("inf")}, "input_lag"),
    ],
)
def test_bad_actuator_options_name_the_field(changes, field):
    with pytest.raises(ValueError, match=f"model.{field}=.* allowed"):
        SkidSteerConfig(**changes).validate()


def test_a_bypassed_part_of_the_command_is_applied_at_once():
    """v_k = A(u − c)_k + c_k: the delay and the lag act on u − c only."""
    u, c = _commands(8), 0.1 * _commands(8)[::-1]
    system = ActuatorDynamics(TS, 2, delay=1, lag=0.2)
    context = system.CreateDefaultContext()
    simulator = Simulator(system, context)
    applied = []
    for k in range(len(u)):
        system.GetInputPort("control").FixValue(context, u[k])
        system.GetInputPort("bypass_control").FixValue(context, c[k])
        applied.append(system.GetOutputPort("applied_control").Eval(context).copy())
        simulator.AdvanceTo((k + 0.5) * TS)
    delayed = np.vstack([np.zeros((1, 2)), (u - c)[:-1]])
    np.testing.assert_allclose(applied, _lagged(delayed, 0.2) + c, rtol=1e-14)


def test_the_oracle_cancels_h_when_its_input_acts():
    """Behind a delay and a lag the oracle's u^a = −h(x_k) bypasses the
    actuator: what reaches the plant beyond the lagged, delayed u^m is
    h(x_k) + u^a_k = 0, so the oracle is the error of a perfect cancellation
    of h, the actuator acting on u^m alone."""
    from drake_deepmpc.closed_loop import build_closed_loop, simulate
    from drake_deepmpc.controllers import build_oracle_mpc_controller

    model_config = SkidSteerConfig(input_delay=1, input_lag=0.1)
    robot = model_config.make_model()
    config = paper_controller(
        learning_authority=3.5, mpc=paper_mpc(solver="daqp")
    )
    controller = build_oracle_mpc_controller(robot, config)
    loop = build_closed_loop(robot, controller, plant=model_config.make_plant(robot))
    log = simulate(loop, 30)
    h = log["disturbance"]
    assert np.max(np.abs(h)) < 3.5 and np.max(np.abs(h)) > 1.0  # never clipped
    mpc_applied = _applied(ActuatorDynamics(TS, 2, 1, 0.1), log["mpc_control"])
    x = log.states
    felt = [
        robot.g_pinv(x[k]) @ (x[k + 1] - robot.f(x[k])) - mpc_applied[k]
        for k in range(30)
    ]  # h(x_k) + the applied u^a
    np.testing.assert_allclose(felt, 0.0, rtol=0, atol=1e-9)
