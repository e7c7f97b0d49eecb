import dataclasses
import gc
import weakref

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    GOVERNOR_SQP,
    ControllerConfig,
    ReferenceGovernorConfig,
    TrackingMpcConfig,
    replace,
)
from drake_deepmpc.controllers import (
    build_deep_mpc_controller,
    build_observer_mpc_controller,
    build_tube_mpc_controller,
)
from drake_deepmpc.models import ControlAffineModel
from drake_deepmpc.optimization import nlp
from drake_deepmpc.optimization.backends import Snopt
from drake_deepmpc.systems.reference_governor import (
    GovernorDiagnostics,
    InfeasibleReferenceError,
    ReferenceGovernor,
    tightened_sets,
)


def _governor_sqp(**changes):
    return dataclasses.replace(GOVERNOR_SQP, **changes)


def test_plan_satisfies_every_constraint_of_eq8(robot, controller_config, paper_plan):
    X, U = paper_plan.states, paper_plan.inputs
    N = controller_config.governor.horizon
    assert X.shape == (N + 1, 5) and U.shape == (N + 1, 2)
    np.testing.assert_array_equal(X[0], robot.initial_state)
    np.testing.assert_allclose(X[N], robot.state_setpoint, atol=1e-9)
    np.testing.assert_allclose(
        X[1:], robot.nominal_dynamics_batch(X[:-1], U[:-1]), atol=1e-8
    )
    lo, hi, (u_lo, u_hi) = tightened_sets(robot, controller_config)
    np.testing.assert_allclose(lo, 0.9 * robot.state_lower)
    # The paper's U_r = 0.9 Ū, Ū = {||u||_inf <= 10 − 0.6}, to the bit.
    np.testing.assert_array_equal(u_hi, np.full(2, 0.9 * (10 - 0.6)))
    np.testing.assert_array_equal(u_lo, -u_hi)
    assert np.all(X[1:] >= lo - 1e-9) and np.all(X[1:] <= hi + 1e-9)
    assert np.all(U[:-1] >= u_lo - 1e-9) and np.all(U[:-1] <= u_hi + 1e-9)
    np.testing.assert_array_equal(U[N], robot.input_setpoint)
    Q = np.diag(controller_config.mpc.state_weights)
    dx = X[:N] - robot.state_setpoint
    expected = np.einsum("ij,jk,ik->", dx, Q, dx) + np.sum(U[:N] ** 2)
    assert paper_plan.cost == pytest.approx(expected)


def test_ports_and_no_feedthrough(governor):
    assert [governor.get_input_port(i).get_name() for i in range(2)] == [
        "state",
        "target",
    ]
    assert governor.GetOutputPort("state_reference").size() == 11 * 5
    assert governor.GetOutputPort("input_reference").size() == 10 * 2
    assert governor.GetOutputPort("governor_diagnostics").size() == 6
    assert not governor.HasAnyDirectFeedthrough()


def test_preview_advances_and_holds_the_final_point(robot, governor, paper_plan):
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    simulator = Simulator(governor, context)
    simulator.Initialize()
    xr = governor.GetOutputPort("state_reference").Eval(context).reshape(11, 5)
    np.testing.assert_array_equal(xr, paper_plan.states[:11])
    simulator.AdvanceTo(95.5 * robot.time_step)  # step t = 96
    xr = governor.GetOutputPort("state_reference").Eval(context).reshape(11, 5)
    ur = governor.GetOutputPort("input_reference").Eval(context).reshape(10, 2)
    np.testing.assert_array_equal(xr[:5], paper_plan.states[96:101])
    np.testing.assert_array_equal(xr[5:], np.tile(paper_plan.states[100], (6, 1)))
    np.testing.assert_array_equal(ur[:4], paper_plan.inputs[96:100])
    np.testing.assert_array_equal(ur[4:], np.tile(robot.input_setpoint, (6, 1)))


def test_plans_from_the_state_read_at_initialization(robot, governor):
    x0 = robot.initial_state + np.array([0.1, 0.05, -0.1, 0.0, 0.0])
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, x0)
    Simulator(governor, context).Initialize()
    np.testing.assert_array_equal(governor.get_plan(context).states[0], x0)


