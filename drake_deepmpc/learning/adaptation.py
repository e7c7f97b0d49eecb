"""The output-layer adaptation of Algorithm 4: eqs. (14), (15) and (16)."""

from __future__ import annotations

import numpy as np


def projection_bound(ua_max, num_inputs, num_tanh):
    """Eq. (16): W̄_i = u^a_max / sqrt(n_u (1 + 0.25 n_2)), the same for every
    column i of K.

    Since |φ_k| <= 1 and φ_0 = 1, a column inside the bound gives
    |u^a_i| <= W̄ ||φ|| <= W̄ sqrt(1 + n_2); eq. (10) keeps u = u^a + u^m in U
    whatever u^a is.
    """
    return ua_max / np.sqrt(num_inputs * (1.0 + 0.25 * num_tanh))


def learning_control_bound(ua_max, num_inputs, num_tanh):
    """The bound on ||u^a||_inf that the projection guarantees, W̄ sqrt(1+n_2)."""
    return projection_bound(ua_max, num_inputs, num_tanh) * np.sqrt(1.0 + num_tanh)


def update_output_layer(K, phi, apparent_disturbance, adaptation_rate):
    """Eq. (14): K̄_t = K_{t−1} + θ/||φ||² φ ũᵀ.

    Args:
        K: K_{t−1}, (n_2+1, m).
        phi: φ_j(x_{t−1}), (n_2+1,), with φ[0] = 1 so ||φ||² >= 1.
        apparent_disturbance: ũ_{t−1} = g(x_{t−1})^† (x_t − f̄(x_{t−1},
            u^m_{t−1})), which equals u^a_{t−1} + h(x_{t−1}) on the plant
            of eq. (1).
        adaptation_rate: θ of eq. (14), in (0, 1).
    """
    return K + (adaptation_rate / (phi @ phi)) * np.outer(phi, apparent_disturbance)


def project_columns(K_bar, bound):
    """Eq. (15): scales each column with norm above ``bound`` back onto it.

    Returns:
        (K, active): the projected matrix and, per column, whether it was
        scaled.
    """
    norms = np.linalg.norm(K_bar, axis=0)
    active = norms > bound
    scale = np.where(active, bound / np.where(active, norms, 1.0), 1.0)
    return K_bar * scale, active
