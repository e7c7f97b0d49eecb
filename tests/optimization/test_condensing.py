"""The condensed QP (DAQP) of the real-time iteration against the Drake
solve of the whole program."""

import numpy as np
import pytest
from pydrake.solvers import SolutionResult
from pydrake.systems.analysis import Simulator

from drake_deepmpc.closed_loop import build_closed_loop
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.optimization.backends import Qp
from drake_deepmpc.planning import reference_preview
from drake_deepmpc.systems.tracking_mpc import (
    first_input_bounds,
    shifted_guess,
)
from tests.fixtures import (
    assert_kkt,
    input_box,
    linearized_rollout,
    paper_controller,
    paper_mpc,
    push_onto_bounds,
    tracking_mpc,
)


def _mpc(robot, solver="daqp", iterations=1, options=None):
    backend = Qp(solver, iterations=iterations, options=options or {})
    config = replace(paper_controller(), mpc=paper_mpc(solver=backend))
    return tracking_mpc(robot, config)


def _sample(robot, mpc, paper_plan, seed, adversarial):
    """x_t, u^a_t and the references of a sample whose QP has active input
    bounds: three inputs of the reference pushed 40 beyond U, so that their
    bounds bind and move the free inputs (a solver that ignored the bounds
    and clipped its answer would be off)."""
    rng = np.random.default_rng(seed)
    xr, ur = reference_preview(paper_plan, int(rng.integers(0, 60)), mpc.horizon)
    x = xr[0] + rng.normal(scale=[0.05, 0.05, 0.1, 0.1, 0.3])
    ua = 0.6 * rng.choice([-1.0, 1.0], size=2) if adversarial else np.zeros(2)
    return x, ua, xr, push_onto_bounds(ur, rng)


def _assert_qp_kkt(mpc, program, x, ua, guess, solution):
    """The KKT conditions of the QP linearized about ``guess``, from its
    cost along the linearized rollout, with bounds active."""

    def cost(inputs):
        return program.cost(linearized_rollout(mpc.model, x, guess, inputs), inputs)

    assert_kkt(cost, solution.inputs, *input_box(mpc, ua), step=1e-4, atol=1e-8)


def _set_up(mpc, program, x, ua, xr, ur):
    program.set_state_bounds(0, x, x)
    program.set_input_bounds(0, *first_input_bounds(mpc.model, ua))
    program.set_reference(xr, ur)
    return shifted_guess(mpc.model, x, ua, ur, None, mpc.u_bar)


# Tolerances of the full solve: OSQP (eps 1e-8, polished) is near exact;
# Clarabel, an interior point, stops just off each active bound, here at
# gaps of 1e-12; Q_f = 1e5 amplifies either. (The KKT check holds the
# condensed solution itself.)
TOLERANCE = {"osqp": 1e-7, "clarabel": 1e-5}
FULL_OPTIONS = {"osqp": {}, "clarabel": {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12}}


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
@pytest.mark.parametrize("iterations", [1, 3])
@pytest.mark.parametrize("seed", range(4))
def test_condensed_equals_the_full_drake_solve(
    robot, paper_plan, solver, iterations, seed
):
    mpc = _mpc(robot, "daqp", iterations)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=seed % 2 == 1)
    full_mpc = _mpc(robot, solver, iterations, FULL_OPTIONS[solver])
    fast, full = mpc.make_program(), full_mpc.make_program()
    guess = _set_up(mpc, fast, x, ua, xr, ur)
    _set_up(mpc, full, x, ua, xr, ur)
    a, b = fast.solve(*guess), full.solve(*guess)
    assert (fast.last_path, full.last_path) == ("condensed", "full")
    assert a.success and b.success
    if iterations == 1:  # one QP about the guess
        _assert_qp_kkt(mpc, fast, x, ua, guess, a)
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
    mpc = _mpc(robot)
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
    mpc = _mpc(robot)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
    program = mpc.make_program()
    # Push the inputs onto their bounds: a large input reference, weighted.
    ur = np.full_like(ur, 50.0 * (-1) ** seed)
    solution = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "condensed" and solution.success
    lower, upper = first_input_bounds(robot, ua)
    assert np.all(solution.inputs[0] >= lower) and np.all(solution.inputs[0] <= upper)
    assert np.all(solution.inputs[1:] >= mpc.u_bar[0])
    assert np.all(solution.inputs[1:] <= mpc.u_bar[1])
    full = _mpc(robot, "osqp").make_program()
    reference = full.solve(*_set_up(mpc, full, x, ua, xr, ur))
    np.testing.assert_allclose(solution.inputs, reference.inputs, atol=1e-6)


