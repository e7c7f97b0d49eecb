"""Per-actuator scaling: ``control`` carries τ = S u, everything else u."""

import numpy as np
import pytest

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import CONTROLLERS, build_tube_mpc_controller
from drake_deepmpc.learning.disturbance_bounds import estimate_disturbance_bounds
from drake_deepmpc.systems.constraint_monitor import ConstraintDiagnostics
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import (
    ContinuousDoubleIntegrator,
    DoubleIntegrator,
    double_integrator_config,
)

SCALE = [2.0, 0.5]
STEPS = 15


def test_scale_defaults_to_ones_and_round_trips():
    assert DoubleIntegrator().actuation_scale.tolist() == [1.0, 1.0]
    model = DoubleIntegrator(actuation_scale=SCALE)
    u = np.array([[0.3, -0.7], [1.0, 0.25]])
    np.testing.assert_array_equal(model.to_actuation(u), u * SCALE)
    np.testing.assert_array_equal(model.from_actuation(model.to_actuation(u)), u)


@pytest.mark.parametrize("scale", [[1.0], [1.0, 0.0], [1.0, -2.0], [1.0, np.inf]])
def test_a_bad_scale_is_refused_by_name(scale):
    with pytest.raises(ValueError, match="actuation_scale"):
        DoubleIntegrator(actuation_scale=scale)


def test_only_a_scaled_model_gets_a_gain():
    config = double_integrator_config()
    for scale, has_gain in ((None, False), (SCALE, True)):
        controller = build_tube_mpc_controller(
            DoubleIntegrator(actuation_scale=scale), config
        )
        assert controller.HasSubsystemNamed("actuation_scale") == has_gain


def test_the_plant_applies_the_inverse_scale():
    model = DoubleIntegrator(actuation_scale=SCALE)
    plant = ControlAffinePlant(model)
    context = plant.CreateDefaultContext()
    u = np.array([0.5, -0.5])
    plant.get_input_port(0).FixValue(context, model.to_actuation(u))
    update = plant.EvalUniquePeriodicDiscreteUpdate(context)
    np.testing.assert_array_equal(
        update.get_vector().CopyToVector(),
        model.true_dynamics(model.initial_state, u),
    )


@pytest.mark.parametrize("name", list(CONTROLLERS))
@pytest.mark.parametrize("continuous", [False, True])
def test_a_scaled_model_runs_the_same_loop_as_unscaled(name, continuous):
    """The same model in other actuator units: the same states and u, only
    the port between controller and plant carries τ = S u."""
    config = replace(double_integrator_config(), learning_authority=0.2)
    logs, controls = [], []
    ports = ["control", "control_sample"] if continuous else ["control"]
    for scale in (None, SCALE):
        model = DoubleIntegrator(disturbance=[0.3, -0.2], actuation_scale=scale)
        controller = CONTROLLERS[name](model, config, continuous_plant=continuous)
        plant = ContinuousDoubleIntegrator(model) if continuous else None
        loop = build_closed_loop(model, controller, plant=plant)
        log = simulate(loop, STEPS)
        logs.append(log)
        # The ports at sample T (the MPC solves at sample times only).
        context = log.context.Clone()
        context.SetTime(STEPS * model.time_step)
        context = controller.GetMyContextFromRoot(context)
        controls.append([controller.GetOutputPort(p).Eval(context) for p in ports])
    plain, scaled = logs
    tol = 1e-12 if continuous else 0.0  # S and S⁻¹ are powers of two: exact
    np.testing.assert_allclose(scaled.states, plain.states, rtol=0, atol=tol)
    for signal in ("control", "mpc_control", "constraint_diagnostics"):
        np.testing.assert_allclose(scaled[signal], plain[signal], rtol=0, atol=tol)
    # The exported control is τ = S u (held: S u_{T−1}; sampled: S u_T).
    np.testing.assert_allclose(controls[1], np.multiply(SCALE, controls[0]), atol=tol)
    assert not np.allclose(controls[0][0], 0.0)
    # τ_1 = 2 u_1 leaves [−u_max, u_max]; u does not, so the monitor, in the
    # model's units, reports nothing.
    assert np.abs(scaled["control"] * SCALE).max() > 1.0
    assert np.all(
        ConstraintDiagnostics(scaled["constraint_diagnostics"].T).input_violations == 0
    )


def test_algorithm1_takes_u_and_refuses_a_log_of_tau_by_name():
    model = DoubleIntegrator(disturbance=[0.3, -0.2], actuation_scale=SCALE)
    loop = build_closed_loop(
        model, build_tube_mpc_controller(model, double_integrator_config())
    )
    log = simulate(loop, STEPS)
    # What a logger on the controller's control port would hold: τ = S u,
    # which leaves U (τ_1 = 2 u_1; see the test above).
    tau = model.to_actuation(log["control"])
    expected = estimate_disturbance_bounds(log, model)
    # On eq. (1), w^a_j = h = [0.3, -0.2] at every sample.
    assert expected[1] == pytest.approx(0.3, abs=1e-9)
    with pytest.raises(
        ValueError,
        match=r"trajectory 0: inputs\[\d+\]\[0\] = .* outside U's \[-1, 1\]"
        r".*pass model.from_actuation\(tau\), which lies in U",
    ):
        estimate_disturbance_bounds((log.states, tau), model)
    converted = (log.states, model.from_actuation(tau))
    assert estimate_disturbance_bounds(converted, model) == expected


def test_algorithm1_allows_rounding_at_the_box_but_not_inputs_outside_it():
    model = DoubleIntegrator(actuation_scale=SCALE)
    x = np.zeros((2, 4))
    at_the_bound = np.array([[model.u_max * (1 + 1e-12), -model.u_max]])
    estimate_disturbance_bounds((x, at_the_bound), model)
    # Outside U in both units: converting would not help, and it says so.
    with pytest.raises(
        ValueError, match=r"inputs\[1\]\[1\] = 3 .*leave U in either units"
    ):
        inputs = np.array([[0.1, 0.0], [0.0, 3.0]])
        estimate_disturbance_bounds((np.zeros((3, 4)), inputs), model)
