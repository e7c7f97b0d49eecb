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

    σ_min is each candidate's SVD, as :func:`min_singular_value`. When there
    are at least d points, the candidates' σ_min² are first bounded by the
    least eigenvalue of their d×d Gram matrices ZᵀZ − z_i z_iᵀ + zzᵀ (a few
    times cheaper than p SVDs of d×p): only the slots whose bound reaches
    the largest within the Gram matrices' rounding are decided by SVD, so
    the slot chosen is the one the SVD of every candidate would choose.

    Args:
        Z: The full buffer's points, (p, d), one per row.
        z: The candidate point, (d,).
    """
    p, d = Z.shape
    slots = np.arange(p)
    if p >= d and np.isfinite(Z).all() and np.isfinite(z).all():
        gram = Z.T @ Z + np.outer(z, z)
        squared = np.linalg.eigvalsh(gram - Z[:, :, None] * Z[:, None, :])[:, 0]
        # Generous next to the rounding of a Gram matrix, of its least
        # eigenvalue and of the SVD's σ_min², each O((p + d)·eps·||Z||²).
        rounding = 16 * (p + 10 * d) * np.finfo(float).eps * (np.sum(Z * Z) + z @ z)
        slots = np.flatnonzero(squared >= squared.max() - 2 * rounding)
    candidates = np.repeat(Z[None], slots.size, axis=0)
    candidates[np.arange(slots.size), slots] = z
    sigma = np.linalg.svd(np.swapaxes(candidates, 1, 2), compute_uv=False)[:, -1]
    # The first of the largest, as np.argmax over all p candidates.
    best = int(np.argmax(sigma))
    return int(slots[best]) if sigma[best] > min_singular_value(Z) else None
