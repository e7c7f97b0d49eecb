"""The output-layer adaptation of Algorithm 4: eqs. (14), (15) and (16).

Two projections keep each column k_i of K bounded (``learning.projection``):

- ``paper``: eq. (15) onto the Euclidean ball of eq. (16)'s radius W̄. With
  φ_0 = 1 and ``|φ_k| <= 1`` it guarantees ``|u^a_i| <= W̄ ||φ|| <= W̄ sqrt(1 + n_2)``
  (1.118·u^a_max for the paper's sizes), but a column can reach only W̄ on the
  bias, u^a_max/2 for the paper's sizes.
- ``l1``: the Euclidean projection onto the ℓ1 ball ||k_i||_1 <= u^a_max.
  Since ||φ||_∞ = 1, ``|u^a_i| = |k_iᵀφ| <= ||k_i||_1 ||φ||_∞ <= u^a_max`` for
  every feature vector the network can output, and the bound is reached (all
  weight on the bias, or on a saturated tanh unit): the learning gets exactly
  its authority. The ball is convex, so the projection is nonexpansive toward
  any ideal weights inside it, ||Proj(K̄) − K*|| <= ||K̄ − K*||, the property
  the paper's argument for the update law uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The values of ``learning.projection``.
PROJECTIONS = ("paper", "l1")


_EPSILON = float(np.finfo(float).eps)


def _rounding(rows):
    """A column that a projection put on the boundary has its norm there
    only up to the rounding of its ``rows`` terms; within this factor of the
    bound it counts as inside, so that projecting twice changes nothing (a
    network handed to a controller with the same set is taken bit for bit)."""
    return 1.0 + 4.0 * rows * _EPSILON


def projection_bound(ua_max, num_inputs, num_tanh):
    """Eq. (16): W̄_i = u^a_max / sqrt(n_u (1 + 0.25 n_2)), the same for every
    column i of K.

    Since ``|φ_k| <= 1`` and φ_0 = 1, a column inside the bound gives
    ``|u^a_i| <= W̄ ||φ|| <= W̄ sqrt(1 + n_2)``; eq. (10) keeps u = u^a + u^m in U
    whatever u^a is.

    Args:
        ua_max: The learning authority u^a_max.
        num_inputs: n_u, the number of inputs.
        num_tanh: n_2, the tanh features (φ has n_2 + 1 entries).
    """
    return ua_max / np.sqrt(num_inputs * (1.0 + 0.25 * num_tanh))


def learning_control_bound(ua_max, num_inputs, num_tanh):
    """The bound on ||u^a||_inf that the projection guarantees, W̄ sqrt(1+n_2).

    Args:
        ua_max: The learning authority u^a_max.
        num_inputs: n_u, the number of inputs.
        num_tanh: n_2, the tanh features.
    """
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
    # φ[:, None] * ũ is np.outer's own arithmetic, without its overhead.
    return K + (adaptation_rate / (phi @ phi)) * (phi[:, None] * apparent_disturbance)


def project_columns(K_bar, bound):
    """Eq. (15): scales each column with norm above ``bound`` back onto it.

    Args:
        K_bar: The unprojected output layer K̄ (p, m).
        bound: W̄, the largest ℓ2 norm of a column.

    Returns:
        (K, active): the projected matrix and, per column, whether it was
        scaled.
    """
    K_bar = np.asarray(K_bar, dtype=float)
    # np.linalg.norm's own arithmetic for axis=0, without its overhead.
    norms = np.sqrt(np.add.reduce(K_bar * K_bar, axis=0))
    active = norms > bound * _rounding(K_bar.shape[0])
    if not active.any():
        return K_bar.copy(), active
    # bound / norm on the active columns, 1 on the others, in one call.
    scale = np.divide(bound, norms, out=np.ones_like(norms), where=active)
    return K_bar * scale, active


def project_columns_l1(K_bar, radius):
    """The Euclidean projection of each column onto the ℓ1 ball of
    ``radius`` (Duchi, Shalev-Shwartz, Singer and Chandra, 2008).

    Args:
        K_bar: The unprojected output layer K̄ (p, m).
        radius: The ℓ1 ball's radius.

    Returns:
        (K, active): the projected matrix and, per column, whether it moved.
    """
    K = np.array(K_bar, dtype=float)
    active = np.abs(K).sum(axis=0) > radius * _rounding(K.shape[0])
    if radius <= 0.0:
        # The ball of radius 0 is the origin; Duchi's threshold is undefined.
        K[:, active] = 0.0
        return K, active
    for i in np.flatnonzero(active):
        column = K[:, i]
        magnitudes = np.sort(np.abs(column))[::-1]
        excess = np.cumsum(magnitudes) - radius
        ranks = np.arange(1, magnitudes.size + 1)
        last = np.flatnonzero(magnitudes - excess / ranks > 0)[-1]
        threshold = excess[last] / (last + 1)
        K[:, i] = np.sign(column) * np.maximum(np.abs(column) - threshold, 0.0)
    return K, active


@dataclass(frozen=True)
class Projection:
    """A projection of the output layer's columns (see the module doc).

    Attributes:
        kind: "paper" or "l1".
        radius: W̄ of eq. (16) for "paper", u^a_max for "l1".
        learning_control_bound: The bound on ||u^a||_inf it guarantees.
    """

    kind: str
    radius: float
    learning_control_bound: float

    def project(self, K_bar):
        """(K, active per column).

        Args:
            K_bar: The unprojected output layer K̄ (p, m).
        """
        if self.kind == "l1":
            return project_columns_l1(K_bar, self.radius)
        return project_columns(K_bar, self.radius)

    def norms(self, K):
        """The norm each column is bounded in (ℓ1 or ℓ2), per column; K may
        carry leading axes, e.g. a log of K_t.

        Args:
            K: Output layers (..., p, m).
        """
        order = 1 if self.kind == "l1" else 2
        return np.linalg.norm(K, ord=order, axis=-2)


def make_projection(kind, ua_max, num_inputs, num_tanh) -> Projection:
    """The :class:`Projection` ``kind`` for a learning authority ``ua_max``.

    Args:
        kind: One of :data:`PROJECTIONS`: "paper" (eq. (15)'s ℓ2 columns
            bounded by eq. (16)) or "l1" (each column in the ℓ1 ball of radius
            ``ua_max``).
        ua_max: The learning authority u^a_max.
        num_inputs: n_u, the number of inputs.
        num_tanh: n_2, the tanh features.

    Raises:
        ValueError: naming ``projection`` when ``kind`` is unknown.
    """
    if kind == "l1":
        return Projection("l1", float(ua_max), float(ua_max))
    if kind != "paper":
        raise ValueError(f"projection={kind!r} is unknown; allowed: {PROJECTIONS}")
    return Projection(
        "paper",
        float(projection_bound(ua_max, num_inputs, num_tanh)),
        float(learning_control_bound(ua_max, num_inputs, num_tanh)),
    )
