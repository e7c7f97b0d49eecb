"""The constraint monitor: x_t ∈ X and u_t ∈ U, watched whatever the solver
reports."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import run_controller
from drake_deepmpc.systems.constraint_monitor import (
    ConstraintDiagnostics,
    ConstraintMonitor,
)
from drake_deepmpc.systems.tracking_mpc import MpcDiagnostics
from tests.fixtures import DoubleIntegrator, double_integrator_config


class WrongSignDoubleIntegrator(DoubleIntegrator):
    """A plant whose input acts with the opposite sign to its model's."""

    def true_dynamics(self, x, u):
        return self.f(x) + self.g(x) @ (-np.asarray(u) + self.h(x))


@pytest.fixture(scope="module")
def model():
    return DoubleIntegrator()


def _diagnostics(monitor, context):
    return ConstraintDiagnostics(
        monitor.GetOutputPort("constraint_diagnostics").Eval(context)
    )


def test_ports_and_feedthrough(model):
    monitor = ConstraintMonitor(model)
    assert monitor.GetInputPort("state").size() == 4
    assert monitor.GetInputPort("control").size() == 2
    assert monitor.GetOutputPort("constraint_diagnostics").size() == 4
    assert monitor.HasDirectFeedthrough(0, 0) and monitor.HasDirectFeedthrough(1, 0)


def test_excursions_and_counts_of_the_samples_so_far(model):
    monitor = ConstraintMonitor(model)
    context = monitor.CreateDefaultContext()
    state, control = monitor.GetInputPort("state"), monitor.GetInputPort("control")
    state.FixValue(context, [2.5, 0.0, -3.0, 0.0])  # 1 below X in v_x
    control.FixValue(context, [0.5, -1.25])  # u_max = 1
    diagnostics = _diagnostics(monitor, context)
    assert diagnostics.state_violation == pytest.approx(1.0)
    assert diagnostics.input_violation == pytest.approx(0.25)
    # The current sample counts before its update ...
    assert (diagnostics.state_violations, diagnostics.input_violations) == (1, 1)
    simulator = Simulator(monitor, context)
    simulator.AdvanceTo(1.5 * model.time_step)  # updates at 0 and Ts
    diagnostics = _diagnostics(monitor, context)
    # ... and once per sample: two updates, then the current one.
    assert (diagnostics.state_violations, diagnostics.input_violations) == (3, 3)
    state.FixValue(context, model.state_setpoint)
    control.FixValue(context, [1.0, -1.0])  # on the boundary of U: inside
    diagnostics = _diagnostics(monitor, context)
    assert diagnostics.state_violation == diagnostics.input_violation == 0.0
    assert (diagnostics.state_violations, diagnostics.input_violations) == (2, 2)
    state.FixValue(context, [np.nan, 0, 0, 0])  # not finite: outside X
    assert _diagnostics(monitor, context).state_violations == 3


def test_a_wrong_input_sign_is_reported_while_every_solve_succeeds():
    model = WrongSignDoubleIntegrator()
    controller = build_tube_mpc_controller(model, double_integrator_config())
    log = simulate(build_closed_loop(model, controller), 40)
    assert np.all(MpcDiagnostics(log["mpc_diagnostics"].T).solved == 1)
    diagnostics = ConstraintDiagnostics(log["constraint_diagnostics"].T)
    outside = [model.state_violation(x) > 0 for x in log.states[:-1]]
    assert sum(outside) > 5  # measured: x leaves X at sample 15, 25 of 40
    np.testing.assert_array_equal(diagnostics.state_violations, np.cumsum(outside))
    np.testing.assert_allclose(
        diagnostics.state_violation,
        [model.state_violation(x) for x in log.states[:-1]],
    )
    assert np.all(diagnostics.input_violations == 0)  # the MPC keeps u ∈ U


def test_the_paper_run_has_no_violation():
    config = load_config()
    model = config.model.make_model()
    result = run_controller("deep", model, config.controller, config.steps)
    diagnostics = ConstraintDiagnostics(result.log["constraint_diagnostics"].T)
    assert len(diagnostics.state_violations) == config.steps
    assert diagnostics.state_violations[-1] == 0
    assert diagnostics.input_violations[-1] == 0
    assert np.max(diagnostics.state_violation) == 0.0
