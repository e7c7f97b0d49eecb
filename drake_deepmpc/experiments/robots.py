"""Every robot an experiment's ``model`` section selects, in one place: a
tagged union (:data:`RobotConfig`) of the paper's skid-steer (the default,
untagged), a robot from a URDF/SDF (``!DrakeRobotConfig``) and Drake's
quadrotor (``!QuadrotorConfig``). Each config makes the controller's model
(``make_model()``) and the true plant of one closed loop
(``make_plant(model)``), which carries what the model lacks: a disturbance
jump or actuator dynamics (the skid-steer), actuator effects and mass errors
(a Drake robot), a payload (the quadrotor). The scenarios ship in
``drake_deepmpc/configs/``.
"""

import math
from dataclasses import dataclass, field
from typing import Union

import numpy as np
from pydrake.examples import QuadrotorPlant

from drake_deepmpc.models.drake_system import JACOBIANS, SystemModel
from drake_deepmpc.models.multibody import MultibodyPlantModel
from drake_deepmpc.models.skid_steer import INPUT_NAMES as SKID_STEER_INPUTS
from drake_deepmpc.models.skid_steer import SkidSteerParameters, SkidSteerRobot
from drake_deepmpc.validation import require, require_length, require_one_of
from drake_deepmpc.world.actuator_dynamics import ActuatedPlant, ActuatorDynamics
from drake_deepmpc.world.multibody_robot import MultibodyRobot
from drake_deepmpc.world.plant import ControlAffinePlant, DisturbanceJumpPlant
from drake_deepmpc.world.quadrotor_robot import QuadrotorRobot

__all__ = [
    "ActuatorEffectsConfig",
    "DrakeRobotConfig",
    "QuadrotorConfig",
    "RobotConfig",
    "SkidSteerConfig",
]


@dataclass
class SkidSteerConfig(SkidSteerParameters):
    """The robot of §6 (eq. 18; the defaults are the paper's) and what its
    simulated plant adds to the model."""

    # A jump of the true plant's h at sample k_j: h += Δ from t = k_j·Ts on
    # (empty: none). h(s) cannot see time, so the plant applies it
    # (DisturbanceJumpPlant), not the robot model.
    disturbance_jump: list[float] = field(default_factory=list)  # Δ [N]
    disturbance_jump_sample: int = 50  # k_j
    # What the actuators do to the command before the robot feels it, which
    # the controller's model does not know (the plant's ActuatorDynamics):
    # u_{k−d} is applied at sample k (zeros before), then lagged,
    # v_k = a v_{k−1} + (1 − a) u_{k−d} with a = exp(−Ts/τ) (τ = 0: none).
    input_delay: int = 0  # d [samples]
    input_lag: float = 0.0  # τ [s]

    def validate(self, prefix="model."):
        """ValueError naming the field unless the robot can be built.

        Args:
            prefix: What the error puts before the field's name.

        Raises:
            ValueError: naming the first field out of its allowed range.
        """
        super().validate(prefix)
        jump = list(self.disturbance_jump)
        m = len(SKID_STEER_INPUTS)
        require(
            len(jump) in (0, m) and bool(np.all(np.isfinite(jump))),
            f"{prefix}disturbance_jump",
            jump,
            f"empty (no jump) or a list of {m} finite numbers",
        )
        require(
            self.disturbance_jump_sample >= 0,
            f"{prefix}disturbance_jump_sample",
            self.disturbance_jump_sample,
            "an integer >= 0",
        )
        require(
            isinstance(self.input_delay, int) and self.input_delay >= 0,
            f"{prefix}input_delay",
            self.input_delay,
            "an integer >= 0",
        )
        require(
            0 <= self.input_lag < math.inf,
            f"{prefix}input_lag",
            self.input_lag,
            "[0, inf) (τ [s]; 0: no lag)",
        )

    def make_model(self) -> SkidSteerRobot:
        """The controller's model (the plant-only fields are not its)."""
        return SkidSteerRobot(self)

    def make_plant(self, model):
        """A fresh true plant for one closed loop: a
        :class:`~drake_deepmpc.world.plant.DisturbanceJumpPlant` if h jumps,
        behind :class:`~drake_deepmpc.world.actuator_dynamics.ActuatorDynamics`
        in an :class:`~drake_deepmpc.world.actuator_dynamics.ActuatedPlant`
        if ``input_delay`` or ``input_lag`` is set; None if neither (the
        loop then simulates eq. (1) with the model's h).

        Args:
            model: The controller's
                :class:`~drake_deepmpc.models.skid_steer.SkidSteerRobot`.
        """
        plant = None
        if len(self.disturbance_jump):
            plant = DisturbanceJumpPlant(
                model, self.disturbance_jump, self.disturbance_jump_sample
            )
        if not (self.input_delay or self.input_lag):
            return plant
        actuator = ActuatorDynamics(
            model.time_step, model.num_inputs, self.input_delay, self.input_lag
        )
        return ActuatedPlant(plant or ControlAffinePlant(model), actuator)


