"""A continuous-time plant: with ``continuous_plant=True`` the controller
holds u_k over [t_k, t_{k+1}) and solves once per sample, with no extra
sample of delay; without it, the MPC refuses to solve between samples."""

import cProfile
import pstats

import numpy as np
import pytest

from drake_deepmpc.closed_loop import build_closed_loop, simulate
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import CONTROLLERS, build_tube_mpc_controller
from drake_deepmpc.systems.tracking_mpc import MpcDiagnostics, OffSampleSolveError
from drake_deepmpc.world.plant import ControlAffinePlant
from tests.fixtures import (
    ContinuousDoubleIntegrator,
    DoubleIntegrator,
    double_integrator_config,
)

STEPS = 20


@pytest.fixture(scope="module")
def model():
    return DoubleIntegrator()


def _loop(model, continuous):
    controller = build_tube_mpc_controller(
        model, double_integrator_config(), continuous_plant=continuous
    )
    plant = ContinuousDoubleIntegrator(model) if continuous else None
    return build_closed_loop(model, controller, plant=plant)


def _simulate_counting_solves(loop, steps):
    """The run and how many times the MPC solved (counted by the profiler,
    from the calls of ``TrackingMPC.solve``)."""
    profile = cProfile.Profile()
    profile.enable()
    try:
        log = simulate(loop, steps)
    finally:
        profile.disable()
    solves = sum(
        stats[1]  # primitive calls
        for (path, _, function), stats in pstats.Stats(profile).stats.items()
        if function == "solve" and path.endswith("tracking_mpc.py")
    )
    return log, solves


@pytest.fixture(scope="module")
def runs(model):
    """(log, solves) of the discrete and the continuous plant's loops."""
    return {
        continuous: _simulate_counting_solves(_loop(model, continuous), STEPS)
        for continuous in (False, True)
    }


def test_one_solve_per_sample_for_discrete_and_continuous_plants(runs):
    # Measured: 20 and 21 solves for 20 samples (the 21st at T·Ts, where
    # simulate() reads the continuous plant's x_T from a copy of the
    # context); without the hold, 185 for 10 samples.
    discrete, continuous = runs[False][1], runs[True][1]
    assert discrete == STEPS
    assert STEPS <= continuous <= STEPS + 1


def test_held_control_has_no_delay(runs):
    """At the samples the continuous double integrator under the held u
    equals its exact discretization, the discrete plant: u_k is applied
    over [t_k, t_{k+1}), computed from x(t_k)."""
    discrete, continuous = runs[False][0], runs[True][0]
    np.testing.assert_allclose(continuous.states, discrete.states, atol=1e-12)
    np.testing.assert_allclose(continuous["control"], discrete["control"], atol=1e-12)
    assert np.all(MpcDiagnostics(continuous["mpc_diagnostics"].T).solved == 1)
    moving = np.abs(discrete["control"]).max(axis=1) > 0.1
    assert moving.sum() > 5  # the test is not of a loop at rest


def test_a_delayed_hold_would_be_caught(model, runs):
    """The comparison above can fail: one sample of delay is far off."""
    continuous = runs[True][0]
    delayed = [model.initial_state]
    for k in range(STEPS):
        u = continuous["control"][k - 1] if k else np.zeros(2)
        delayed.append(model.nominal_dynamics(delayed[-1], u))
    assert np.abs(np.array(delayed) - continuous.states).max() > 0.05


def test_continuous_plant_without_the_hold_is_refused(model):
    loop = build_closed_loop(
        model,
        build_tube_mpc_controller(model, double_integrator_config()),
        plant=ContinuousDoubleIntegrator(model),
    )
    with pytest.raises(OffSampleSolveError, match="continuous_plant=True"):
        simulate(loop, 3)


def test_held_control_has_no_feedthrough_and_every_builder_takes_the_flag(model):
    config = replace(double_integrator_config(), learning_authority=0.2)
    for name, build in CONTROLLERS.items():
        discrete = build(model, config)
        held = build(model, config, continuous_plant=True)
        state = held.get_input_port_state().get_index()
        assert not held.HasDirectFeedthrough(
            state, held.get_output_port_control().get_index()
        ), name
        assert held.HasDirectFeedthrough(
            state, held.get_output_port_control_sample().get_index()
        ), name
        assert discrete.HasDirectFeedthrough(
            state, discrete.get_output_port_control().get_index()
        ), name
        assert not discrete.HasOutputPort("control_sample"), name


def test_a_discrete_plant_with_the_flag_gets_u_one_sample_late(model, runs):
    """The flag is for continuous plants only: a discrete plant updating at
    t_k with the hold reads the hold's previous value, u_{k−1}."""
    controller = build_tube_mpc_controller(
        model, double_integrator_config(), continuous_plant=True
    )
    log = simulate(build_closed_loop(model, controller, ControlAffinePlant(model)), 5)
    assert not np.allclose(log.states, runs[False][0].states[:6])
