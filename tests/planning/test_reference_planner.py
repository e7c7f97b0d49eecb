import gc
import pickle
import weakref

import numpy as np
import pytest

from drake_deepmpc.config import (
    GOVERNOR_SQP,
    replace,
)
from drake_deepmpc.optimization import nlp
from drake_deepmpc.planning import (
    InfeasibleReferenceError,
    ReferencePlanner,
    setpoint_problem,
    tightened_sets,
)
from tests.fixtures import (
    UprightPendulum,
    paper_controller,
    paper_governor,
    upright_config,
)


def _plan_from_x0(model, config):
    return ReferencePlanner(model, config).plan(
        model.initial_state, model.state_setpoint
    )


def _governor_sqp(**changes):
    return replace(GOVERNOR_SQP, **changes)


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


def test_the_sqp_plan_is_at_least_as_good_as_snopts(robot, controller_config):
    plans = {
        solver: _plan_from_x0(
            robot,
            replace(controller_config, governor=paper_governor(solver=solver)),
        )
        for solver in ("sqp", "snopt")
    }
    assert plans["sqp"].solver == "sqp"
    assert plans["sqp"].cost <= plans["snopt"].cost * (1 + 1e-12)


def test_a_long_horizon_nlp_has_one_dynamics_constraint_per_knot(
    robot, controller_config, monkeypatch
):
    governor = paper_governor(solver="snopt")
    config = replace(controller_config, governor=governor)
    planner = ReferencePlanner(robot, config)
    per_knot = planner.make_program()
    assert len(per_knot.dynamics) == 100
    assert {b.variables().size for b in per_knot.dynamics} == {12}  # x_i, x_i+1, u_i
    monkeypatch.setattr(nlp, "KNOT_CONSTRAINT_HORIZON", 101)
    whole = planner.make_program()
    assert len(whole.dynamics) == 1
    a, b = (
        planner.plan(robot.initial_state, robot.state_setpoint, program)
        for program in (per_knot, whole)
    )
    np.testing.assert_allclose(a.states, b.states, atol=1e-6)
    assert a.cost == pytest.approx(b.cost, rel=1e-9)


def test_an_sqp_that_converges_on_its_last_allowed_qp_needs_no_fallback(robot):
    # The paper's plan converges in 5 QPs.
    governor_config = paper_governor(solver=_governor_sqp(iterations=5))
    config = replace(paper_controller(), governor=governor_config)
    assert _plan_from_x0(robot, config).solver == "sqp"


def test_an_sqp_that_raises_falls_back(robot, planner, paper_plan, monkeypatch):
    program = planner.make_program()

    def raises(*args, **kwargs):
        raise ValueError("eigh did not converge")

    monkeypatch.setattr(program, "solve", raises)
    plan = planner.plan(robot.initial_state, robot.state_setpoint, program)
    assert plan.solver == "snopt"
    assert plan.cost == pytest.approx(paper_plan.cost, rel=1e-6)


@pytest.mark.parametrize("solver", ["sqp", "snopt", "ipopt"])
def test_a_dropped_program_is_freed(planner, robot, solver):
    # The NLP's dynamics constraint is a Python function held by C++: were it
    # a method of the program, each fallback re-plan would leak a program.
    program = planner.make_program(paper_governor(solver=solver).backend())
    program.solve(np.tile(robot.initial_state, (101, 1)), np.zeros((100, 2)))
    alive = weakref.ref(program)
    del program
    gc.collect()
    assert alive() is None


def test_infeasible_program_names_the_sets_to_relax(robot):
    config = replace(paper_controller(), governor=paper_governor(horizon=3))
    with pytest.raises(InfeasibleReferenceError, match="Relax X_r/U_r"):
        _plan_from_x0(robot, config)


def test_setpoint_outside_tightened_set_is_rejected(robot):
    config = replace(
        paper_controller(), governor=paper_governor(tightening=0.5)
    )
    with pytest.raises(ValueError, match="outside the tightened X_r"):
        ReferencePlanner(robot, config)