def test_replans_from_the_next_reference_point_when_the_target_changes(
    robot, governor, paper_plan
):
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    target = governor.GetInputPort("target").FixValue(context, robot.state_setpoint)
    simulator = Simulator(governor, context)
    simulator.Initialize()
    simulator.AdvanceTo(9.5 * robot.time_step)  # t = 10, original plan
    new_target = robot.state_setpoint + np.array([0.0, 0.2, 0.0, 0.0, 0.0])
    target.GetMutableData().set_value(new_target)
    simulator.AdvanceTo(10.5 * robot.time_step)  # update at t = 10 re-plans
    plan = governor.get_plan(context)
    np.testing.assert_allclose(plan.states[0], paper_plan.states[11])
    np.testing.assert_allclose(plan.states[-1], new_target, atol=1e-9)
    xr = governor.GetOutputPort("state_reference").Eval(context).reshape(11, 5)
    np.testing.assert_allclose(xr[0], paper_plan.states[11])
    book = GovernorDiagnostics(
        governor.GetOutputPort("governor_diagnostics").Eval(context)
    )
    assert (book.step, book.plan_start, book.failed_replans) == (11, 11, 0)
    assert book.fallback_plans == 0
    assert book.plan_cost == pytest.approx(governor.get_plan(context).cost)


def test_a_target_that_is_not_finite_is_refused_and_the_plan_kept(
    robot, governor, paper_plan
):
    """A NaN set-point once ended the process (Drake's beq.allFinite()
    assertion inside the re-plan); now each sample it is on the port is
    refused and counted, and the next finite target re-plans."""
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    target = governor.GetInputPort("target").FixValue(context, robot.state_setpoint)
    simulator = Simulator(governor, context)
    simulator.Initialize()
    bad = robot.state_setpoint + np.array([np.nan, 0.0, 0.0, 0.0, 0.0])
    target.GetMutableData().set_value(bad)
    simulator.AdvanceTo(2.5 * robot.time_step)  # the updates at t = 0, 1, 2
    book = GovernorDiagnostics(
        governor.GetOutputPort("governor_diagnostics").Eval(context)
    )
    assert (book.refused_targets, book.failed_replans, book.plan_start) == (3, 0, 0)
    np.testing.assert_array_equal(governor.get_plan(context).states, paper_plan.states)
    new_target = robot.state_setpoint + np.array([0.0, 0.2, 0.0, 0.0, 0.0])
    target.GetMutableData().set_value(new_target)
    simulator.AdvanceTo(3.5 * robot.time_step)
    np.testing.assert_allclose(
        governor.get_plan(context).states[-1], new_target, atol=1e-9
    )
    fresh = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(fresh, robot.initial_state)
    governor.GetInputPort("target").FixValue(fresh, bad)
    with pytest.raises(ValueError, match="target=.* is invalid at initialization"):
        Simulator(governor, fresh).Initialize()


def test_the_sqp_plan_is_at_least_as_good_as_snopts(robot, controller_config):
    plans = {
        solver: ReferenceGovernor(
            robot,
            replace(controller_config, governor=ReferenceGovernorConfig(solver=solver)),
        ).default_plan
        for solver in ("sqp", "snopt")
    }
    assert plans["sqp"].solver == "sqp"
    assert plans["sqp"].cost <= plans["snopt"].cost * (1 + 1e-12)


def test_a_long_horizon_nlp_has_one_dynamics_constraint_per_knot(
    governor, robot, monkeypatch
):
    per_knot = governor.make_program(Snopt())
    assert len(per_knot.dynamics) == 100
    assert {b.variables().size for b in per_knot.dynamics} == {12}  # x_i, x_i+1, u_i
    monkeypatch.setattr(nlp, "_KNOT_CONSTRAINT_HORIZON", 101)
    whole = governor.make_program(Snopt())
    assert len(whole.dynamics) == 1
    xs = robot.state_setpoint
    us = robot.equilibrium_input(xs)
    a, b = (
        governor._solve(program, robot.initial_state, xs, us)
        for program in (per_knot, whole)
    )
    assert a.success and b.success
    np.testing.assert_allclose(a.states, b.states, atol=1e-6)
    assert a.cost == pytest.approx(b.cost, rel=1e-9)


def test_an_sqp_that_converges_on_its_last_allowed_qp_needs_no_fallback(robot):
    # The paper's plan converges in 5 QPs.
    governor_config = ReferenceGovernorConfig(solver=_governor_sqp(iterations=5))
    config = replace(ControllerConfig(), governor=governor_config)
    assert ReferenceGovernor(robot, config).default_plan.solver == "sqp"


def test_an_sqp_that_raises_falls_back(robot, governor, paper_plan, monkeypatch):
    program = governor.make_program()

    def raises(*args, **kwargs):
        raise ValueError("eigh did not converge")

    monkeypatch.setattr(program, "solve", raises)
    plan = governor.plan(robot.initial_state, robot.state_setpoint, program)
    assert plan.solver == "snopt"
    assert plan.cost == pytest.approx(paper_plan.cost, rel=1e-6)


