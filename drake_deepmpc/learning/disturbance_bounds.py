"""Algorithm 1: the disturbance bound w_max and the learning authority u^a_max
from recorded trajectories."""

from __future__ import annotations

import numpy as np
from pydrake.systems.primitives import VectorLog


def estimate_disturbance_bounds(trajectories, model):
    """Algorithm 1 of the paper.

    For every recorded step, w = x_{j+1} − f(x_j) − g(x_j) u_j (the part of the
    transition the nominal model does not explain, g(x_j) h(x_j) on eq. (1))
    and w^a = g(x_j)^† w (the matched input that would cancel it).

    Norms: w_max is the largest Euclidean norm ||w||_2, the bound of
    assumption (1-b); u^a_max is the largest ||w^a||_inf, because the learning
    authority bounds ||u^a||_inf, like U bounds ||u||_inf.

    Args:
        trajectories: One trajectory or a list of them, each one of

            - a record with ``states`` and ``inputs`` arrays, such as a
              :class:`~drake_deepmpc.closed_loop.SimulationLog`;
            - a (states, inputs) pair of arrays whose rows are samples: states
              (T+1, n) and inputs (T, m), or T of each, as two
              ``LogVectorOutput`` logs sampled at the same times give. Then
              the last input is dropped: its successor state x_T was not
              logged, so only the transitions j = 0..T−2 are known;
            - a (states, inputs) pair of Drake ``VectorLog`` (``data()`` is
              (size, T), one column a sample), with the same counts.
        model: The :class:`ControlAffineModel` (f, g).

    Returns:
        (w_max, u^a_max) as floats.

    Raises:
        ValueError: when a trajectory's arrays have the wrong number of
            columns or inconsistent sample counts.
    """
    if _is_trajectory(trajectories):
        trajectories = [trajectories]
    w_max, ua_max = 0.0, 0.0
    for index, trajectory in enumerate(trajectories):
        states, inputs = _transitions(index, trajectory, model)
        for x, u, x_next in zip(states[:-1], inputs, states[1:]):
            w = x_next - model.f(x) - model.g(x) @ u
            wa = model.g_pinv(x) @ w
            w_max = max(w_max, float(np.linalg.norm(w)))
            ua_max = max(ua_max, float(np.max(np.abs(wa))))
    return w_max, ua_max


def _is_record(item):
    """Whether ``item`` carries its trajectory as ``states`` and ``inputs``."""
    return hasattr(item, "states") and hasattr(item, "inputs")


def _is_trajectory(item):
    """Whether ``item`` is one trajectory (a record or a pair of arrays or
    logs), not a list of them."""
    if _is_record(item):
        return True
    return (
        isinstance(item, tuple)
        and len(item) == 2
        and all(isinstance(a, (np.ndarray, VectorLog)) for a in item)
    )


def _transitions(index, trajectory, model):
    """States (K+1, n) and inputs (K, m) of the K transitions ``trajectory``
    records."""
    if _is_record(trajectory):
        trajectory = (trajectory.states, trajectory.inputs)
    states, inputs = (
        item.data().T if isinstance(item, VectorLog) else np.asarray(item, float)
        for item in trajectory
    )
    n, m = model.num_states, model.num_inputs
    for name, array, width in (("states", states, n), ("inputs", inputs, m)):
        if array.ndim != 2 or array.shape[1] != width:
            raise ValueError(
                f"trajectory {index}: {name} have shape {array.shape}; expected "
                f"(samples, {width}), one row a sample"
            )
    if states.shape[0] == inputs.shape[0] >= 1:
        inputs = inputs[:-1]
    if states.shape[0] != inputs.shape[0] + 1:
        raise ValueError(
            f"trajectory {index} has {states.shape[0]} states and "
            f"{inputs.shape[0]} inputs; allowed: one more state than inputs "
            "(x_0..x_T with u_0..u_{T−1}) or as many, at least one (the last "
            "input is dropped)"
        )
    return states, inputs
