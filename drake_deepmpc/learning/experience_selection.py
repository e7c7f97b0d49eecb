"""Singular-value-maximizing experience selection (Chowdhary & Johnson, 2011).

The buffer's data matrix Z = [z_1 … z_p] has one column per recorded point.
``learning.selection`` chooses z: ``state`` (the default), the network input
x_t, so that the buffer gives the feature trainer inputs that span the region
the robot visits, and x does not change meaning when the hidden layers are
replaced; ``features``, the regressor φ_j(x_t) of the output layer, the
concurrent-learning literature's choice, whose rank condition is on φ.
"""

from __future__ import annotations

import math

import numpy as np

#: The values of ``learning.selection``.
SELECTIONS = ("state", "features")


def is_novel(z, z_last, threshold):
    """Record z when ||z − z_last||² / ||z|| >= ε (or nothing is recorded yet).

    Args:
        z: The candidate point.
        z_last: The last recorded point, or None.
        threshold: ε.
    """
    if z_last is None:
        return True
    # np.sum and np.linalg.norm's own arithmetic, without their overhead.
    step = z - z_last
    return float((step * step).sum()) >= threshold * max(math.sqrt(np.dot(z, z)), 1e-12)


def min_singular_value(Z):
    """σ_min of the data matrix whose columns are the rows of ``Z``.

    Args:
        Z: The points, one per row (p, d).
    """
    return float(np.linalg.svd(Z.T, compute_uv=False)[-1])


def rank_margin(Z):
    """σ_d of the d×p data matrix whose columns are the rows of ``Z``: > 0
    exactly when the points span R^d (concurrent learning's rank condition),
    0 while p < d.

    Args:
        Z: The points, one per row (p, d).
    """
    count, dimension = Z.shape
    return 0.0 if count < dimension else min_singular_value(Z)


def best_replacement(Z, z):
    """The slot whose replacement by z most increases σ_min, or None when no
    replacement increases it (the point is then dropped).

    Args:
        Z: The full buffer's points, (p, d), one per row.
        z: The candidate point, (d,).
    """
    p = Z.shape[0]
    candidates = np.repeat(Z[None], p, axis=0)
    candidates[np.arange(p), np.arange(p)] = z
    sigma = np.linalg.svd(np.swapaxes(candidates, 1, 2), compute_uv=False)[:, -1]
    best = int(np.argmax(sigma))
    return best if sigma[best] > min_singular_value(Z) else None