def test_mpc_samples_through_the_condensed_qp_keep_eq10_and_eq12(robot, paper_plan):
    mpc = _mpc(robot)
    program = mpc.make_program()
    for seed in range(6):
        x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
        step = mpc.solve(x, ua, xr, ur, None, program)
        assert step.solved and program.last_path == "condensed"
        assert np.max(np.abs(step.inputs[0] + ua)) <= robot.u_max + 1e-12
        assert np.all(step.inputs[1:] >= mpc.u_bar[0] - 1e-12)
        assert np.all(step.inputs[1:] <= mpc.u_bar[1] + 1e-12)


def test_a_user_extended_program_is_refused_by_daqp_and_solved_whole_by_clarabel(
    robot, paper_plan
):
    x, ua, xr, ur = _sample(robot, _mpc(robot), paper_plan, 0, adversarial=False)
    results = {}
    for solver in ("daqp", "clarabel"):
        mpc = _mpc(robot, solver)
        program = mpc.make_program()
        results[solver] = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
        # A user's constraint: the heading at the end of the horizon.
        bound = results["daqp"].states[-1, 2] - 0.05
        program.prog.AddLinearConstraint(program.x[-1, 2] <= bound)
        if solver == "daqp":
            with pytest.raises(ValueError, match=r"!Sqp \{qp: clarabel\}"):
                program.solve(*_set_up(mpc, program, x, ua, xr, ur))
            continue
        extended = program.solve(*_set_up(mpc, program, x, ua, xr, ur))
        assert program.last_path == "full" and extended.success
        assert extended.states[-1, 2] <= bound + 1e-6
        assert extended.cost > results["daqp"].cost


def test_a_user_extended_program_under_daqp_fails_at_initialization(robot):
    config = replace(paper_controller(), mpc=paper_mpc(solver="daqp"))
    controller = build_tube_mpc_controller(robot, config)
    loop = build_closed_loop(robot, controller)
    simulator = Simulator(loop.diagram)
    mpc = controller.mpc()
    program = mpc.get_program(mpc.GetMyContextFromRoot(simulator.get_context()))
    program.prog.AddLinearConstraint(program.x[-1, 2] <= 0.0)
    with pytest.raises(ValueError, match="has costs, constraints or variables"):
        simulator.Initialize()


def test_state_bounds_beyond_x0_are_refused_by_daqp(robot, paper_plan):
    mpc = _mpc(robot)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 1, adversarial=False)
    program = mpc.make_program()
    program.set_state_bounds(3, np.full(5, -np.inf), np.full(5, np.inf))
    program.solve(*_set_up(mpc, program, x, ua, xr, ur))
    assert program.last_path == "condensed"
    program.set_state_bounds(3, np.full(5, -10.0), np.full(5, 10.0))
    with pytest.raises(ValueError, match="bounds a state other than a pinned x_0"):
        program.solve(*_set_up(mpc, program, x, ua, xr, ur))


