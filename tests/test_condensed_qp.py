"""The condensed fast path of the real-time QP against the plain Drake
`Solve` of the full program."""

import warnings

import numpy as np
import pytest
from pydrake.solvers import SolutionResult

from drake_deepmpc import trajectory_program
from drake_deepmpc.config import ControllerConfig, TrackingMpcConfig, replace
from drake_deepmpc.systems.reference_governor import reference_preview
from drake_deepmpc.systems.tracking_mpc import (
    TrackingMPC,
    first_input_bounds,
    shifted_guess,
)
from drake_deepmpc.trajectory_program import _box_qp, _solve


def _mpc(robot, solver, **mpc):
    config = replace(ControllerConfig(), mpc=TrackingMpcConfig(solver=solver, **mpc))
    return TrackingMPC(robot, config)


def _sample(robot, mpc, paper_plan, seed, adversarial):
    rng = np.random.default_rng(seed)
    xr, ur = reference_preview(paper_plan, int(rng.integers(0, 60)), mpc.horizon)
    x = xr[0] + rng.normal(scale=[0.05, 0.05, 0.1, 0.1, 0.3])
    ua = 0.6 * rng.choice([-1.0, 1.0], size=2) if adversarial else np.zeros(2)
    return x, ua, xr, ur


def _set_up(mpc, program, x, ua, xr, ur):
    program.set_state_bounds(0, x, x)
    program.set_input_bounds(0, *first_input_bounds(mpc.model, ua))
    program.set_reference(xr, ur)
    return shifted_guess(mpc.model, x, ua, ur, None, mpc.u_bar)


# Tolerances of the full solve: OSQP (eps 1e-8, polished) is near exact,
# Clarabel stops at its default 1e-8 gaps; Q_f = 1e5 amplifies either.
TOLERANCE = {"osqp": 1e-7, "clarabel": 2e-5}


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
@pytest.mark.parametrize("iterations", [1, 3])
@pytest.mark.parametrize("seed", range(4))
def test_condensed_equals_the_full_drake_solve(
    robot, paper_plan, solver, iterations, seed
):
    mpc = _mpc(robot, solver, sqp_iterations=iterations)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=seed % 2 == 1)
    fast, full = mpc.make_program(), mpc.make_program()
    full.condensed = False
    guess = _set_up(mpc, fast, x, ua, xr, ur)
    _set_up(mpc, full, x, ua, xr, ur)
    a, b = fast.solve(*guess), full.solve(*guess)
    assert (fast.last_path, full.last_path) == ("condensed", "full")
    assert a.success and b.success
    assert a.status == b.status == SolutionResult.kSolutionFound
    tol = TOLERANCE[solver]
    np.testing.assert_allclose(a.inputs, b.inputs, atol=tol)
    np.testing.assert_allclose(a.states, b.states, atol=tol)
    np.testing.assert_array_equal(a.states[0], x)
    assert a.cost == pytest.approx(b.cost, rel=1e-8, abs=1e-6)
    # The condensed solution is the exact minimizer: no higher than the
    # solver's up to its tolerance.
    assert a.cost <= b.cost + 1e-6 * max(1.0, abs(b.cost))
    assert a.solve_time > 0


def test_cost_is_the_full_programs_cost_at_the_solution(robot, paper_plan):
    mpc = _mpc(robot, "osqp")
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 3, adversarial=True)
    program = mpc.make_program()
    solution = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    prog = program.prog
    values = np.zeros(prog.num_vars())
    prog.SetDecisionVariableValueInVector(program.x, solution.states, values)
    prog.SetDecisionVariableValueInVector(program.u, solution.inputs, values)
    expected = sum(prog.EvalBinding(b, values)[0] for b in prog.GetAllCosts())
    assert solution.cost == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_active_input_bounds_hold_and_are_met(robot, paper_plan, seed):
    mpc = _mpc(robot, "osqp")
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
    program = mpc.make_program()
    # Push the inputs onto their bounds: a large input reference, weighted.
    ur = np.full_like(ur, 50.0 * (-1) ** seed)
    solution = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "condensed" and solution.success
    lower, upper = first_input_bounds(robot, ua)
    assert np.all(solution.inputs[0] >= lower) and np.all(solution.inputs[0] <= upper)
    assert np.max(np.abs(solution.inputs[1:])) <= mpc.u_bar
    full = mpc.make_program()
    full.condensed = False
    reference = full.solve(*_set_up(mpc, full, x, ua, xr, ur))
    np.testing.assert_allclose(solution.inputs, reference.inputs, atol=1e-6)