@dataclass
class ActuatorEffectsConfig:
    """Matched effects of a real actuator, one entry per actuator (empty:
    none): τ_d = −b v − c tanh(v/ε) + τ_bias on the actuated joints."""

    viscous_friction: list[float] = field(default_factory=list)  # b
    coulomb_friction: list[float] = field(default_factory=list)  # c
    smoothing_velocity: float = 0.05  # ε [m/s or rad/s]
    bias: list[float] = field(default_factory=list)  # τ_bias

    def validate(self, prefix="model.actuator_effects."):
        """ValueError naming the field unless the effects are usable.

        Args:
            prefix: What the error puts before the field's name.

        Raises:
            ValueError: naming the first field out of its allowed range.
        """
        require(
            self.smoothing_velocity > 0,
            f"{prefix}smoothing_velocity",
            self.smoothing_velocity,
            "(0, inf)",
        )
        for name in ("viscous_friction", "coulomb_friction"):
            value = list(getattr(self, name))
            require(
                all(v >= 0 for v in value),
                f"{prefix}{name}",
                value,
                "empty or entries >= 0, one per actuator",
            )

    def check_actuators(self, count, prefix="model.actuator_effects."):
        """ValueError unless each list is empty or has ``count`` entries.

        Args:
            count: The plant's number of actuators.
            prefix: What the error puts before the field's name.

        Raises:
            ValueError: naming the first list of another length.
        """
        for name in ("viscous_friction", "coulomb_friction", "bias"):
            value = list(getattr(self, name))
            require(
                len(value) in (0, count),
                f"{prefix}{name}",
                value,
                f"empty or a list of {count} numbers (one per actuator)",
            )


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
        plant's own sizes are checked when the model is built).

        Args:
            prefix: What the error puts before the field's name.

        Raises:
            ValueError: naming the first field out of its allowed range.
        """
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
        require_one_of(f"{prefix}jacobians", self.jacobians, (None, *JACOBIANS))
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
        """A fresh simulated robot for one closed loop.

        Args:
            model: The controller's model (its ``actuation_scale`` is used).
        """
        return MultibodyRobot(
            self.file,
            self.actuator_effects,
            model.actuation_scale,
            np.asarray(self.initial_state, dtype=float),
            self.link_mass_scale,
        )


#: Drake's quadrotor state, in its order.
QUADROTOR_STATES = (
    "x",
    "y",
    "z",
    "roll",
    "pitch",
    "yaw",
    "xdot",
    "ydot",
    "zdot",
    "roll_rate",
    "pitch_rate",
    "yaw_rate",
)
QUADROTOR_INPUTS = ("thrust_0", "thrust_1", "thrust_2", "thrust_3")


def _zeros():
    return [0.0] * len(QUADROTOR_STATES)


@dataclass
class QuadrotorConfig:
    """Drake's `QuadrotorPlant` flown from x_0 to the point x^s: the model is
    the plant itself (a :class:`~drake_deepmpc.models.drake_system.SystemModel`,
    explicit Euler at Ts), the true plant the same quadrotor with a payload,
    each rotor's thrust in [0, ``max_thrust``]: rotors push, they do not
    pull."""

    time_step: float = 0.02  # Ts [s]
    initial_state: list[float] = field(default_factory=_zeros)  # x_0
    state_setpoint: list[float] = field(default_factory=_zeros)  # x^s
    state_lower: list[float] = field(default_factory=list)  # X
    state_upper: list[float] = field(default_factory=list)
    # Each rotor's thrust u_i ∈ [0, max_thrust] [N] (hover is m·g/4 = 1.90 N).
    max_thrust: float = 4.0
    # The true mass over the model's (a payload the model does not know).
    mass_scale: float = 1.2
    # The model's derivatives (SystemModel): None, the fastest the plant allows.
    jacobians: str | None = None

    def validate(self, prefix="model."):
        """ValueError naming the field unless the fields are usable.

        Args:
            prefix: What the error puts before the field's name.

        Raises:
            ValueError: naming the first field out of its allowed range.
        """
        require(self.time_step > 0, f"{prefix}time_step", self.time_step, "(0, inf)")
        for name in ("initial_state", "state_setpoint", "state_lower", "state_upper"):
            value = getattr(self, name)
            require_length(f"{prefix}{name}", value, len(QUADROTOR_STATES))
        require(self.max_thrust > 0, f"{prefix}max_thrust", self.max_thrust, "(0, inf)")
        require(self.mass_scale > 0, f"{prefix}mass_scale", self.mass_scale, "(0, inf)")
        require_one_of(f"{prefix}jacobians", self.jacobians, (None, *JACOBIANS))

    def make_model(self) -> SystemModel:
        """The controller's model: Drake's default quadrotor (built from its
        class, so the model pickles)."""
        m = len(QUADROTOR_INPUTS)
        return SystemModel(
            QuadrotorPlant,
            time_step=self.time_step,
            state_lower=self.state_lower,
            state_upper=self.state_upper,
            input_lower=np.zeros(m),
            input_upper=np.full(m, self.max_thrust),
            initial_state=self.initial_state,
            state_setpoint=self.state_setpoint,
            jacobians=self.jacobians,
            state_names=QUADROTOR_STATES,
            input_names=QUADROTOR_INPUTS,
        )

    def make_plant(self, model) -> QuadrotorRobot:
        """A fresh simulated quadrotor for one closed loop.

        Args:
            model: The controller's model (unused: the quadrotor's own parameters
                and ``mass_scale`` make the plant).
        """
        return QuadrotorRobot(self.mass_scale)


#: The ``model`` section of an experiment: the skid-steer unless a tag
#: (``!DrakeRobotConfig``, ``!QuadrotorConfig``) says otherwise. Drake's typed
#: YAML reads a tagged union only as a typing.Union, not as X | Y.
RobotConfig = Union[SkidSteerConfig, DrakeRobotConfig, QuadrotorConfig]  # noqa: UP007
