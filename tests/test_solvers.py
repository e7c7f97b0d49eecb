"""Every solver the CLI and the configs offer solves the paper's problem: no
mode that fails quietly."""

import numpy as np
import pytest

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    GOVERNOR_SOLVERS,
    ControllerConfig,
    ReferenceGovernorConfig,
    TrackingMpcConfig,
    replace,
)
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.metrics import status_counts
from drake_deepmpc.optimization.backends import SHORTHANDS, Qp, Sqp
from drake_deepmpc.planning import ReferencePlanner
from drake_deepmpc.systems.tracking_mpc import MpcDiagnostics


@pytest.mark.parametrize(
    "solver", [*SHORTHANDS, Sqp(qp="clarabel"), Sqp(qp="osqp"), Qp("daqp", 3)]
)
def test_each_mpc_solver_solves_the_first_ten_paper_samples(robot, paper_plan, solver):
    config = replace(ControllerConfig(), mpc=TrackingMpcConfig(solver=solver))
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
    config = replace(
        ControllerConfig(), governor=ReferenceGovernorConfig(solver=solver)
    )
    plan = ReferencePlanner(robot, config).plan(
        robot.initial_state, robot.state_setpoint
    )
    assert plan.solver == solver
    assert plan.cost == pytest.approx(paper_plan.cost, rel=1e-6)
    np.testing.assert_allclose(plan.states, paper_plan.states, atol=1e-3)
