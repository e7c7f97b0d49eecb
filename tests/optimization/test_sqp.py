"""The exact-Hessian SQP (``mpc.solver: !Sqp``): the NLP's solution in a
few QPs, and the models' second derivatives it needs."""

import numpy as np
import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.models import ControlAffineModel
from drake_deepmpc.optimization import LinearizedTrajectoryProgram
from drake_deepmpc.optimization.backends import Qp, Sqp, make_solver, qp_options
from drake_deepmpc.optimization.condensing import CondensedQp
from drake_deepmpc.optimization.sqp import (
    block_entries,
    dense_positive_definite,
    stagewise_positive_definite,
)
from drake_deepmpc.planning import reference_preview
from drake_deepmpc.systems.tracking_mpc import (
    first_input_bounds,
    shifted_guess,
    status_name,
)
from tests.fixtures import (
    assert_kkt,
    input_box,
    nonlinear_rollout,
    paper_controller,
    paper_mpc,
    push_onto_bounds,
    tracking_mpc,
)


def _mpc(robot, **mpc):
    return tracking_mpc(robot, replace(paper_controller(), mpc=paper_mpc(**mpc)))


@pytest.fixture(scope="module")
def snopt(robot):
    return _mpc(robot, solver="snopt")


@pytest.fixture(scope="module")
def plain_sqp(robot):
    # The cost-Hessian SQP iterated to convergence.
    return _mpc(robot, solver=Qp("clarabel", iterations=60, tolerance=1e-12))


@pytest.fixture(scope="module")
def exact_sqp(robot):
    return _mpc(robot, solver=Sqp(tolerance=1e-10))


@pytest.fixture(scope="module")
def exact_sqp_whole(robot):
    return _mpc(robot, solver=Sqp(qp="clarabel", tolerance=1e-10))


def _clarabel():
    """Drake's Clarabel and the options the programs solve whole QPs with."""
    return make_solver("clarabel", qp_options("clarabel", {}))


def _sample(paper_plan, t, seed, pushed=False):
    """x_t, u^a_t and the references; ``pushed``: with input bounds that
    bind (:func:`tests.fixtures.push_onto_bounds`)."""
    rng = np.random.default_rng(seed)
    xr, ur = reference_preview(paper_plan, t, 10)
    x = xr[0] + rng.normal(scale=[0.05, 0.05, 0.1, 0.1, 0.3])
    ua = 0.3 * rng.choice([-1.0, 1.0], size=2)
    return x, ua, xr, push_onto_bounds(ur, rng) if pushed else ur


@pytest.mark.parametrize("t, seed", [(0, 0), (5, 1), (20, 2), (40, 3), (60, 4)])
def test_the_exact_sqp_meets_the_nlps_kkt_conditions_with_bounds_active(
    robot, paper_plan, exact_sqp, t, seed
):
    """∇J of the NLP's cost along the model's own rollout is zero in the free
    inputs and points out of the box at the active bounds."""
    x, ua, xr, ur = _sample(paper_plan, t, seed, pushed=True)
    program = exact_sqp.make_program()
    step = exact_sqp.solve(x, ua, xr, ur, None, program)
    assert step.solved and program.last_path == "condensed"
    assert status_name(step.status) == "SolutionFound"

    def cost(inputs):
        return program.cost(nonlinear_rollout(robot, x, inputs), inputs)

    assert_kkt(cost, step.inputs, *input_box(exact_sqp, ua), step=1e-5, atol=1e-6)