@pytest.mark.parametrize(
    "center, c",
    [("box_center", [np.pi + 0.2, 0.0]), ("setpoint", [np.pi, 0.0])],
)
def test_tightening_about_a_centre_inside_x(center, c):
    model = UprightPendulum()
    config = upright_config(center)
    lo, hi, (u_lo, u_hi) = tightened_sets(model, config)
    np.testing.assert_allclose(lo, c + 0.9 * (model.state_lower - c))
    np.testing.assert_allclose(hi, c + 0.9 * (model.state_upper - c))
    np.testing.assert_array_equal(u_hi, [0.9 * (3.0 - 0.5)])
    np.testing.assert_array_equal(u_lo, -u_hi)
    plan = _plan_from_x0(model, config)
    X = plan.states[1:]
    assert np.all(X >= lo - 1e-9) and np.all(X <= hi + 1e-9)
    # The shrunken bound on θ̇ (1.35 < 1.5) is what holds the swing-up back.
    assert np.max(X[:, 1]) == pytest.approx(hi[1], abs=1e-6)


def test_tightening_about_the_origin_needs_the_origin_in_x():
    model = UprightPendulum()
    with pytest.raises(ValueError, match="tightening_center='origin'.*contain it"):
        ReferencePlanner(model, upright_config("origin"))


def test_origin_tightening_is_the_paper_scaling(robot, controller_config):
    lo, hi, _ = tightened_sets(robot, controller_config)
    np.testing.assert_array_equal(
        lo, controller_config.governor.tightening * robot.state_lower
    )
    np.testing.assert_array_equal(
        hi, controller_config.governor.tightening * robot.state_upper
    )


@pytest.mark.parametrize(
    "offset, u_max, authority, cause",
    [
        # u^s = 2.4525 sin 0.6 = 1.385 (0.7: 1.580).
        (0.6, 1.0, 0.0, "outside U = [-1, 1]; allowed: an x^s that an input"),
        (0.7, 3.0, 1.5, "outside Ū = [-1.5, 1.5]; allowed: u^s inside Ū"),
        (0.6, 3.0, 1.5, "outside U_r = [-1.35, 1.35]; allowed: u^s inside U_r"),
        # 3 − 1.5799/0.9: the largest authority whose U_r holds it.
        (0.7, 3.0, 1.5, "lower learning_authority to at most 1.245"),
        # 1.385 > 0.9·1.5 even at u^a_max = 0.
        (0.6, 1.5, 0.0, "no learning authority does: raise governor.tightening"),
    ],
)
def test_a_setpoint_held_only_outside_the_input_sets_names_which(
    offset, u_max, authority, cause
):
    model = UprightPendulum(offset, u_max)
    config = replace(upright_config("box_center"), learning_authority=authority)
    with pytest.raises(ValueError) as error:
        ReferencePlanner(model, config)
    message = str(error.value)
    assert message.startswith(f"state_setpoint=[{np.pi + offset}, 0.0] is invalid")
    assert "holding it takes u^s = [" in message and cause in message
    assert "Relax" not in message


def test_a_planner_pickles_and_plans_the_same_bits(robot, planner, paper_plan):
    """The worker process plans with a pickled copy: the same plan."""
    copy = pickle.loads(pickle.dumps(planner))
    plan = copy.plan(robot.initial_state, robot.state_setpoint)
    np.testing.assert_array_equal(plan.states, paper_plan.states)
    np.testing.assert_array_equal(plan.inputs, paper_plan.inputs)
    assert plan.cost == paper_plan.cost


def test_a_replan_is_none_where_eq8_finds_no_trajectory(robot):
    """N_ref = 40 samples (2 s): 1.8 m backwards does not fit (at most
    0.55 m/s in reverse, inside X_r); the target itself is a valid x^s."""
    config = replace(paper_controller(), governor=paper_governor(horizon=40))
    planner = ReferencePlanner(robot, config)
    far = np.array([-1.8, 0.0, 0.0, -0.8, 0.0])  # in X_r, at rest, held by u = 0
    assert setpoint_problem(robot, config, far) is None
    assert planner.target_problem(far) is None
    request = np.concatenate([robot.initial_state, far])
    plan, seconds = planner.replan(request, planner.make_programs())
    assert plan is None and seconds > 0
    with pytest.raises(InfeasibleReferenceError, match="found no trajectory"):
        planner.plan(robot.initial_state, far)
