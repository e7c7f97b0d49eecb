"""The disturbance observer on fixed inputs, its controller and closed loop,
and measurement noise."""

import numpy as np
import pytest

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import (
    ObserverConfig,
    replace,
)
from drake_deepmpc.controllers import CONTROLLERS, build_observer_mpc_controller
from drake_deepmpc.experiments.config import ExperimentConfig
from drake_deepmpc.experiments.paper import RunResult, format_table, run_controller
from drake_deepmpc.experiments.plain_loop import run_plain_loop
from drake_deepmpc.systems.disturbance_observer import (
    ObserverDiagnostics,
    ObserverMemory,
)
from tests.fixtures import disturbance_observer, paper_controller, paper_mpc

UA_MAX = 3.0


def _config(gain=1.0, ua_max=UA_MAX, solver="sqp"):
    return replace(
        paper_controller(),
        learning_authority=ua_max,
        observer=ObserverConfig(gain=gain),
        mpc=paper_mpc(solver=solver),
    )


def _with_constant_disturbance(robot, x, u, w):
    """x+ = f(x) + g(x) (u + w)."""
    return robot.f(x) + robot.g(x) @ (np.asarray(u) + w)


def _advance(observer, context, x, u):
    """Fixes x_t and u_t and applies the sample's discrete update."""
    observer.GetInputPort("state").FixValue(context, np.asarray(x, float))
    observer.GetInputPort("control").FixValue(context, np.asarray(u, float))
    ua = observer.GetOutputPort("learning_control").Eval(context).copy()
    update = observer.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(update)
    return ua


def _run_constant(robot, observer, w, steps=3):
    context = observer.CreateDefaultContext()
    x, u = np.array(robot.initial_state, float), np.array([0.3, -0.2])
    outputs = []
    for _ in range(steps):
        outputs.append(_advance(observer, context, x, u))
        x = _with_constant_disturbance(robot, x, u, w)
    observer.GetInputPort("state").FixValue(context, x)
    outputs.append(observer.GetOutputPort("learning_control").Eval(context).copy())
    return outputs, context


def test_recovers_a_constant_matched_disturbance_in_one_step(robot):
    w = np.array([0.7, -1.1])
    observer = disturbance_observer(robot, _config())
    outputs, context = _run_constant(robot, observer, w)
    np.testing.assert_array_equal(outputs[0], 0.0)  # t = 0: no previous sample
    for ua in outputs[1:]:
        np.testing.assert_allclose(ua, -w, rtol=0, atol=1e-12)
    estimate = observer.GetOutputPort("disturbance_estimate").Eval(context)
    np.testing.assert_allclose(estimate, w, rtol=0, atol=1e-12)


def test_gain_filters_the_estimate(robot):
    w, gain = np.array([0.5, 0.25]), 0.3
    outputs, _ = _run_constant(robot, disturbance_observer(robot, _config(gain)), w)
    for k, ua in enumerate(outputs):
        np.testing.assert_allclose(ua, -(1 - (1 - gain) ** k) * w, atol=1e-12)


def test_output_respects_the_learning_authority(robot):
    w = np.array([25.0, -0.5])
    outputs, context = _run_constant(robot, disturbance_observer(robot, _config()), w)
    for ua in outputs:
        assert np.max(np.abs(ua)) <= UA_MAX
    np.testing.assert_allclose(outputs[-1], [-UA_MAX, 0.5], atol=1e-12)


def test_a_non_finite_state_gives_zero_and_starts_afresh(robot):
    observer = disturbance_observer(robot, _config())
    memory = ObserverMemory(np.array([1.0, 2.0]), (robot.initial_state, np.zeros(2)))
    bad = np.full(5, np.nan)
    step = observer.step(memory, bad)
    np.testing.assert_array_equal(step.learning_control, 0.0)
    assert ObserverDiagnostics(step.diagnostics()).state_fault == 1
    assert observer.next_memory(step, bad, np.zeros(2)).previous is None


def test_control_has_no_feedthrough(robot):
    observer = disturbance_observer(robot, _config())
    control = observer.GetInputPort("control").get_index()
    state = observer.GetInputPort("state").get_index()
    for i in range(observer.num_output_ports()):
        assert not observer.HasDirectFeedthrough(control, i)
    ua = observer.GetOutputPort("learning_control").get_index()
    assert observer.HasDirectFeedthrough(state, ua)


