import numpy as np
import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.optimization.backends import Qp, Snopt
from drake_deepmpc.planning import reference_preview
from drake_deepmpc.systems.tracking_mpc import (
    STATE_NOT_FINITE,
    MpcDiagnostics,
    status_name,
)
from tests.fixtures import paper_controller, paper_mpc, tracking_mpc


@pytest.fixture(scope="module")
def mpc(robot, controller_config):
    return tracking_mpc(robot, controller_config)


def test_ports_and_feedthrough(mpc):
    names = [mpc.get_input_port(i).get_name() for i in range(4)]
    assert names == ["state", "learning_control", "state_reference", "input_reference"]
    control = mpc.GetOutputPort("mpc_control").get_index()
    for i in range(4):
        assert mpc.HasDirectFeedthrough(i, control)
    assert mpc.GetOutputPort("mpc_diagnostics").size() == len(
        MpcDiagnostics.get_fields()
    )
    assert mpc.GetOutputPort("predicted_states").size() == 11 * 5


def test_tracks_the_reference_exactly_when_started_on_it(robot, mpc, paper_plan):
    xr, ur = reference_preview(paper_plan, 0, 10)
    step = mpc.solve(robot.initial_state, np.zeros(2), xr, ur)
    assert step.solved
    np.testing.assert_allclose(step.control, ur[0], atol=1e-5)


def _solve_with_adversarial_learning_control(robot, mpc, plan, seed):
    """(step, x_t): ``mpc``'s step from a seeded x_t near the plan, u^a at
    ±u^a_max pushing u^m towards the edge of U, checked to keep eq. (10)
    (|u^m_0 + u^a| ≤ u_max) and eq. (12) (u^m_i ∈ Ū for i ≥ 1)."""
    rng = np.random.default_rng(seed)
    xr, ur = reference_preview(plan, int(rng.integers(0, 60)), 10)
    x = xr[0] + rng.normal(scale=[0.05, 0.05, 0.1, 0.1, 0.3])
    ua = 0.6 * rng.choice([-1.0, 1.0], size=2)
    step = mpc.solve(x, ua, xr, ur)
    assert step.solved
    assert np.max(np.abs(step.inputs[0] + ua)) <= robot.u_max + 1e-6
    lower, upper = mpc.u_bar
    assert np.all(step.inputs[1:] >= lower - 1e-6)
    assert np.all(step.inputs[1:] <= upper + 1e-6)
    return step, x


@pytest.mark.parametrize("seed", range(6))
def test_eq10_and_eq12_hold_for_adversarial_learning_control(
    robot, mpc, paper_plan, seed
):
    step, x = _solve_with_adversarial_learning_control(robot, mpc, paper_plan, seed)
    np.testing.assert_allclose(step.states[0], x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        step.states[1:],
        robot.nominal_dynamics_batch(step.states[:-1], step.inputs),
        atol=1e-6,
    )


def test_first_input_uses_only_the_authority_learning_leaves(robot, paper_plan):
    # Only the input reference is weighted and it asks for more than u_max:
    # the first input saturates at u_max − u^a (eq. 10), the later ones at Ū.
    weights = paper_mpc(
        state_weights=[0.0] * 5, terminal_weights=[0.0] * 5, input_weights=[1.0, 1.0]
    )
    mpc = tracking_mpc(robot, replace(paper_controller(), mpc=weights))
    xr, ur = reference_preview(paper_plan, 0, 10)
    ur = np.full_like(ur, 50.0)
    ua = np.array([0.6, -0.6])
    step = mpc.solve(xr[0], ua, xr, ur)
    assert step.solved
    np.testing.assert_allclose(step.inputs[0], robot.u_max - ua, atol=1e-6)
    np.testing.assert_allclose(
        step.inputs[1:], np.tile(mpc.u_bar[1], (9, 1)), atol=1e-6
    )


def test_failed_solve_falls_back_to_the_previous_plan_within_bounds(robot, paper_plan):
    config = replace(
        paper_controller(),
        mpc=paper_mpc(solver=Snopt({"Major iterations limit": 1})),
    )
    mpc = tracking_mpc(robot, config)
    xr, ur = reference_preview(paper_plan, 5, 10)
    previous_inputs = np.full((10, 2), 9.9)
    previous = (np.zeros((11, 5)), previous_inputs)
    x = xr[0] + np.array([0.3, -0.2, 0.4, 0.5, -1.0])
    ua = np.array([0.6, 0.6])
    step = mpc.solve(x, ua, xr, ur, previous)
    assert not step.solved
    assert status_name(step.status) == "IterationLimit"
    np.testing.assert_allclose(step.control, robot.u_max - ua)  # 9.9 clipped
    assert np.all(np.isfinite(step.control))


