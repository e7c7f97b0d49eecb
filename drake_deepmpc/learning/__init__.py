"""The learning half of Deep MPC: features, eqs. (14)-(16), experience
selection, SGD training and Algorithm 1 (pure functions; the systems hold
the state)."""

from drake_deepmpc.learning.features import FeatureNetwork

__all__ = ["FeatureNetwork"]
