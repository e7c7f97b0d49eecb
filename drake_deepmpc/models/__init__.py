"""Models of the form x+ = f(x) + g(x)(u + h(x)) (paper eq. 1)."""

from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.models.skid_steer import SkidSteerRobot

__all__ = ["ControlAffineModel", "SkidSteerRobot"]