def test_a_qp_daqp_cannot_solve_is_solved_whole(robot, paper_plan):
    mpc = _mpc(robot)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 2, adversarial=False)
    program = mpc.make_program()
    guess = _set_up(mpc, program, x, ua, xr, ur)
    # Crossed bounds on u_0: DAQP finds no solution, and Clarabel says why.
    program.set_input_bounds(0, np.ones(2), -np.ones(2))
    solution = program.solve(*guess)
    assert program.last_path == "full" and not solution.success


def test_the_program_read_after_condensed_solves_holds_every_setters_change(
    robot, paper_plan
):
    # The condensed QP never reads the Drake bindings, so the setters
    # defer their updates; whoever reads the program must see all of them.
    mpc = _mpc(robot)
    program = mpc.make_program()
    for seed in range(3):
        x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
        program.solve(*_set_up(mpc, program, x, ua, xr, ur))
        assert program.last_path == "condensed"
    reference = _mpc(robot, "clarabel").make_program()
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
    mpc = _mpc(robot)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
    hinted, plain = mpc.make_program(), mpc.make_program()
    guess = _set_up(mpc, hinted, x, ua, xr, ur)
    _set_up(mpc, plain, x, ua, xr, ur)
    a, b = hinted.solve(*guess, rollout=True), plain.solve(*guess)
    assert hinted.last_path == plain.last_path == "condensed"
    _assert_qp_kkt(mpc, hinted, x, ua, guess, a)
    np.testing.assert_allclose(a.inputs, b.inputs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.states, b.states, rtol=0, atol=1e-12)
    assert a.cost == pytest.approx(b.cost, rel=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_a_guess_off_x0_and_off_the_dynamics_equals_the_full_solve(
    robot, paper_plan, seed
):
    # Defects d_i and an offset x_0 − x̄_0 make the free response nonzero:
    # its recursion must put them into the QP as the full program does.
    mpc = _mpc(robot)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, seed, adversarial=True)
    fast, full = mpc.make_program(), _mpc(robot, "osqp").make_program()
    states, inputs = _set_up(mpc, fast, x, ua, xr, ur)
    _set_up(mpc, full, x, ua, xr, ur)
    rng = np.random.default_rng(seed)
    states = states + rng.normal(scale=0.02, size=states.shape)
    a, b = fast.solve(states, inputs), full.solve(states, inputs)
    assert (fast.last_path, full.last_path) == ("condensed", "full")
    _assert_qp_kkt(mpc, fast, x, ua, (states, inputs), a)
    np.testing.assert_allclose(a.inputs, b.inputs, atol=TOLERANCE["osqp"])
    np.testing.assert_allclose(a.states, b.states, atol=TOLERANCE["osqp"])
    np.testing.assert_array_equal(a.states[0], x)


def test_a_held_program_sees_every_later_setter(robot, paper_plan):
    # Once read, the program may be held: the setters then update it at once.
    mpc = _mpc(robot)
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


def test_daqp_settings_pass_through_and_unknown_ones_name_the_field(robot, paper_plan):
    mpc = _mpc(robot)
    x, ua, xr, ur = _sample(robot, mpc, paper_plan, 3, adversarial=True)
    # Inputs pushed onto opposite bounds: DAQP needs an iteration per bound.
    ur = np.where(np.arange(ur.size).reshape(ur.shape) % 3, 50.0, -50.0)
    free = mpc.make_program()
    free.solve(*_set_up(mpc, free, x, ua, xr, ur))
    assert free.last_path == "condensed"
    backend = Qp("daqp", options={"iter_limit": 1})
    config = replace(paper_controller(), mpc=paper_mpc(solver=backend))
    capped = tracking_mpc(robot, config)
    program = capped.make_program()
    program.solve(*_set_up(capped, program, x, ua, xr, ur))
    assert program.last_path == "full"  # DAQP stopped: Clarabel solved it
    unknown = paper_mpc(solver=Qp("daqp", options={"max_iter": 5}))
    with pytest.raises(ValueError, match=r"mpc\.solver\.options='max_iter'"):
        unknown.validate(robot)