@pytest.mark.parametrize("solver", ["sqp", "snopt", "ipopt"])
def test_a_dropped_program_is_freed(governor, robot, solver):
    # The NLP's dynamics constraint is a Python function held by C++: were it
    # a method of the program, each fallback re-plan would leak a program.
    program = governor.make_program(ReferenceGovernorConfig(solver=solver).backend())
    program.solve(np.tile(robot.initial_state, (101, 1)), np.zeros((100, 2)))
    alive = weakref.ref(program)
    del program
    gc.collect()
    assert alive() is None


def test_a_plan_the_sqp_does_not_converge_on_falls_back_and_is_counted(
    robot, paper_plan
):
    # Two QPs from the straight line are far from a fixed point.
    governor_config = ReferenceGovernorConfig(solver=_governor_sqp(iterations=2))
    config = replace(ControllerConfig(), governor=governor_config)
    governor = ReferenceGovernor(robot, config)
    assert governor.default_plan.solver == "snopt"
    assert governor.default_plan.cost == pytest.approx(paper_plan.cost, rel=1e-6)
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    target = governor.GetInputPort("target").FixValue(context, robot.state_setpoint)
    simulator = Simulator(governor, context)
    simulator.Initialize()

    def fallback_plans():
        port = governor.GetOutputPort("governor_diagnostics")
        return GovernorDiagnostics(port.Eval(context)).fallback_plans

    assert fallback_plans() == 1
    target.GetMutableData().set_value(robot.state_setpoint + [0.0, 0.2, 0, 0, 0])
    simulator.AdvanceTo(1.5 * robot.time_step)  # a re-plan, by the fallback too
    assert governor.get_plan(context).states[-1][1] == pytest.approx(
        0.2 + robot.state_setpoint[1]
    )
    assert fallback_plans() == 2


def test_a_failed_replan_keeps_the_plan_and_is_counted(robot, governor, paper_plan):
    context = governor.CreateDefaultContext()
    governor.GetInputPort("state").FixValue(context, robot.initial_state)
    target = governor.GetInputPort("target").FixValue(context, robot.state_setpoint)
    simulator = Simulator(governor, context)
    simulator.Initialize()
    # Out of reach: x^s with a cross-track error outside X_r.
    target.GetMutableData().set_value(robot.state_setpoint + [0.0, 0.49, 0, 0, 0])
    simulator.AdvanceTo(3.5 * robot.time_step)
    assert governor.failed_replans(context) == 1  # one change, one attempt
    np.testing.assert_array_equal(governor.get_plan(context).states, paper_plan.states)
    book = GovernorDiagnostics(
        governor.GetOutputPort("governor_diagnostics").Eval(context)
    )
    assert book.failed_replans == 1 and book.plan_start == 0


def test_infeasible_program_names_the_sets_to_relax(robot):
    config = replace(ControllerConfig(), governor=ReferenceGovernorConfig(horizon=3))
    with pytest.raises(InfeasibleReferenceError, match="Relax X_r/U_r"):
        ReferenceGovernor(robot, config)


def test_setpoint_outside_tightened_set_is_rejected(robot):
    config = replace(
        ControllerConfig(), governor=ReferenceGovernorConfig(tightening=0.5)
    )
    with pytest.raises(ValueError, match="outside the tightened X_r"):
        ReferenceGovernor(robot, config)


def test_a_given_default_plan_is_used_and_checked(robot, controller_config, governor):
    again = ReferenceGovernor(robot, controller_config, governor.default_plan)
    assert again.default_plan is governor.default_plan
    wrong = replace(governor.default_plan, states=governor.default_plan.states[:-1])
    with pytest.raises(ValueError, match="default_plan"):
        ReferenceGovernor(robot, controller_config, wrong)


class _UprightPendulum(ControlAffineModel):
    """A pendulum balanced upright at θ = π: its X excludes the origin."""

    def __init__(self):
        super().__init__(
            time_step=0.05,
            state_lower=[np.pi - 0.6, -1.5],
            state_upper=[np.pi + 1.0, 1.5],
            u_max=3.0,
            initial_state=[np.pi - 0.5, 0.0],
            state_setpoint=[np.pi, 0.0],
        )

    def f(self, x):
        q, qd = x
        acc = -9.81 / 0.5 * np.sin(q) - 0.1 * qd
        return np.array([q + 0.05 * qd, qd + 0.05 * acc])

    def g(self, x):
        return np.array([[0.0], [0.05 / (0.5 * 0.5**2)]])

    def h(self, x):
        return np.array([-0.2 * x[1]])