def test_mpc_samples_through_the_fast_path_keep_eq10_and_eq12(robot, paper_plan):
    mpc = _mpc(robot, "clarabel")
    program = mpc.make_program()
    for seed in range(6):
        x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
        step = mpc.solve(x, ua, xr, ur, None, program)
        assert step.solved and program.last_path == "condensed"
        assert np.max(np.abs(step.inputs[0] + ua)) <= robot.u_max + 1e-12
        assert np.max(np.abs(step.inputs[1:])) <= mpc.u_bar + 1e-12


def test_a_program_the_user_extended_is_solved_in_full(robot, paper_plan):
    mpc = _mpc(robot, "osqp")
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 0, adversarial=False)
    program = mpc.make_program()
    free = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "condensed"
    # A user's constraint: the heading at the end of the horizon.
    bound = free.states[-1, 2] - 0.05
    program.prog.AddLinearConstraint(program.x[-1, 2] <= bound)
    extended = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "full" and extended.success
    assert extended.states[-1, 2] <= bound + 1e-6
    assert extended.cost > free.cost


def test_state_bounds_beyond_x0_are_solved_in_full(robot, paper_plan):
    mpc = _mpc(robot, "osqp")
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 1, adversarial=False)
    program = mpc.make_program()
    program.set_state_bounds(3, np.full(5, -np.inf), np.full(5, np.inf))
    program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "condensed"
    program.set_state_bounds(3, np.full(5, -10.0), np.full(5, 10.0))
    program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "full"


def test_box_qp_meets_the_kkt_conditions(rng):
    for _ in range(20):
        L = rng.normal(size=(12, 12))
        H = L @ L.T + 0.1 * np.eye(12)
        g = 5.0 * rng.normal(size=12)
        lower, upper = -np.ones(12), np.ones(12)
        v = _box_qp(H, g, lower, upper)
        assert v is not None
        gradient = H @ v + g
        free = (v > lower) & (v < upper)
        np.testing.assert_allclose(gradient[free], 0.0, atol=1e-9)
        assert np.all(gradient[v == lower] >= -1e-9)
        assert np.all(gradient[v == upper] <= 1e-9)
    assert _box_qp(np.eye(2), np.zeros(2), np.ones(2), np.zeros(2)) is None


