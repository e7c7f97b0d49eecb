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
from drake_deepmpc.learning.disturbance_bounds import estimate_disturbance_bounds
from drake_deepmpc.systems.reference_governor import tightened_sets


def perturbed_initial_states(model, controller_config, rng, spread, count):
    """``count`` initial states x_0 + U(−spread, spread) drawn from ``rng``,
    clipped into the tightened X_r of ``controller_config``."""
    lo, hi, _ = tightened_sets(model, controller_config)
    spread = np.asarray(spread, dtype=float)
    offsets = rng.uniform(-spread, spread, size=(count, spread.size))
    return np.clip(model.initial_state + offsets, lo, hi)


def sample_initial_states(model, controller_config, estimation):
    """M initial states from ``estimation.seed``, inside the X_r of a
    u^a_max = 0 controller."""
    return perturbed_initial_states(
        model,
        replace(controller_config, learning_authority=0.0),
        np.random.default_rng(estimation.seed),
        estimation.initial_state_spread,
        estimation.trajectories,
    )


def collect_tube_trajectories(model, controller_config, estimation, plant=None):
    """Runs the tube-MPC closed loop with u^a_max = 0 (all authority to the
    MPC) on the true plant (``plant``, or eq. (1) with the model's h if None)
    from each sampled initial state.

    Returns:
        A list of (states, inputs) pairs.
    """
    config = replace(controller_config, learning_authority=0.0)
    controller = build_tube_mpc_controller(
        model, config, continuous_plant=is_continuous(plant)
    )
    loop = build_closed_loop(model, controller, plant=plant)
    trajectories = []
    for x0 in sample_initial_states(model, controller_config, estimation):
        context = loop.diagram.CreateDefaultContext()
        set_initial_state(loop, context, x0)
        log = simulate(loop, estimation.steps, context)
        trajectories.append((log.states, log["control"]))
    return trajectories


def estimate_learning_authority(model, controller_config, estimation, plant=None):
    """Algorithm 1 on tube-MPC data (of ``plant``, as
    :func:`collect_tube_trajectories`), times ``estimation.margin``.

    Returns:
        (w_max, u^a_max·margin).
    """
    trajectories = collect_tube_trajectories(
        model, controller_config, estimation, plant
    )
    w_max, ua_max = estimate_disturbance_bounds(trajectories, model)
    return w_max, ua_max * estimation.margin
