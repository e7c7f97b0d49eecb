"""Small numerical helpers shared by every layer."""

import math

import numpy as np


def all_finite(values):
    """Whether every entry of the float array ``values`` is finite: a finite
    sum proves it at half the cost of ``np.isfinite`` on a sample's small
    vectors; only a sum that overflows is checked entry by entry.

    Args:
        values: A float array.
    """
    return math.isfinite(values.sum()) or bool(np.isfinite(values).all())


def cholesky_or_none(H):
    """The Cholesky factor L of H, or None when H is not positive definite
    (the factorization is numpy's cheapest test of it).

    Args:
        H: A symmetric matrix.
    """
    try:
        return np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        return None
