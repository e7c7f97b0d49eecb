import numpy as np
import pytest

from drake_deepmpc.closed_loop import DeadlineWarning, build_closed_loop, simulate
from drake_deepmpc.config import (
    replace,
)
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.experiments.plain_loop import run_plain_loop
from drake_deepmpc.systems.tracking_mpc import MpcDiagnostics
from tests.fixtures import paper_controller, paper_governor, paper_mpc

STEPS = 30


@pytest.fixture(scope="module")
def tube_loop(robot, controller_config):
    return build_closed_loop(robot, build_tube_mpc_controller(robot, controller_config))


@pytest.fixture(scope="module")
def tube_log(tube_loop):
    return simulate(tube_loop, STEPS)


def test_controller_is_one_block_with_state_in_and_control_out(robot, tube_loop):
    controller = tube_loop.controller
    state = controller.GetInputPort("state").get_index()
    control = controller.GetOutputPort("control").get_index()
    # u_t is computed from x_t in the same sample: real feedthrough ...
    assert controller.HasDirectFeedthrough(state, control)
    # ... and the governor's reference does not depend on x_t.
    reference = controller.GetOutputPort("state_reference").get_index()
    assert not controller.HasDirectFeedthrough(state, reference)
    assert not tube_loop.plant.HasAnyDirectFeedthrough()


def test_diagram_equals_a_plain_python_loop(robot, controller_config, tube_log):
    """No extra sample of delay: u_t = MPC(x_t) and x_{t+1} = eq. (1)."""
    plain = run_plain_loop(robot, controller_config, STEPS, learning=False)
    np.testing.assert_allclose(tube_log.states, plain.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tube_log["control"], plain.controls, rtol=0, atol=1e-9)


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
def test_real_time_mode_diagram_equals_its_plain_loop(robot, solver):
    config = replace(paper_controller(), mpc=paper_mpc(solver=solver))
    loop = build_closed_loop(robot, build_tube_mpc_controller(robot, config))
    log = simulate(loop, 15)
    plain = run_plain_loop(robot, config, 15, learning=False)
    np.testing.assert_allclose(log.states, plain.states, rtol=0, atol=1e-9)
    assert np.all(MpcDiagnostics(log["mpc_diagnostics"].T).solved == 1)


def test_logs_hold_every_signal_per_sample(robot, tube_log):
    assert tube_log.states.shape == (STEPS + 1, 5)
    np.testing.assert_allclose(tube_log.times, np.arange(STEPS) * robot.time_step)
    for name, size in [
        ("control", 2),
        ("mpc_control", 2),
        ("disturbance", 2),
        ("state_reference", 55),
        ("mpc_diagnostics", 5),
        ("governor_diagnostics", 13),
    ]:
        assert tube_log[name].shape == (STEPS, size)
    np.testing.assert_array_equal(tube_log["control"], tube_log["mpc_control"])
    np.testing.assert_allclose(
        tube_log["disturbance"], [robot.h(x) for x in tube_log.states[:-1]]
    )


def test_a_loop_logs_only_the_outputs_asked_for_and_runs_the_same(
    robot, controller_config, tube_log
):
    controller = build_tube_mpc_controller(robot, controller_config)
    loop = build_closed_loop(robot, controller, logged_outputs=["mpc_diagnostics"])
    assert sorted(loop.loggers) == [
        "control",
        "disturbance",
        "mpc_diagnostics",
        "state",
    ]
    log = simulate(loop, STEPS)
    np.testing.assert_array_equal(log.states, tube_log.states)
    np.testing.assert_array_equal(log["control"], tube_log["control"])
    status = MpcDiagnostics(log["mpc_diagnostics"].T).status
    np.testing.assert_array_equal(
        status, MpcDiagnostics(tube_log["mpc_diagnostics"].T).status
    )


def test_an_output_the_controller_lacks_is_refused_by_name(robot, controller_config):
    controller = build_tube_mpc_controller(robot, controller_config)
    with pytest.raises(ValueError, match="logged_outputs.*'learning_diagnostics'"):
        build_closed_loop(robot, controller, logged_outputs=["learning_diagnostics"])


def test_fresh_context_reproduces_the_run_bit_for_bit(tube_loop, tube_log):
    again = simulate(tube_loop, STEPS)
    np.testing.assert_array_equal(again.states, tube_log.states)
    np.testing.assert_array_equal(again["control"], tube_log["control"])


def test_every_sample_is_timed(tube_log):
    assert tube_log.step_ms.shape == tube_log.training_wait_ms.shape == (STEPS,)
    assert np.all(tube_log.step_ms > 0)
    np.testing.assert_array_equal(tube_log.training_wait_ms, 0.0)


def test_a_run_that_misses_its_deadline_ends_with_a_warning(tube_loop, tube_log):
    with pytest.warns(DeadlineWarning, match="3 of 3 samples of controller") as seen:
        log = simulate(tube_loop, 3, deadline=1e-9)
    message = str(seen[0].message)
    assert "p99" in message and "a longer deadline" in message
    assert "at other samples [0, 1, 2])" in message
    logged = len(tube_log.signals) - 2  # besides u and h (x is log.states)
    assert f"only the outputs the run reads (it logs {logged}," in message
    np.testing.assert_array_equal(log.states, tube_log.states[:4])


def test_a_loop_that_logs_no_output_is_not_told_to_log_fewer(robot, controller_config):
    controller = build_tube_mpc_controller(robot, controller_config)
    loop = build_closed_loop(robot, controller, logged_outputs=())
    with pytest.warns(DeadlineWarning) as seen:
        simulate(loop, 2, deadline=1e-9)
    assert "logged_outputs" not in str(seen[0].message)


def test_the_warning_says_what_the_late_samples_did():
    from types import SimpleNamespace

    from drake_deepmpc.closed_loop import late_sample_kinds

    trainer = SimpleNamespace(
        learning=SimpleNamespace(training_period=20, transfer_delay=1)
    )
    log = SimpleNamespace(signals={})
    assert late_sample_kinds(trainer, log, [5, 20, 21, 40]) == (
        "other samples [5]; a round's start T_k [20, 40]; a hand-over t_j [21]"
    )
    assert late_sample_kinds(None, log, [20]) == "other samples [20]"


def test_realtime_paces_the_samples_at_the_wall_clock(robot, tube_loop, tube_log):
    import time

    start = time.perf_counter()
    log = simulate(tube_loop, 6, realtime=True)
    # Sample k starts k·Ts after sample 0: six samples span at least 5·Ts.
    assert time.perf_counter() - start >= 5 * robot.time_step
    np.testing.assert_array_equal(log.states, tube_log.states[:7])


def test_a_short_soak_streams_its_logs_and_survives(robot):
    from drake_deepmpc.experiments.soak import run_soak

    config = replace(
        paper_controller(),
        learning_authority=3.0,
        mpc=paper_mpc(solver="clarabel"),
        governor=paper_governor(replan_delay=10),
    )
    result = run_soak(
        robot, config, samples=240, target_period=100, fault_period=37, chunk=60
    )
    assert result.step_ms.shape == (240,) and len(result.memory_mb) == 4
    # The set-point changed at samples 100 and 200: two re-plans, switched
    # in at 111 and 211.
    assert result.counts["replans"] == 2 and result.counts["refused_targets"] == 0
    # NaN states at 37, 74, ..., 222: six faults, each a fallback sample.
    assert result.counts["state_faults"] == 6
    assert result.counts["mpc_failures"] == 6
    assert result.max_abs_u <= robot.u_max and result.counts["final_state_finite"]