def _upright_config(center):
    return ControllerConfig(
        learning_authority=0.5,
        mpc=TrackingMpcConfig(
            state_weights=[10.0, 0.1], input_weights=[0.1], terminal_weights=[1e3] * 2
        ),
        governor=ReferenceGovernorConfig(horizon=40, tightening_center=center),
    )


@pytest.mark.parametrize(
    "center, c",
    [("box_center", [np.pi + 0.2, 0.0]), ("setpoint", [np.pi, 0.0])],
)
def test_tightening_about_a_centre_inside_x(center, c):
    model = _UprightPendulum()
    config = _upright_config(center)
    lo, hi, (u_lo, u_hi) = tightened_sets(model, config)
    np.testing.assert_allclose(lo, c + 0.9 * (model.state_lower - c))
    np.testing.assert_allclose(hi, c + 0.9 * (model.state_upper - c))
    np.testing.assert_array_equal(u_hi, [0.9 * (3.0 - 0.5)])
    np.testing.assert_array_equal(u_lo, -u_hi)
    plan = ReferenceGovernor(model, config).default_plan
    X = plan.states[1:]
    assert np.all(X >= lo - 1e-9) and np.all(X <= hi + 1e-9)
    # The shrunken bound on θ̇ (1.35 < 1.5) is what holds the swing-up back.
    assert np.max(X[:, 1]) == pytest.approx(hi[1], abs=1e-6)


def test_a_closed_loop_runs_with_x_away_from_the_origin():
    model = _UprightPendulum()
    config = _upright_config("setpoint")
    loop = build_closed_loop(model, build_tube_mpc_controller(model, config))
    log = simulate(loop, 20)
    assert model.state_violation(log.states) == 0.0
    assert np.all(np.abs(log["control"]) <= model.u_max + 1e-9)


def test_tightening_about_the_origin_needs_the_origin_in_x():
    model = _UprightPendulum()
    with pytest.raises(ValueError, match="tightening_center='origin'.*contain it"):
        ReferenceGovernor(model, _upright_config("origin"))


def test_origin_tightening_is_the_paper_scaling(robot, controller_config):
    lo, hi, _ = tightened_sets(robot, controller_config)
    np.testing.assert_array_equal(
        lo, controller_config.governor.tightening * robot.state_lower
    )
    np.testing.assert_array_equal(
        hi, controller_config.governor.tightening * robot.state_upper
    )


def test_a_measured_x0_outside_x_is_named_at_initialization(robot, governor):
    loop = build_closed_loop(
        robot,
        build_tube_mpc_controller(
            robot, ControllerConfig(), reference_plan=governor.default_plan
        ),
    )
    context = loop.diagram.CreateDefaultContext()
    x0 = robot.initial_state.copy()
    x0[1] = 0.8  # y, outside X's [-0.5, 0.5]
    loop.plant.GetMyMutableContextFromRoot(context).SetDiscreteState(x0)
    with pytest.raises(InfeasibleReferenceError) as error:
        Simulator(loop.diagram, context).Initialize()
    message = str(error.value)
    assert "x_0=[-1.0, 0.8," in message and "lies outside X" in message
    assert "x_0[1] (y [m]) = 0.8 not in [-0.5, 0.5]" in message
    assert "Relax" not in message


@pytest.mark.parametrize(
    "build",
    [
        build_tube_mpc_controller,
        build_deep_mpc_controller,
        build_observer_mpc_controller,
    ],
)
def test_an_unconnected_state_input_names_the_controller_at_initialization(
    robot, governor, build
):
    builder = DiagramBuilder()
    builder.AddSystem(
        build(
            robot,
            ControllerConfig(),
            name="my_controller",
            reference_plan=governor.default_plan,
        )
    )
    diagram = builder.Build()
    diagram.set_name("user_diagram")
    message = (
        r"the input port 'state' of the controller ::user_diagram::my_controller "
        r"is not connected \(the measured x_t; the reference governor reads x_0"
    )
    with pytest.raises(RuntimeError, match=message):
        Simulator(diagram).Initialize()
    # Before any initialization, the first evaluation of the control fails
    # the same way.
    controller = diagram.GetSubsystemByName("my_controller")
    context = diagram.CreateDefaultContext()
    with pytest.raises(RuntimeError, match="::user_diagram::my_controller is not"):
        controller.GetOutputPort("control").Eval(
            controller.GetMyContextFromRoot(context)
        )
