"""Every solver the CLI and the configs offer solves the paper's problem: no
mode that fails quietly."""

import numpy as np
import pytest

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    GOVERNOR_SOLVERS,
    replace,
)
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.metrics import status_counts
from drake_deepmpc.optimization.backends import SHORTHANDS, Qp, Sqp
from drake_deepmpc.planning import ReferencePlanner, reference_preview
from drake_deepmpc.systems.tracking_mpc import (
    MpcDiagnostics,
    shifted_guess,
)
from tests.fixtures import (
    assert_kkt,
    input_box,
    linearized_rollout,
    nonlinear_rollout,
    paper_controller,
    paper_governor,
    paper_mpc,
    push_onto_bounds,
    tracking_cost,
    tracking_mpc,
)

MPC_SOLVERS = [*SHORTHANDS, Sqp(qp="clarabel"), Sqp(qp="osqp"), Qp("daqp", 3)]


def _rollout_and_tolerance(robot, mpc, x, ua, ur):
    """The rollout whose cost ``mpc``'s backend minimizes and the relative
    tolerance on ∇J it does so to: one QP about the warm start (its
    linearized rollout, to the QP solver's accuracy), or the NLP (the model's
    own rollout) for the backends that iterate to convergence; three
    Gauss-Newton QPs come only near the NLP's point."""
    backend = mpc.backend
    if isinstance(backend, Qp) and backend.iterations == 1:
        guess = shifted_guess(robot, x, ua, ur, None, mpc.u_bar)
        return (lambda u: linearized_rollout(robot, x, guess, u)), 1e-6
    rollout = lambda u: nonlinear_rollout(robot, x, u)  # noqa: E731
    return rollout, 1e-3 if isinstance(backend, Qp) else 1e-4


@pytest.mark.parametrize("solver", MPC_SOLVERS)
@pytest.mark.parametrize("seed", range(2))
def test_each_mpc_solver_meets_its_problems_kkt_conditions_with_bounds_active(
    robot, paper_plan, solver, seed
):
    config = replace(paper_controller(), mpc=paper_mpc(solver=solver))
    mpc = tracking_mpc(robot, config)
    rng = np.random.default_rng(seed)
    xr, ur = reference_preview(paper_plan, 10 + 20 * seed, mpc.horizon)
    x = xr[0] + rng.normal(scale=[0.05, 0.05, 0.1, 0.1, 0.3])
    ua = 0.3 * rng.choice([-1.0, 1.0], size=2)
    ur = push_onto_bounds(ur, rng)
    rollout, atol = _rollout_and_tolerance(robot, mpc, x, ua, ur)
    program = mpc.make_program()
    step = mpc.solve(x, ua, xr, ur, None, program)
    assert step.solved

    def cost(inputs):
        return tracking_cost(config.mpc, program, rollout(inputs), inputs)

    # An interior-point solver stops up to ~1e-6 off an active bound.
    lower, upper = input_box(mpc, ua)
    assert_kkt(cost, step.inputs, lower, upper, step=1e-5, atol=atol, bound_tol=1e-5)


@pytest.mark.parametrize("solver", MPC_SOLVERS)
def test_each_mpc_solver_solves_the_first_ten_paper_samples(robot, paper_plan, solver):
    config = replace(paper_controller(), mpc=paper_mpc(solver=solver))
    log = simulate(
        build_closed_loop(robot, build_deep_mpc_controller(robot, config)), 10
    )
    assert status_counts(log) == {"SolutionFound": 10}
    assert np.all(MpcDiagnostics(log["mpc_diagnostics"].T).solved == 1)
    # The same closed loop whichever solver: the reference is tracked alike.
    error = log.states[:-1] - log["state_reference"][:, :5]
    assert np.sqrt(np.mean(np.sum(error**2, axis=1))) < 0.3


@pytest.mark.parametrize("solver", GOVERNOR_SOLVERS)
def test_each_governor_solver_finds_the_paper_plan(robot, paper_plan, solver):
    config = replace(paper_controller(), governor=paper_governor(solver=solver))
    plan = ReferencePlanner(robot, config).plan(
        robot.initial_state, robot.state_setpoint
    )
    assert plan.solver == solver
    assert plan.cost == pytest.approx(paper_plan.cost, rel=1e-6)
    np.testing.assert_allclose(plan.states, paper_plan.states, atol=1e-3)
