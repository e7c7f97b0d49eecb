"""The unmatched share of the model error: ≈ 0 on the paper's robot (matched
by construction), the analytic share of a plant that drifts where no input
acts, a warning above the threshold, and the authority report's line."""

import warnings

import numpy as np
import pytest

from drake_deepmpc.__main__ import main
from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.controllers import build_deep_mpc_controller
from drake_deepmpc.experiments.authority import estimate_learning_authority
from drake_deepmpc.experiments.authority_report import authority_report
from drake_deepmpc.experiments.config import AuthorityEstimationConfig
from drake_deepmpc.learning.disturbance_bounds import (
    UNMATCHED_SHARE_WARNING,
    UnmatchedUncertaintyWarning,
    disturbance_report,
    estimate_disturbance_bounds,
)
from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import paper_controller, paper_mpc

TS = 0.1


class DriftingIntegrator(ControlAffineModel):
    """x = [p, v]: p_{t+1} = p + Ts·v, v_{t+1} = v + Ts·(u + h), so
    g = [0, Ts]ᵀ; the true plant's p also drifts by ``drift`` a step, which
    no input reaches. ``unit`` is p's unit (1000: millimetres); X = [−unit,
    unit] × [−1, 1]."""

    def __init__(self, drift=0.0, h=0.0, unit=1.0):
        self.drift, self.disturbance, self.unit = drift, h, unit
        super().__init__(
            time_step=TS,
            state_lower=[-unit, -1.0],
            state_upper=[unit, 1.0],
            u_max=1.0,
            initial_state=[-0.2 * unit, 0.0],
            state_setpoint=[0.0, 0.0],
            input_setpoint=[0.0],
        )

    def f(self, x):
        return np.array([x[0] + TS * self.unit * x[1], x[1]])

    def g(self, x):
        return np.array([[0.0], [TS]])

    def h(self, x):
        return np.array([self.disturbance])

    def true_dynamics(self, x, u):
        return super().true_dynamics(x, u) + np.array([self.unit * self.drift, 0.0])


def _open_loop(model, plant, seed, count=40):
    """(states, inputs) of ``count`` one-step transitions of ``plant`` from
    seeded states of X and inputs of U."""
    rng = np.random.default_rng(seed)
    pairs = []
    for _ in range(count):
        x = rng.uniform(model.state_lower, model.state_upper)
        u = rng.uniform(-model.u_max, model.u_max, size=model.num_inputs)
        pairs.append((np.array([x, plant(x, u)]), u[None]))
    return pairs


def _no_unmatched_warning(trajectories, model):
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnmatchedUncertaintyWarning)
        return disturbance_report(trajectories, model)


def test_the_paper_robot_is_matched_up_to_rounding(robot):
    trajectories = _open_loop(robot, robot.true_dynamics, seed=3)
    report = _no_unmatched_warning(trajectories, robot)
    assert report.transitions == 40
    assert report.unmatched_share < 1e-12
    assert report.unmatched_share_max < 1e-12
    assert not report.unmatched and report.warning() is None
    # Algorithm 1's numbers are estimate_disturbance_bounds', untouched.
    bounds = estimate_disturbance_bounds(trajectories, robot)
    assert (report.w_max, report.ua_max) == bounds


@pytest.mark.parametrize("unit", [1.0, 1000.0])
def test_a_drift_no_input_reaches_gives_the_analytic_share(unit):
    # w = [unit·d, Ts·h]; scaled by X's widths (2·unit, 2) it is [d, Ts·h]/2,
    # of which the first entry lies outside range(g): share d / ||(d, Ts·h)||.
    drift, h = 0.03, 0.4
    model = DriftingIntegrator(unit=unit)
    plant = DriftingIntegrator(drift, h, unit)
    with pytest.warns(UnmatchedUncertaintyWarning) as caught:
        report = disturbance_report(
            _open_loop(model, plant.true_dynamics, seed=4), model
        )
    expected = drift / np.hypot(drift, TS * h)  # 0.6
    assert report.unmatched_share == pytest.approx(expected, rel=1e-9)
    assert report.unmatched_share_max == pytest.approx(expected, rel=1e-9)
    assert report.ua_max == pytest.approx(h, rel=1e-9)  # g^† w, the matched h
    (warning,) = caught
    message = str(warning.message)
    assert message.startswith("60 % of the model error")
    assert "no learning control u^a can cancel" in message
    assert "Improve the model's f and g" in message
    assert "tracking floor" in message
    assert f"unmatched share of w = {100 * expected:.1f} %" in report.share_text()


def test_the_share_does_not_depend_on_the_units_of_the_states():
    # In millimetres the raw w = [5, 0.04] would be 99.997 % unmatched in the
    # Euclidean norm (12 % in metres); scaled by X, both are 12 %.
    drift, h = 0.005, 0.4
    shares = []
    for unit in (1.0, 1000.0):
        model = DriftingIntegrator(unit=unit)
        data = _open_loop(model, DriftingIntegrator(drift, h, unit).true_dynamics, 5)
        shares.append(_no_unmatched_warning(data, model).unmatched_share)
    assert shares[0] == pytest.approx(shares[1], rel=1e-9)
    assert shares[0] < UNMATCHED_SHARE_WARNING


