import numpy as np
import pytest

from drake_deepmpc.learning.experience_selection import (
    best_replacement,
    min_singular_value,
)


def _by_every_svd(Z, z):
    """The slot of the largest σ_min over the p candidates, each by SVD."""
    sigma = []
    for i in range(Z.shape[0]):
        candidate = Z.copy()
        candidate[i] = z
        sigma.append(min_singular_value(candidate))
    best = int(np.argmax(sigma))
    return best if sigma[best] > min_singular_value(Z) else None


@pytest.mark.parametrize("shape", [(40, 5), (6, 5), (200, 5), (3, 5), (40, 2)])
def test_best_replacement_is_the_slot_every_svd_chooses(shape):
    rng = np.random.default_rng(shape[0] * 10 + shape[1])
    p, d = shape
    chosen = set()
    for trial in range(150):
        scale = 10 ** rng.uniform(-3, 2, size=d)
        Z = rng.normal(size=(p, d)) * scale
        z = rng.normal(size=d) * scale
        if trial % 3 == 0:
            Z[:, 0] = z[0] = 1.0  # a constant feature, as φ_0
        if trial % 5 == 0:
            Z[1] = Z[0]  # a repeated point: two slots tie
        if trial % 7 == 0:
            z = Z[2].copy()  # a point already held
        expected = _by_every_svd(Z, z)
        assert best_replacement(Z, z) == expected
        chosen.add(expected)
    assert len(chosen) > 2  # the decisions vary
