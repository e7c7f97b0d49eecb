"""The learning half of Deep MPC: the feature-map interface and the built-in
MLP (``TorchFeatureMap``, any torch module, is in
:mod:`~drake_deepmpc.learning.torch_feature_map`, so that the built-in path
does not import torch), eqs. (14)-(16), experience selection, training and
Algorithm 1 (pure functions; the systems hold the state)."""

from drake_deepmpc.learning.feature_map import FeatureMap, make_feature_map
from drake_deepmpc.learning.features import FeatureNetwork

__all__ = ["FeatureMap", "FeatureNetwork", "make_feature_map"]
