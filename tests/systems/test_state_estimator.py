"""The extended Kalman filter: a hand-written Kalman filter on a linear
model, its faults, its config, and the closed loop under sensor noise."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_deepmpc.config import ControllerConfig, EstimatorConfig, replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.paper import run_controller
from drake_deepmpc.systems.state_estimator import (
    EstimatorDiagnostics,
    EstimatorMemory,
    ExtendedKalmanFilter,
)
from tests.fixtures import DoubleIntegrator, feedthroughs

R_STD = [0.05, 0.02, 0.1, 0.03]
Q_STD = [0.01, 0.02, 0.005, 0.04]


D_STD = [0.02, 0.03]


def _filter(model, kind="ekf"):
    estimator = EstimatorConfig(
        kind=kind,
        measurement_std=R_STD,
        process_std=Q_STD,
        disturbance_std=D_STD if kind == "ekf_disturbance" else [],
    )
    return ExtendedKalmanFilter(model, estimator)


def _kalman(A, B, R, Q, ys, ws):
    """The textbook Kalman filter: x̂_0 = y_0, P_0 = R."""
    x, P, out = ys[0], R, [ys[0]]
    for y, w in zip(ys[1:], ws[:-1]):
        x, P = A @ x + B @ w, A @ P @ A.T + Q
        K = P @ np.linalg.inv(P + R)
        x, P = x + K @ (y - x), (np.eye(len(x)) - K) @ P
        out.append(x)
    return np.array(out)


def test_on_a_linear_model_it_is_the_kalman_filter():
    model = DoubleIntegrator()
    ekf = _filter(model)
    rng = np.random.default_rng(3)
    steps = 30
    ys = rng.normal(size=(steps, 4))
    us, hs = rng.normal(size=(steps, 2)), rng.normal(size=(steps, 2))
    context = ekf.CreateDefaultContext()
    simulator = Simulator(ekf, context)
    simulator.Initialize()
    estimates = []
    for k in range(steps):
        ekf.GetInputPort("measurement").FixValue(context, ys[k])
        estimates.append(ekf.GetOutputPort("estimated_state").Eval(context).copy())
        ekf.GetInputPort("control").FixValue(context, us[k])
        ekf.GetInputPort("disturbance_estimate").FixValue(context, hs[k])
        simulator.AdvanceTo((k + 0.5) * model.time_step)
    expected = _kalman(
        *model.nominal_jacobians(np.zeros(4), np.zeros(2)),
        np.diag(np.square(R_STD)), np.diag(np.square(Q_STD)),
        ys, us + hs,
    )  # fmt: skip
    np.testing.assert_allclose(estimates, expected, rtol=0, atol=1e-12)
    # ĥ moves the prediction: without it the filter is another one.
    assert not np.allclose(expected, _kalman(
        *model.nominal_jacobians(np.zeros(4), np.zeros(2)),
        np.diag(np.square(R_STD)), np.diag(np.square(Q_STD)),
        ys, us,
    ))  # fmt: skip


def _augmented_kalman(A, B, R, Q, D, ys, ws):
    """The textbook Kalman filter on z = (x, d), d⁺ = d: z_0 = (y_0, 0),
    P_0 = diag(R, D)."""
    n, m = B.shape
    F = np.block([[A, B], [np.zeros((m, n)), np.eye(m)]])
    G = np.vstack([B, np.zeros((m, m))])
    H = np.eye(n, n + m)
    Qz = np.block([[Q, np.zeros((n, m))], [np.zeros((m, n)), D]])
    z = np.concatenate([ys[0], np.zeros(m)])
    P = np.block([[R, np.zeros((n, m))], [np.zeros((m, n)), D]])
    out = [z]
    for y, w in zip(ys[1:], ws[:-1]):
        z, P = F @ z + G @ w, F @ P @ F.T + Qz
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        z, P = z + K @ (y - H @ z), (np.eye(n + m) - K @ H) @ P
        out.append(z)
    return np.array(out)


def _run_ports(ekf, ys, us, hs):
    """(estimated_state, disturbance_residual) of each sample, through the
    ports and a Simulator."""
    context = ekf.CreateDefaultContext()
    simulator = Simulator(ekf, context)
    simulator.Initialize()
    estimates = []
    for k in range(len(ys)):
        ekf.GetInputPort("measurement").FixValue(context, ys[k])
        estimates.append(np.concatenate([
            ekf.GetOutputPort("estimated_state").Eval(context),
            ekf.GetOutputPort("disturbance_residual").Eval(context),
        ]))  # fmt: skip
        ekf.GetInputPort("control").FixValue(context, us[k])
        ekf.GetInputPort("disturbance_estimate").FixValue(context, hs[k])
        simulator.AdvanceTo((k + 0.5) * ekf.model.time_step)
    return np.array(estimates)


def test_with_a_disturbance_state_it_is_the_augmented_kalman_filter():
    model = DoubleIntegrator()
    rng = np.random.default_rng(4)
    steps = 30
    ys = rng.normal(size=(steps, 4))
    us, hs = rng.normal(size=(steps, 2)), rng.normal(size=(steps, 2))
    estimates = _run_ports(_filter(model, "ekf_disturbance"), ys, us, hs)
    expected = _augmented_kalman(
        *model.nominal_jacobians(np.zeros(4), np.zeros(2)),
        np.diag(np.square(R_STD)), np.diag(np.square(Q_STD)),
        np.diag(np.square(D_STD)), ys, us + hs,
    )  # fmt: skip
    np.testing.assert_allclose(estimates, expected, rtol=0, atol=1e-12)
    # d̂ moves: the filter is not the plain one.
    assert np.max(np.abs(expected[1:, 4:])) > 0.01


def test_a_corrected_estimate_is_taken_out_of_the_disturbance_state():
    """A controller that moves its ĥ by c_t each sample (here half of d̂_t)
    and says so on ``disturbance_correction``: on a linear model ĥ_t + d̂_t
    and x̂_t are those of the filter whose ĥ stays 0, so no error is
    corrected twice."""
    model = DoubleIntegrator()
    rng = np.random.default_rng(5)
    steps = 30
    ys, us = rng.normal(size=(steps, 4)), rng.normal(size=(steps, 2))
    alone = _run_ports(_filter(model, "ekf_disturbance"), ys, us, np.zeros((steps, 2)))
    ekf = _filter(model, "ekf_disturbance")
    context = ekf.CreateDefaultContext()
    simulator = Simulator(ekf, context)
    simulator.Initialize()
    h, totals = np.zeros(2), []
    for k in range(steps):
        ekf.GetInputPort("measurement").FixValue(context, ys[k])
        d = ekf.GetOutputPort("disturbance_residual").Eval(context)
        x = ekf.GetOutputPort("estimated_state").Eval(context)
        totals.append(np.concatenate([x, h + d]))
        correction = 0.5 * d
        h = h + correction
        ekf.GetInputPort("control").FixValue(context, us[k])
        ekf.GetInputPort("disturbance_estimate").FixValue(context, h)
        ekf.GetInputPort("disturbance_correction").FixValue(context, correction)
        simulator.AdvanceTo((k + 0.5) * ekf.model.time_step)
    np.testing.assert_allclose(np.array(totals), alone, rtol=0, atol=1e-12)
    # The corrections are not nothing: ĥ carries a good part of the total.
    assert np.max(np.abs(h)) > 0.05


def _biased_run(kind, bias, steps=300):
    """x̂ − x and ẑ_t of a filter on the double integrator whose input
    carries a constant bias that ĥ = 0 misses, under measurement noise."""
    model = DoubleIntegrator()
    ekf = _filter(model, kind)
    rng = np.random.default_rng(1)
    x = np.array(model.initial_state)
    memory, errors, estimates = EstimatorMemory(None), [], []
    for k in range(steps):
        step = ekf.step(memory, x + rng.normal(size=4) * R_STD)
        errors.append(step.estimate[:4] - x)
        estimates.append(step.estimate)
        u = -0.5 * x[:2] - x[2:] + 0.3 * np.sin(0.1 * k)
        memory = ekf.next_memory(step, u, np.zeros(2))
        x = model.f(x) + model.g(x) @ (u + bias)
    return np.array(errors), np.array(estimates)


def test_the_disturbance_state_learns_a_constant_input_bias():
    bias = np.array([0.3, -0.2])
    errors, estimates = _biased_run("ekf_disturbance", bias)
    # d̂ converges to the bias ...
    np.testing.assert_allclose(estimates[150:, 4:].mean(axis=0), bias, atol=0.03)
    # ... and x̂ has no steady lag, where the plain filter's lags by far more
    # than its noise.
    plain, _ = _biased_run("ekf", bias)
    lag, plain_lag = np.abs(errors[150:].mean(axis=0)), np.abs(plain[150:].mean(axis=0))
    assert np.all(lag < 0.01)
    assert plain_lag[0] > 0.1 and plain_lag[2] > 0.3


def test_only_the_measurement_feeds_through():
    assert feedthroughs(_filter(DoubleIntegrator())) == {
        ("measurement", "estimated_state"),
        ("measurement", "estimator_diagnostics"),
    }
    assert feedthroughs(_filter(DoubleIntegrator(), "ekf_disturbance")) == {
        ("measurement", "estimated_state"),
        ("measurement", "estimator_diagnostics"),
        ("measurement", "disturbance_residual"),
    }


def test_a_lost_measurement_keeps_the_prediction_and_a_bad_input_restarts():
    model = DoubleIntegrator()
    ekf = _filter(model)
    y0, u = np.array([0.1, 0.2, 0.3, 0.4]), np.array([0.5, -0.5])
    first = ekf.step(EstimatorMemory(None), y0)
    memory = ekf.next_memory(first, u, np.zeros(2))
    lost = ekf.step(memory, np.full(4, np.nan))
    np.testing.assert_allclose(lost.estimate, model.f(y0) + model.g(y0) @ u)
    assert EstimatorDiagnostics(lost.diagnostics()).measurement_fault == 1
    assert ekf.next_memory(lost, [np.nan, 0.0], np.zeros(2)).previous is None
    restart = ekf.step(EstimatorMemory(None), y0)
    assert EstimatorDiagnostics(restart.diagnostics()).reset == 1


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"kind": "kalman"}, "estimator.kind"),
        ({"kind": "ekf", "measurement_std": [0.1], "process_std": Q_STD},
         "estimator.measurement_std"),
        ({"kind": "ekf", "measurement_std": [0.0] * 4, "process_std": Q_STD},
         "estimator.measurement_std"),
        ({"kind": "ekf", "measurement_std": R_STD, "process_std": [-1.0] * 4},
         "estimator.process_std"),
        ({"kind": "ekf_disturbance", "measurement_std": R_STD, "process_std": Q_STD,
          "disturbance_std": [0.1] * 4}, "estimator.disturbance_std"),
        ({"kind": "ekf_disturbance", "measurement_std": R_STD, "process_std": Q_STD,
          "disturbance_std": [0.1, 0.0]}, "estimator.disturbance_std"),
    ],
)  # fmt: skip
def test_a_bad_estimator_section_names_its_field(changes, field):
    config = replace(ControllerConfig(), estimator=EstimatorConfig(**changes))
    with pytest.raises(ValueError, match=field):
        config.estimator.validate(DoubleIntegrator())


def _noisy_run(estimator):
    config = load_config("deep_mpc_tuned.yaml")
    model = config.model.make_model()
    half_width = (model.state_upper - model.state_lower) / 2
    noise = (0.05 * half_width).tolist()
    controller = replace(
        config.controller, observer=replace(config.controller.observer, gain=0.3)
    )
    if estimator:
        controller = replace(
            controller,
            estimator=EstimatorConfig(
                kind="ekf",
                measurement_std=noise,
                process_std=(0.01 * half_width).tolist(),
            ),
        )
    return run_controller(
        "observer", model, controller, config.steps, measurement_noise=noise,
        noise_seed=5,
    )  # fmt: skip


def test_under_sensor_noise_the_estimator_lowers_the_tracking_error():
    raw, filtered = _noisy_run(False), _noisy_run(True)
    assert filtered.metrics["tracking_rms"] < 0.85 * raw.metrics["tracking_rms"]
    x = filtered.log.states[:-1]
    estimate = filtered.log["estimated_state"]
    measured = filtered.log["measured_state"]
    assert np.sqrt(np.mean((estimate - x) ** 2)) < np.sqrt(np.mean((measured - x) ** 2))
    diagnostics = EstimatorDiagnostics(filtered.log["estimator_diagnostics"].T)
    assert diagnostics.reset[0] == 1 and not np.any(diagnostics.reset[1:])
    # A fresh context reproduces the run bit for bit.
    again = _noisy_run(True)
    np.testing.assert_array_equal(again.log.states, filtered.log.states)


R_DOCS = [0.045, 0.015, 0.047, 0.045, 0.09]
DOCS_YAML = """
estimator: {kind: ekf, measurement_std: [0.045, 0.015, 0.047, 0.045, 0.09],
            process_std: [0.015, 0.005, 0.016, 0.015, 0.03]}