@pytest.mark.parametrize("kernel", ["lapack", "public"])
def test_the_lapack_kernel_is_np_linalg_solve_and_a_singular_qp_is_unsolved(
    rng, monkeypatch, kernel
):
    if kernel == "public":  # as if numpy had moved its private kernel
        monkeypatch.setattr(trajectory_program, "_lapack_solve", None)
    for size in (1, 5, 20, 60):
        L = rng.normal(size=(size, size))
        H, b = L @ L.T + np.eye(size), rng.normal(size=size)
        np.testing.assert_array_equal(_solve(H, b), np.linalg.solve(H, b))
    singular = np.array([[1.0, 1.0], [1.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning either
        assert not np.isfinite(_solve(singular, np.ones(2))).any()
        assert _box_qp(singular, np.array([1.0, -1.0]), -np.ones(2), np.ones(2)) is None


def test_the_program_read_after_condensed_solves_holds_every_setters_change(
    robot, paper_plan
):
    # The condensed path never reads the Drake bindings, so the setters
    # defer their updates; whoever reads the program must see all of them.
    mpc = _mpc(robot, "clarabel")
    program = mpc.make_program()
    for seed in range(3):
        x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
        program.solve(*_set_up(mpc, program, x, ua, xr, ur))
        assert program.last_path == "condensed"
    reference = mpc.make_program()
    reference.condensed = False
    guess = _set_up(mpc, reference, x, ua, xr, ur)
    box = program.bounds.evaluator()
    np.testing.assert_array_equal(
        box.lower_bound(), reference.bounds.evaluator().lower_bound()
    )
    np.testing.assert_array_equal(
        box.upper_bound(), reference.bounds.evaluator().upper_bound()
    )
    cost = program.reference_cost.evaluator()
    np.testing.assert_array_equal(cost.a(), reference.reference_cost.evaluator().a())
    assert cost.b() == reference.reference_cost.evaluator().b()
    # And a Drake solve of the read program, linearized about the guess (the
    # condensed path leaves the dynamics as they were), is the full solve.
    from pydrake.solvers import Solve

    program.linearize(*guess)
    result = Solve(program.prog, np.concatenate([g.ravel() for g in guess]))
    expected = reference.solve(*guess)
    np.testing.assert_allclose(
        result.GetSolution(program.u), expected.inputs, atol=TOLERANCE["clarabel"]
    )


@pytest.mark.parametrize("seed", range(3))
def test_the_rollout_hint_changes_nothing_but_the_work(robot, paper_plan, seed):
    # The MPC's guess is a rollout of f̄, so its defects are zero: with the
    # hint the QP skips evaluating f̄ and must find the same step.
    mpc = _mpc(robot, "clarabel")
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
    hinted, plain = mpc.make_program(), mpc.make_program()
    guess = _set_up(mpc, hinted, x, ua, xr, ur)
    _set_up(mpc, plain, x, ua, xr, ur)
    a, b = hinted.solve(*guess, rollout=True), plain.solve(*guess)
    assert hinted.last_path == plain.last_path == "condensed"
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-12)
    assert a.cost == pytest.approx(b.cost, rel=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_a_guess_off_x0_and_off_the_dynamics_equals_the_full_solve(
    robot, paper_plan, seed
):
    # Defects d_i and an offset x_0 − x̄_0 make the free response nonzero:
    # its recursion must put them into the QP as the full program does.
    mpc = _mpc(robot, "osqp")
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
    fast, full = mpc.make_program(), mpc.make_program()
    full.condensed = False
    states, inputs = _set_up(mpc, fast, x, ua, xr, ur)
    _set_up(mpc, full, x, ua, xr, ur)
    rng = np.random.default_rng(seed)
    states = states + rng.normal(scale=0.02, size=states.shape)
    a, b = fast.solve(states, inputs), full.solve(states, inputs)
    assert (fast.last_path, full.last_path) == ("condensed", "full")
    np.testing.assert_allclose(a.inputs, b.inputs, atol=TOLERANCE["osqp"])
    np.testing.assert_allclose(a.states, b.states, atol=TOLERANCE["osqp"])
    np.testing.assert_array_equal(a.states[0], x)


def test_a_held_program_sees_every_later_setter(robot, paper_plan):
    # Once read, the program may be held: the setters then update it at once.
    mpc = _mpc(robot, "clarabel")
    program = mpc.make_program()
    held = program.prog
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 1, adversarial=True)
    _set_up(mpc, program, x, ua, xr, ur)
    reference = mpc.make_program()
    _set_up(mpc, reference, x, ua, xr, ur)
    box, expected_box = (
        held.bounding_box_constraints()[0].evaluator(),
        reference.bounds.evaluator(),
    )
    np.testing.assert_array_equal(box.lower_bound(), expected_box.lower_bound())
    np.testing.assert_array_equal(box.upper_bound(), expected_box.upper_bound())
    cost, expected_cost = (
        held.linear_costs()[0].evaluator(),
        reference.reference_cost.evaluator(),
    )
    np.testing.assert_array_equal(cost.a(), expected_cost.a())
    assert cost.b() == expected_cost.b()
