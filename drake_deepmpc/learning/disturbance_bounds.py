"""Algorithm 1: the disturbance bound w_max and the learning authority u^a_max
from recorded trajectories."""

from __future__ import annotations

import numpy as np


def estimate_disturbance_bounds(trajectories, model):
    """Algorithm 1 of the paper.

    For every recorded step, w = x_{j+1} − f(x_j) − g(x_j) u_j (the part of the
    transition the nominal model does not explain, g(x_j) h(x_j) on eq. (1))
    and w^a = g(x_j)^† w (the matched input that would cancel it).

    Norms: w_max is the largest Euclidean norm ||w||_2, the bound of
    assumption (1-b); u^a_max is the largest ||w^a||_inf, because the learning
    authority bounds ||u^a||_inf, like U bounds ||u||_inf.

    Args:
        trajectories: An iterable of (states, inputs) pairs, states (T_i+1, n)
            and inputs (T_i, m).
        model: The :class:`ControlAffineModel` (f, g).

    Returns:
        (w_max, u^a_max) as floats.
    """
    w_max, ua_max = 0.0, 0.0
    for states, inputs in trajectories:
        states, inputs = np.asarray(states, float), np.asarray(inputs, float)
        if states.shape[0] != inputs.shape[0] + 1:
            raise ValueError(
                f"a trajectory has {states.shape[0]} states and "
                f"{inputs.shape[0]} inputs; expected one more state than inputs"
            )
        for x, u, x_next in zip(states[:-1], inputs, states[1:]):
            w = x_next - model.f(x) - model.g(x) @ u
            wa = model.g_pinv(x) @ w
            w_max = max(w_max, float(np.linalg.norm(w)))
            ua_max = max(ua_max, float(np.max(np.abs(wa))))
    return w_max, ua_max