"""


@pytest.mark.parametrize("name", ["tube", "observer", "deep", "hybrid", "oracle"])
def test_every_family_takes_the_estimator_from_yaml(robot, name):
    from pydrake.common.yaml import yaml_load_typed

    from drake_deepmpc.experiments.paper import BUILDERS

    config = yaml_load_typed(schema=ControllerConfig, data=DOCS_YAML)
    config = replace(config, learning_authority=3.0)
    controller = BUILDERS[name](robot, config)
    estimator = controller.estimator()
    assert isinstance(estimator, ExtendedKalmanFilter)
    np.testing.assert_array_equal(np.diag(estimator.R), np.square(R_DOCS))
    assert controller.HasOutputPort("estimated_state")
    assert (
        BUILDERS[name](robot, replace(config, estimator=EstimatorConfig())).estimator()
        is None
    )
    augmented = replace(
        config.estimator, kind="ekf_disturbance", disturbance_std=[0.1, 0.1]
    )
    controller = BUILDERS[name](robot, replace(config, estimator=augmented))
    estimator = controller.estimator()
    assert estimator.HasOutputPort("disturbance_residual")
    # Whoever learns h says by how much it corrected it: the map's δ_t
    # (Deep MPC), the observer's c_t (observer, hybrid); the oracle's h and
    # tube MPC's 0 do not learn.
    sources = {
        (system.get_name(), system.get_output_port(index).get_name())
        for (target, port), (system, index) in controller.connection_map().items()
        if target is estimator
        and target.get_input_port(port).get_name() == "disturbance_correction"
    }
    assert sources == {
        "deep": {("adaptive_output_layer", "map_correction")},
        "observer": {("disturbance_observer", "estimate_correction")},
        "hybrid": {("disturbance_observer", "estimate_correction")},
    }.get(name, set())