def test_a_state_that_is_not_finite_falls_back_without_a_solve(robot, paper_plan):
    mpc = tracking_mpc(robot, paper_controller())
    xr, ur = reference_preview(paper_plan, 0, 10)
    step = mpc.solve(np.full(5, np.nan), np.zeros(2), xr, ur)
    assert not step.solved and step.status == STATE_NOT_FINITE
    assert status_name(step.status) == "StateNotFinite"
    np.testing.assert_array_equal(step.control, np.clip(ur[0], -9.4, 9.4))


def test_diagnostics_port_counts_failures_in_the_context(robot, paper_plan):
    mpc = tracking_mpc(robot, replace(paper_controller(), mpc=paper_mpc()))
    context = mpc.CreateDefaultContext()
    xr, ur = reference_preview(paper_plan, 0, 10)
    state = mpc.GetInputPort("state").FixValue(context, robot.initial_state)
    mpc.GetInputPort("state_reference").FixValue(context, xr.ravel())
    mpc.GetInputPort("input_reference").FixValue(context, ur.ravel())
    port = mpc.GetOutputPort("mpc_diagnostics")
    ok = MpcDiagnostics(port.Eval(context))
    assert (ok.solved, ok.status, ok.failures) == (1, 0, 0)
    assert ok.cost == pytest.approx(0.0, abs=1e-6) and ok.solve_time_ms > 0
    state.GetMutableData().set_value(np.full(5, np.nan))
    failed = MpcDiagnostics(port.Eval(context))
    assert (failed.solved, failed.status, failed.failures) == (0, STATE_NOT_FINITE, 1)
    assert np.isnan(failed.cost)
    context.SetDiscreteState(mpc.EvalUniquePeriodicDiscreteUpdate(context))
    assert mpc.failure_count(context) == 1


def test_each_context_solves_its_own_program(robot, mpc):
    a, b = mpc.CreateDefaultContext(), mpc.CreateDefaultContext()
    assert mpc.get_program(a) is mpc.get_program(a)
    assert mpc.get_program(a) is not mpc.get_program(b)
    assert mpc.get_program(a.Clone()) is not mpc.get_program(a)


def test_unconnected_learning_control_reads_as_zero(robot, mpc, paper_plan):
    context = mpc.CreateDefaultContext()
    xr, ur = reference_preview(paper_plan, 0, 10)
    mpc.GetInputPort("state").FixValue(context, robot.initial_state)
    mpc.GetInputPort("state_reference").FixValue(context, xr.ravel())
    mpc.GetInputPort("input_reference").FixValue(context, ur.ravel())
    u = mpc.GetOutputPort("mpc_control").Eval(context)
    expected = mpc.solve(robot.initial_state, np.zeros(2), xr, ur).control
    np.testing.assert_array_equal(u, expected)


@pytest.fixture(scope="module", params=["clarabel", "osqp"])
def real_time_mpc(robot, request):
    config = replace(paper_controller(), mpc=paper_mpc(solver=request.param))
    return tracking_mpc(robot, config)


@pytest.mark.parametrize("seed", range(3))
def test_real_time_mode_keeps_eq10_and_eq12(robot, real_time_mpc, paper_plan, seed):
    step, x = _solve_with_adversarial_learning_control(
        robot, real_time_mpc, paper_plan, seed
    )
    np.testing.assert_allclose(step.states[0], x, atol=1e-7)


def test_sqp_to_convergence_solves_the_exact_nlp(robot, mpc, paper_plan):
    config = replace(
        paper_controller(),
        mpc=paper_mpc(solver=Qp("clarabel", iterations=30, tolerance=1e-10)),
    )
    sqp = tracking_mpc(robot, config)
    xr, ur = reference_preview(paper_plan, 20, 10)
    x = xr[0] + np.array([0.05, -0.04, 0.1, 0.05, 0.2])
    exact = mpc.solve(x, np.array([0.3, -0.3]), xr, ur)
    converged = sqp.solve(x, np.array([0.3, -0.3]), xr, ur)
    assert exact.solved and converged.solved
    np.testing.assert_allclose(converged.inputs, exact.inputs, atol=1e-4)
    # The SQP fixed point satisfies the nonlinear dynamics, not just their
    # linearization.
    np.testing.assert_allclose(
        converged.states[1:],
        robot.nominal_dynamics_batch(converged.states[:-1], converged.inputs),
        atol=1e-8,
    )


def test_eq10_holds_even_when_learning_control_exceeds_u_max(robot, paper_plan):
    # Eq. (16) bounds |u^a_i| by 1.118 u^a_max only, above u_max when
    # u^a_max > 0.89 u_max: u^a + u^m must stay in U all the same.
    mpc = tracking_mpc(robot, replace(paper_controller(), learning_authority=9.0))
    xr, ur = reference_preview(paper_plan, 10, 10)
    ua = np.array([10.05, -10.05])
    step = mpc.solve(xr[0], ua, xr, ur)
    assert np.max(np.abs(ua + step.control)) <= robot.u_max
