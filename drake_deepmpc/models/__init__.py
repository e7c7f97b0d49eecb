"""Models of the form x+ = f(x) + g(x)(u + h(x)) (paper eq. 1): written by
hand (a :class:`ControlAffineModel` subclass), or taken from a Drake
`System` (:class:`SystemModel`) or a `MultibodyPlant`
(:class:`MultibodyPlantModel`)."""

from drake_deepmpc.models.control_affine import ControlAffineModel
from drake_deepmpc.models.drake_system import SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel
from drake_deepmpc.models.skid_steer import SkidSteerRobot

__all__ = ["ControlAffineModel", "MultibodyPlantModel", "SkidSteerRobot", "SystemModel"]