@pytest.mark.parametrize("t, seed", [(0, 0), (5, 1), (20, 2), (40, 3), (60, 4)])
def test_exact_sqp_solves_the_nlp_in_few_qps(
    robot, paper_plan, snopt, plain_sqp, exact_sqp, t, seed
):
    x, ua, xr, ur = _sample(paper_plan, t, seed)
    exact = exact_sqp.solve(x, ua, xr, ur)
    plain = plain_sqp.solve(x, ua, xr, ur)
    nlp = snopt.solve(x, ua, xr, ur)
    assert exact.solved and plain.solved and nlp.solved
    # The same KKT point: the converged plain SQP to the QP solver's accuracy
    # (Q_f = 1e5 leaves some input directions flat: the costs agree to 1e-10
    # relative), SNOPT to its optimality tolerance.
    np.testing.assert_allclose(exact.inputs, plain.inputs, atol=2e-5)
    assert exact.cost == pytest.approx(plain.cost, rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(exact.inputs, nlp.inputs, atol=1e-3)
    assert exact.cost <= nlp.cost * (1 + 1e-9) + 1e-9
    np.testing.assert_allclose(
        exact.states[1:],
        robot.nominal_dynamics_batch(exact.states[:-1], exact.inputs),
        atol=1e-8,
    )
    assert np.max(np.abs(exact.inputs[0] + ua)) <= robot.u_max + 1e-6
    lower, upper = exact_sqp.u_bar
    assert np.all(exact.inputs[1:] >= lower - 1e-6)
    assert np.all(exact.inputs[1:] <= upper + 1e-6)
    # Quadratic convergence: a handful of QPs, against the plain SQP's many.
    assert exact.iterations <= 5
    assert plain.iterations >= 2 * exact.iterations


def test_closed_loop_samples_take_two_or_three_qps(robot, paper_plan):
    mpc = _mpc(robot, solver="sqp")
    reference = _mpc(robot, solver=Sqp(tolerance=0.0))
    program, x, previous = mpc.make_program(), robot.initial_state, None
    for t in range(15):
        xr, ur = reference_preview(paper_plan, t, 10)
        step = mpc.solve(x, np.zeros(2), xr, ur, previous, program)
        converged = reference.solve(x, np.zeros(2), xr, ur, previous)
        assert step.solved and 1 <= step.iterations <= 3
        # The default tolerance bounds the estimated distance to the fixed
        # point (1e-6).
        np.testing.assert_allclose(step.inputs, converged.inputs, atol=1e-5)
        previous = (step.states, step.inputs)
        x = robot.true_dynamics(x, step.control)


def test_adjoint_multipliers_are_drakes_duals_at_a_solution(robot, paper_plan):
    # Checks the sign convention the Hessian of the Lagrangian relies on:
    # Drake's dual λ of the linearized dynamics satisfies ∇J = ∇cᵀλ.
    mpc = _mpc(robot, solver=Sqp(qp="clarabel", tolerance=1e-10))
    program = mpc.make_program()
    x, ua, xr, ur = _sample(paper_plan, 20, 5)
    program.set_state_bounds(0, x, x)
    program.set_input_bounds(0, *first_input_bounds(robot, ua))
    program.set_reference(xr, ur)
    solution = program.solve(*shifted_guess(robot, x, ua, ur, None, mpc.u_bar))
    program.linearize(solution.states, solution.inputs)
    program.set_curvature(
        solution.states,
        solution.inputs,
        program.adjoint_multipliers(solution.states),
    )
    solver, options = _clarabel()
    result = solver.Solve(
        program.prog,
        np.concatenate([solution.states.ravel(), solution.inputs.ravel()]),
        options,
    )
    duals = result.GetDualSolution(program.dynamics).reshape(10, 5)
    adjoint = program.adjoint_multipliers(solution.states)
    assert np.max(np.abs(adjoint)) > 1.0
    np.testing.assert_allclose(duals, adjoint, rtol=1e-5, atol=1e-5)
    assert not program.clipped


def test_skid_steer_hessians_equal_finite_differences(robot, rng):
    X = rng.uniform(robot.state_lower, robot.state_upper, size=(8, 5))
    U = rng.uniform(-robot.u_max, robot.u_max, size=(8, 2))
    W = rng.normal(scale=100.0, size=(8, 5))
    analytic = robot.nominal_hessians_batch(X, U, W)
    # Only x and y are nonlinear, Ts·(v + v_r)·(cos θ, sin θ): in θ and v.
    Ts, c, s, speed = 0.05, np.cos(X[:, 2]), np.sin(X[:, 2]), X[:, 3] + 0.8
    closed_form = np.zeros((8, 7, 7))
    closed_form[:, 2, 2] = -Ts * speed * (W[:, 0] * c + W[:, 1] * s)
    closed_form[:, 2, 3] = closed_form[:, 3, 2] = Ts * (W[:, 1] * c - W[:, 0] * s)
    np.testing.assert_allclose(analytic, closed_form, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(analytic, analytic.transpose(0, 2, 1))
    # Σ_k w_k ∇²f̄_k from second differences of f̄ itself, independently.
    h, d = 1e-4, 7
    z = np.concatenate([X[0], U[0]])
    f = lambda z: W[0] @ robot.nominal_dynamics(z[:5], z[5:])  # noqa: E731
    E = h * np.eye(d)
    second = np.array(
        [
            [
                (f(z + E[a] + E[b]) - f(z + E[a] - E[b]) - f(z - E[a] + E[b]))
                + f(z - E[a] - E[b])
                for b in range(d)
            ]
            for a in range(d)
        ]
    ) / (4 * h * h)
    np.testing.assert_allclose(analytic[0], second, atol=1e-4)


class TorquePendulum(ControlAffineModel):
    """docs/own_model.md's user model: autodiff Jacobians, default Hessians."""

    def __init__(self, mass=0.5, length=0.5, damping=0.1, time_step=0.05):
        self.mass, self.length, self.damping = mass, length, damping
        super().__init__(
            time_step=time_step,
            state_lower=[-1.0, -4.0],
            state_upper=[1.2, 4.0],
            u_max=3.0,
            initial_state=[-0.3, 0.0],
            state_setpoint=[0.5, 0.0],
        )

    def f(self, x):
        q, qd = x
        acc = -9.81 / self.length * np.sin(q) - self.damping * qd
        return np.array([q + self.time_step * qd, qd + self.time_step * acc])

    def g(self, x):
        return np.array([[0.0], [self.time_step / (self.mass * self.length**2)]])

    def h(self, x):
        q, qd = x
        return np.array([-0.4 * np.sin(q) - 0.25 * qd])


def test_default_hessians_of_a_user_model():
    model = TorquePendulum()
    X = np.array([[0.3, 1.0], [-0.7, -2.0], [1.1, 0.0]])
    U = np.array([[1.0], [-2.0], [0.0]])
    W = np.array([[2.0, -3.0], [0.5, 4.0], [-1.0, 1.0]])
    H = model.nominal_hessians_batch(X, U, W)
    assert H.shape == (3, 3, 3)
    # Only qd+ = ... − Ts·9.81/l·sin q is nonlinear: ∂²/∂q² = Ts·9.81/l·sin q.
    expected = np.zeros((3, 3, 3))
    expected[:, 0, 0] = W[:, 1] * 0.05 * 9.81 / 0.5 * np.sin(X[:, 0])
    np.testing.assert_allclose(H, expected, atol=1e-8)


def test_exact_sqp_runs_a_user_model(paper_plan):
    model = TorquePendulum()
    config = paper_controller(
        learning_authority=0.8,
        mpc=paper_mpc(
            state_weights=[10.0, 0.1],
            input_weights=[0.1],
            terminal_weights=[1e3, 1e3],
            solver=Sqp(tolerance=1e-10),
        ),
    )
    config.validate(model)
    plain = replace(
        config,
        mpc=replace(config.mpc, solver=Qp("clarabel", iterations=60, tolerance=1e-12)),
    )
    xr = np.linspace(model.initial_state, model.state_setpoint, 11)
    ur = np.tile(model.input_setpoint, (10, 1))
    x = model.initial_state + np.array([0.05, -0.2])
    exact = tracking_mpc(model, config).solve(x, np.zeros(1), xr, ur)
    converged = tracking_mpc(model, plain).solve(x, np.zeros(1), xr, ur)
    assert exact.solved and converged.solved
    np.testing.assert_allclose(exact.inputs, converged.inputs, atol=1e-5)
    assert exact.iterations < converged.iterations


def test_stagewise_convexity_check_agrees_with_the_dense_one(robot):
    N, n, m = 24, 5, 2
    program = LinearizedTrajectoryProgram(
        robot, N, np.eye(n), np.eye(m), np.eye(n), Sqp(qp="clarabel")
    )
    # The program's tracking Hessian: its one quadratic cost on all of z.
    size = program.prog.num_vars()
    (tracking,) = [
        cost.evaluator().Q()
        for cost in program.prog.quadratic_costs()
        if cost.variables().size == size
    ]
    entries = block_entries(N, n, m)
    state_weights = np.tile(np.eye(n), (N + 1, 1, 1))  # Q_0..Q_{N-1}, Q_f
    rng = np.random.default_rng(0)
    d = 2 * n + m
    G = rng.normal(size=(N, d, d))
    indefinite = 0.5 * (G + G.transpose(0, 2, 1))
    # Shift the curvature blocks across the whole Hessian's definiteness
    # threshold: both checks must flip at the same shift, to rounding.
    H = tracking + np.bincount(
        entries, weights=indefinite.ravel(), minlength=size * size
    ).reshape(size, size)

    def dense(blocks):
        return dense_positive_definite(blocks, tracking, entries)

    # Adding s·I to every block adds s (x_i once per block it is in) along
    # the diagonal; find the threshold by bisection on the dense check.
    low, high = 0.0, 100.0
    for _ in range(60):
        shift = 0.5 * (low + high)
        blocks = indefinite + shift * np.eye(d)
        if dense(blocks):
            high = shift
        else:
            low = shift
    assert np.linalg.eigvalsh(H)[0] < 0  # the unshifted Hessian is indefinite
    for shift, expected in [(low * (1 - 1e-6), False), (high * (1 + 1e-6), True)]:
        blocks = indefinite + shift * np.eye(d)
        assert dense(blocks) is expected
        assert stagewise_positive_definite(blocks, state_weights, np.eye(m)) is expected


@pytest.mark.parametrize("t, seed", [(0, 0), (20, 2), (60, 4)])
def test_condensed_exact_sqp_is_the_full_one(
    robot, paper_plan, exact_sqp, exact_sqp_whole, t, seed
):
    # The condensed QPs (the curvature in the inputs' Hessian, λ from the
    # adjoint recursion) take the same SQP steps as Clarabel on the full QPs,
    # with input bounds active.
    x, ua, xr, ur = _sample(paper_plan, t, seed, pushed=True)
    fast, full = exact_sqp.make_program(), exact_sqp_whole.make_program()
    a = exact_sqp.solve(x, ua, xr, ur, None, fast)
    b = exact_sqp_whole.solve(x, ua, xr, ur, None, full)
    assert (fast.last_path, full.last_path) == ("condensed", "full")
    assert a.solved and b.solved and a.iterations == b.iterations
    np.testing.assert_allclose(a.inputs, b.inputs, atol=2e-5)
    # Clarabel, an interior point, stops just off the active bounds, above
    # the condensed QP's exact minimizer.
    assert a.cost == pytest.approx(b.cost, rel=1e-8)
    assert a.cost <= b.cost * (1 + 1e-12)


def test_condensed_multipliers_are_drakes_duals(
    robot, paper_plan, exact_sqp, exact_sqp_whole
):
    x, ua, xr, ur = _sample(paper_plan, 20, 5)
    fast, full = exact_sqp.make_program(), exact_sqp_whole.make_program()
    for program in (fast, full):
        program.set_state_bounds(0, x, x)
        program.set_input_bounds(0, *first_input_bounds(robot, ua))
        program.set_reference(xr, ur)
    guess = shifted_guess(robot, x, ua, ur, None, exact_sqp.u_bar)
    fast.iterations = full.iterations = 1  # one QP from the guess's λ
    condensed = fast.solve(*guess)
    assert fast.last_path == "condensed"
    # That QP again, condensed as the program condenses it, for its λ.
    mpc = paper_mpc().resolved(robot)
    Q, R = np.diag(mpc.state_weights), np.diag(mpc.input_weights)
    W = [Q] * 9 + [np.diag(mpc.terminal_weights)]  # W_1..W_N
    qp = CondensedQp(10, 5, 2, W, R, exact_sqp.backend.qp_options)
    again = qp.solve(fast, *guess)
    np.testing.assert_array_equal(again.inputs, condensed.inputs)
    lam = qp.multipliers(fast, again)
    # The whole QP at the guess (its linearization and curvature set by the
    # solve), solved again by Drake for its duals.
    full.solve(*guess)
    solver, options = _clarabel()
    result = solver.Solve(
        full.prog, np.concatenate([g.ravel() for g in guess]), options
    )
    duals = result.GetDualSolution(full.dynamics).reshape(10, 5)
    assert np.max(np.abs(duals)) > 1.0
    np.testing.assert_allclose(lam, duals, rtol=1e-4, atol=1e-4)


def test_an_sqp_stopped_by_its_limit_is_not_converged_but_applied(robot, paper_plan):
    capped = _mpc(robot, solver=Sqp(iterations=1, tolerance=1e-10))
    x, ua, xr, ur = _sample(paper_plan, 20, 2)
    step = capped.solve(x, ua, xr, ur)
    assert status_name(step.status) == "NotConverged"
    # The last iterate is a QP solution inside U and Ū, so it is applied.
    assert step.solved and step.iterations == 1
    lower, upper = first_input_bounds(robot, ua)
    assert np.all(step.control >= lower) and np.all(step.control <= upper)
    converged = _mpc(robot, solver=Sqp(tolerance=1e-10)).solve(x, ua, xr, ur)
    assert status_name(converged.status) == "SolutionFound"
    # A real-time !Qp takes its k QPs by design: no convergence to miss.
    rti = _mpc(robot, solver=Qp("daqp", iterations=1)).solve(x, ua, xr, ur)
    assert status_name(rti.status) == "SolutionFound"