def test_gain_validation_names_the_field(robot):
    for gain in (0.0, 1.5, -1.0):
        with pytest.raises(ValueError, match=r"observer\.gain.*\(0, 1\]"):
            _config(gain).validate(robot)


def test_measurement_noise_validation():
    for noise in ([0.1], [0.1, 0.1, -0.1, 0.1, 0.1]):
        with pytest.raises(ValueError, match="measurement_noise"):
            ExperimentConfig(measurement_noise=noise).validate()
    ExperimentConfig(measurement_noise=[0.0] * 5).validate()


def test_observer_is_in_the_controllers():
    assert CONTROLLERS["observer"] is build_observer_mpc_controller


@pytest.fixture(scope="module")
def observer_run(robot):
    config = _config()
    controller = build_observer_mpc_controller(robot, config, name="observer")
    loop = build_closed_loop(robot, controller)
    return config, loop, simulate(loop, 25)


def test_closed_loop_equals_a_plain_python_loop(robot, observer_run):
    config, loop, log = observer_run
    controller = loop.controller
    state = controller.GetInputPort("state").get_index()
    assert controller.HasDirectFeedthrough(
        state, controller.GetOutputPort("control").get_index()
    )
    plain = run_plain_loop(robot, config, 25, learning=False, observer=True)
    np.testing.assert_allclose(log.states, plain.states, rtol=0, atol=1e-9)
    np.testing.assert_allclose(log["control"], plain.controls, rtol=0, atol=1e-9)
    ua = log["learning_control"]
    np.testing.assert_array_equal(ua[0], 0.0)
    # On eq. (1) the raw estimate is h(x_{t−1}): u^a_t = −h(x_{t−1}).
    np.testing.assert_allclose(
        ua[1:], np.clip(-log["disturbance"][:-1], -UA_MAX, UA_MAX), atol=1e-9
    )


def test_noisy_runs_repeat_bit_for_bit(robot):
    config = _config(solver="clarabel")
    noise = [0.01] * 5
    runs = [
        run_controller("observer", robot, config, 10, measurement_noise=noise)
        for _ in range(2)
    ]
    np.testing.assert_array_equal(runs[0].log.states, runs[1].log.states)
    measured = runs[0].log["measured_state"]
    assert not np.array_equal(measured, runs[0].log.states[:-1])
    for key in ("tracking_rms", "utilde_rms", "ua_peak_ratio"):
        assert key in runs[0].metrics
    fake = {name: RunResult(name, None, runs[0].metrics, None) for name in CONTROLLERS}
    header = format_table(fake).splitlines()[0].split()
    assert header == ["metric", "tube", "deep", "observer", "hybrid"]


def test_a_map_correction_leaves_what_the_updated_map_misses(robot):
    """ŵ_t = (1 − γ)(ŵ_{t−1} − δ_t) + γ (raw_t − δ_t): a map beside the
    observer that moved its estimate by δ_t at t has corrected that much."""
    w, gain = np.array([0.5, 0.25]), 0.3
    delta = np.array([0.2, -0.1])
    observer = disturbance_observer(robot, _config(gain))
    context = observer.CreateDefaultContext()
    observer.GetInputPort("map_correction").FixValue(context, delta)
    x, u = np.array(robot.initial_state, float), np.array([0.3, -0.2])
    expected = np.zeros(2)
    for _ in range(4):
        _advance(observer, context, x, u)
        x = _with_constant_disturbance(robot, x, u, w)
        observer.GetInputPort("state").FixValue(context, x)
        previous = expected
        expected = (1 - gain) * (expected - delta) + gain * (w - delta)
        estimate = observer.GetOutputPort("disturbance_estimate").Eval(context)
        np.testing.assert_allclose(estimate, expected, rtol=0, atol=1e-12)
        # c_t = ŵ_t − (ŵ_{t−1} − δ_t) = γ (raw_t − ŵ_{t−1}): the observer's
        # own move, beyond following the map.
        correction = observer.GetOutputPort("estimate_correction").Eval(context)
        np.testing.assert_allclose(
            correction, gain * (w - previous), rtol=0, atol=1e-12
        )
