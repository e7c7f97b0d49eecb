"""``--ua-max auto``: data for Algorithm 1 from tube-MPC runs of the plant."""

from __future__ import annotations

import numpy as np

from drake_deepmpc.closed_loop import (
    build_closed_loop,
    is_continuous,
    set_initial_state,
    simulate,
)
from drake_deepmpc.config import replace
from drake_deepmpc.controllers import build_tube_mpc_controller
from drake_deepmpc.learning.disturbance_bounds import disturbance_report
from drake_deepmpc.planning.sets import tightened_sets


def perturbed_initial_states(model, controller_config, rng, spread, count):
    """``count`` initial states x_0 + U(−spread, spread) drawn from ``rng``,
    clipped into the tightened X_r of ``controller_config``.

    Args:
        model: The controller's model.
        controller_config: The :class:`~drake_deepmpc.config.ControllerConfig`
            whose tightened X_r bounds the states.
        rng: A ``numpy.random.Generator``.
        spread: Per state, the half-width of the uniform offset (n,).
        count: The number of states.
    """
    lo, hi, _ = tightened_sets(model, controller_config)
    spread = np.asarray(spread, dtype=float)
    offsets = rng.uniform(-spread, spread, size=(count, spread.size))
    return np.clip(model.initial_state + offsets, lo, hi)


def collect_tube_trajectories(model, controller_config, estimation, plant=None):
    """Runs the tube-MPC closed loop with u^a_max = 0 (all authority to the
    MPC) on the true plant (``plant``, or eq. (1) with the model's h if None)
    from M = ``estimation.trajectories`` initial states drawn from
    ``estimation.seed`` (:func:`perturbed_initial_states` with its
    ``spread(model)``, inside that controller's X_r).

    Args:
        model: The controller's model.
        controller_config: The controller's
            :class:`~drake_deepmpc.config.ControllerConfig` (its authority is
            set to 0).
        estimation: The Algorithm 1 settings, an
            :class:`~drake_deepmpc.experiments.config.AuthorityEstimationConfig`.
        plant: The simulated plant, or None.

    Returns:
        A list of (states, inputs) pairs.
    """
    config = replace(controller_config, learning_authority=0.0)
    controller = build_tube_mpc_controller(
        model, config, continuous_plant=is_continuous(plant)
    )
    loop = build_closed_loop(model, controller, plant=plant)
    trajectories = []
    rng = np.random.default_rng(estimation.seed)
    spread, count = estimation.spread(model), estimation.trajectories
    for x0 in perturbed_initial_states(model, config, rng, spread, count):
        context = loop.diagram.CreateDefaultContext()
        set_initial_state(loop, context, x0)
        log = simulate(loop, estimation.steps, context)
        trajectories.append((log.states, log["control"]))
    return trajectories


def algorithm1_report(model, controller_config, estimation, plant=None):
    """Algorithm 1 on tube-MPC data (of ``plant``, as
    :func:`collect_tube_trajectories`), with the unmatched share of the model
    error; warns (:class:`UnmatchedUncertaintyWarning`) when it is large.

    Args:
        model, controller_config, estimation, plant: As for
            :func:`collect_tube_trajectories`.

    Returns:
        A :class:`DisturbanceReport`; its u^a_max is without
        ``estimation.margin``.
    """
    trajectories = collect_tube_trajectories(
        model, controller_config, estimation, plant
    )
    return disturbance_report(trajectories, model)


def estimate_learning_authority(model, controller_config, estimation, plant=None):
    """Algorithm 1 on tube-MPC data (:func:`algorithm1_report`), times
    ``estimation.margin``.

    Args:
        model, controller_config, estimation, plant: As for
            :func:`collect_tube_trajectories`.

    Returns:
        (w_max, u^a_max·margin).
    """
    report = algorithm1_report(model, controller_config, estimation, plant)
    return report.w_max, report.ua_max * estimation.margin