def test_no_warning_below_the_threshold_and_none_when_asked():
    model = DriftingIntegrator()
    # share = d / ||(d, Ts·h)|| = 0.15 < 0.2.
    drift = 0.15 * TS * 0.4 / np.sqrt(1 - 0.15**2)
    below = _open_loop(model, DriftingIntegrator(drift, 0.4).true_dynamics, 6)
    assert _no_unmatched_warning(below, model).unmatched_share == pytest.approx(0.15)
    above = _open_loop(model, DriftingIntegrator(0.03, 0.4).true_dynamics, 6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnmatchedUncertaintyWarning)
        assert disturbance_report(above, model, warn=False).unmatched


def test_rounding_is_not_counted_as_unmatched_error(robot):
    # f̄ reproduces the plant up to rounding: the direction of w is noise, and
    # counted it would give a share near 1.
    rng = np.random.default_rng(7)
    trajectories = [
        (states + 1e-13 * rng.standard_normal(states.shape), inputs)
        for states, inputs in _open_loop(robot, robot.nominal_dynamics, seed=7)
    ]
    report = _no_unmatched_warning(trajectories, robot)
    assert report.transitions == 0
    assert report.unmatched_share == report.unmatched_share_max == 0.0


def test_tiny_errors_do_not_set_the_largest_share():
    # Half the transitions carry a drift a thousand times smaller than the
    # other half's matched error: their ratio (≈ 1) is not the maximum.
    model = DriftingIntegrator()
    matched = _open_loop(model, DriftingIntegrator(0.0, 0.4).true_dynamics, 8)
    tiny = _open_loop(model, DriftingIntegrator(4e-5, 0.0).true_dynamics, 9)
    report = _no_unmatched_warning(matched + tiny, model)
    assert report.transitions == 40
    assert report.unmatched_share_max < 1e-12


CONFIG = paper_controller(
    learning_authority=0.3,
    mpc=paper_mpc(
        horizon=10,
        state_weights=[1.0, 1.0],
        input_weights=[0.1],
        terminal_weights=[10.0, 10.0],
        solver="clarabel",
    ),
)


def test_algorithm1_from_tube_runs_warns_of_an_unmatched_plant():
    estimation = AuthorityEstimationConfig(
        trajectories=2, steps=10, initial_state_spread=[0.1, 0.1]
    )
    plant = ControlAffinePlant(DriftingIntegrator(drift=0.003, h=0.04))
    with pytest.warns(UnmatchedUncertaintyWarning, match="60 % of the model error"):
        _, ua_max = estimate_learning_authority(
            DriftingIntegrator(), CONFIG, estimation, plant
        )
    assert ua_max == pytest.approx(0.04, rel=1e-9)


def test_the_cli_prints_the_share_of_algorithm1(tmp_path, capsys):
    config = tmp_path / "config.yaml"
    config.write_text("authority_estimation: {trajectories: 1, steps: 4}\n")
    args = ["run", str(config), "--ua-max", "auto", "--steps", "3", "--quiet"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnmatchedUncertaintyWarning)
        assert main([*args, "--solver", "clarabel", "--out", str(tmp_path)]) == 0
    (line,) = [s for s in capsys.readouterr().out.splitlines() if "w_max" in s]
    assert line.startswith("Algorithm 1: w_max = ")
    assert "used for Deep MPC; unmatched share of w = 0.0 % (RMS over 4" in line


def _deep_run(plant_model, steps=15):
    """A Deep MPC run of ``plant_model`` on the nominal DriftingIntegrator."""
    model = DriftingIntegrator()
    controller = build_deep_mpc_controller(model, CONFIG)
    loop = build_closed_loop(model, controller, plant=ControlAffinePlant(plant_model))
    return model, simulate(loop, steps)


def test_the_authority_report_names_an_unmatched_model_error():
    model, log = _deep_run(DriftingIntegrator(drift=0.003, h=0.04))
    with warnings.catch_warnings():
        # The report says it in its text, not as a second Python warning.
        warnings.simplefilter("error", UnmatchedUncertaintyWarning)
        report = authority_report(model, log, CONFIG.learning_authority)
    assert report.unmatched
    assert report.unmatched_share == pytest.approx(0.6, rel=1e-6)
    text = report.text()
    assert "of the model error 60.0 % unmatched" in text
    assert "warning: 60 % of the model error" in text
    assert "no learning control u^a can cancel" in text


def test_the_authority_report_of_a_matched_error_has_no_such_line():
    model, log = _deep_run(DriftingIntegrator(h=0.04))
    report = authority_report(model, log, CONFIG.learning_authority)
    assert not report.unmatched and report.unmatched_share < 1e-12
    assert "of the model error 0.0 % unmatched" in report.text()
    assert "outside the range of g" not in report.text()
