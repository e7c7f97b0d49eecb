"""Drake's own robots as scenarios: the controller's model and the simulated
plant both from one URDF/SDF.

The model is a :class:`~drake_deepmpc.models.multibody.MultibodyPlantModel`
of the file's plant; the true plant is a
:class:`~drake_deepmpc.world.multibody_robot.MultibodyRobot` of the same
file in continuous time, plus the :class:`ActuatorEffectsConfig` effects
and the ``link_mass_scale`` mass errors that the model lacks. The scenarios
ship in ``drake_deepmpc/configs/``.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from drake_deepmpc.models.drake_system import JACOBIANS
from drake_deepmpc.models.multibody import MultibodyPlantModel
from drake_deepmpc.validation import require
from drake_deepmpc.world.actuator_effects import ActuatorEffectsConfig
from drake_deepmpc.world.multibody_robot import MultibodyRobot


@dataclass
class DrakeRobotConfig:
    """A robot from a URDF/SDF: its model, X, the effort limits and the
    effects the simulated plant adds."""

    # A path, a package:// URL, or the URDF/SDF's own text (a value that
    # begins with '<', e.g. a YAML block scalar `file: |`).
    file: str = "package://drake/examples/pendulum/Pendulum.urdf"
    time_step: float = 0.05  # Ts [s]
    initial_state: list[float] = field(default_factory=lambda: [0.0, 0.0])  # x_0
    state_setpoint: list[float] = field(default_factory=lambda: [0.0, 0.0])  # x^s
    # X; empty: the plant's joint position and velocity limits.
    state_lower: list[float] = field(default_factory=list)
    state_upper: list[float] = field(default_factory=list)
    # |τ_i| <= effort_limits[i]; empty: the plant's effort limits.
    effort_limits: list[float] = field(default_factory=list)
    # The box input_lower[i] <= τ_i <= input_upper[i] [N or N·m] inside the
    # effort limits, e.g. a thrust τ >= 0 (Drake's own limits are symmetric);
    # both empty: ±effort limits.
    input_lower: list[float] = field(default_factory=list)
    input_upper: list[float] = field(default_factory=list)
    # The model's derivatives: "symbolic", "central_differences" or
    # "autodiff"; None: the fastest the plant allows (SystemModel's docs).
    jacobians: str | None = None
    actuator_effects: ActuatorEffectsConfig = field(
        default_factory=ActuatorEffectsConfig
    )
    # The simulated plant's links weigh this much more than the file says
    # ({link name: factor}, e.g. a payload); the model keeps the file's.
    link_mass_scale: dict[str, float] = field(default_factory=dict)

    def validate(self, prefix="model."):
        """ValueError naming the field unless the fields are usable (the
        plant's own sizes are checked when the model is built)."""
        require(
            bool(self.file.strip()),
            f"{prefix}file",
            self.file,
            "a URDF/SDF path or URL, or its text",
        )
        require(self.time_step > 0, f"{prefix}time_step", self.time_step, "(0, inf)")
        n = len(self.initial_state)
        for name in ("state_setpoint", "state_lower", "state_upper"):
            value = list(getattr(self, name))
            allowed = (n,) if name == "state_setpoint" else (0, n)
            require(
                len(value) in allowed,
                f"{prefix}{name}",
                value,
                f"a list of {n} numbers (as initial_state)"
                + ("" if name == "state_setpoint" else ", or empty"),
            )
        lower, upper = list(self.input_lower), list(self.input_upper)
        require(
            len(lower) == len(upper),
            f"{prefix}input_upper",
            upper,
            f"a list of {len(lower)} numbers (as input_lower), or both empty",
        )
        for name, value in (("input_lower", lower), ("input_upper", upper)):
            require(
                all(math.isfinite(v) for v in value),
                f"{prefix}{name}",
                value,
                "finite numbers, one per actuator",
            )
        require(
            all(lo < hi for lo, hi in zip(lower, upper)),
            f"{prefix}input_lower",
            lower,
            f"below input_upper={upper} in every component",
        )
        require(
            self.jacobians is None or self.jacobians in JACOBIANS,
            f"{prefix}jacobians",
            self.jacobians,
            f"null or one of {JACOBIANS}",
        )
        self.actuator_effects.validate(f"{prefix}actuator_effects.")
        for link, factor in self.link_mass_scale.items():
            require(
                factor > 0,
                f"{prefix}link_mass_scale[{link!r}]",
                factor,
                "(0, inf)",
            )

    def make_model(self) -> MultibodyPlantModel:
        """The controller's model of ``file``'s plant (a file's, or that of
        the text it holds); it pickles (a worker process parses ``file``
        again)."""
        model = MultibodyPlantModel(
            self.file,
            time_step=self.time_step,
            initial_state=self.initial_state,
            state_setpoint=self.state_setpoint,
            state_lower=self.state_lower or None,
            state_upper=self.state_upper or None,
            effort_limits=self.effort_limits or None,
            input_lower=self.input_lower or None,
            input_upper=self.input_upper or None,
            jacobians=self.jacobians,
        )
        self.actuator_effects.check_actuators(model.num_inputs)
        return model

    def make_plant(self, model) -> MultibodyRobot:
        """A fresh simulated robot for one closed loop."""
        return MultibodyRobot(
            self.file,
            self.actuator_effects,
            model.actuation_scale,
            np.asarray(self.initial_state, dtype=float),
            self.link_mass_scale,
        )
