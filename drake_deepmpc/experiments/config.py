"""The configuration of an experiment: the robot, the controller, T, and
Algorithm 1's data runs (``--ua-max auto``).

The robot is one of :mod:`drake_deepmpc.experiments.robots`: the paper's
skid-steer (the default), a robot from a URDF/SDF (``model:
!DrakeRobotConfig``) or Drake's quadrotor (``model: !QuadrotorConfig``).
The defaults are the paper's §6
values; ``python -m drake_deepmpc config`` prints them all as YAML. The
packaged ``configs/paper.yaml`` is the experiment with every field at its
default; the other packaged files are the Drake-robot scenarios.
"""

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from drake_deepmpc.config import ControllerConfig
from drake_deepmpc.experiments.robots import (
    DrakeRobotConfig,
    QuadrotorConfig,
    RobotConfig,
    SkidSteerConfig,
)
from drake_deepmpc.validation import require, require_length
from drake_deepmpc.world.setpoint_schedule import TargetChange, checked_changes

__all__ = [
    "PACKAGED",
    "PAPER_CONFIG",
    "SCENARIOS",
    "TUNED_CONFIG",
    "AuthorityEstimationConfig",
    "DrakeRobotConfig",
    "ExperimentConfig",
    "QuadrotorConfig",
    "RobotConfig",
    "SkidSteerConfig",
    "TargetChange",
    "dump_config",
    "load_config",
    "make_model",
    "make_skid_steer",
]


#: Algorithm 1's initial states by default: x_0 perturbed by up to this share
#: of each half-width of X.
SPREAD_SHARE = 0.02


@dataclass
class AuthorityEstimationConfig:
    """``--ua-max auto``: Algorithm 1 on M tube-MPC runs of the true plant."""

    trajectories: int = 4  # M
    steps: int = 100
    # Initial states x_0 + U(−spread, spread), kept inside X_r (empty:
    # SPREAD_SHARE of each coordinate's half-width of X, see spread()).
    initial_state_spread: list[float] = field(default_factory=list)
    margin: float = 1.0
    seed: int = 0

    def validate(self, num_states):
        """ValueError naming the field unless usable with n = ``num_states``.

        Args:
            num_states: n, the model's number of states.

        Raises:
            ValueError: naming the first field out of its allowed range.
        """
        prefix = "authority_estimation"
        for name in ("trajectories", "steps"):
            value = getattr(self, name)
            require(value >= 1, f"{prefix}.{name}", value, "an integer >= 1")
        require(self.margin >= 1, f"{prefix}.margin", self.margin, "[1, inf)")
        if self.initial_state_spread:
            require_length(
                f"{prefix}.initial_state_spread", self.initial_state_spread, num_states
            )

    def spread(self, model):
        """The half-widths of x_0's perturbations for ``model``: the field's,
        or :data:`SPREAD_SHARE` of each half-width of X when it is empty.

        Args:
            model: The controller's model (its X).
        """
        if self.initial_state_spread:
            return np.asarray(self.initial_state_spread, dtype=float)
        return SPREAD_SHARE * 0.5 * (model.state_upper - model.state_lower)


@dataclass
class ExperimentConfig:
    """The paper's numerical experiment (§6)."""

    steps: int = 100  # T
    model: RobotConfig = field(default_factory=SkidSteerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    authority_estimation: AuthorityEstimationConfig = field(
        default_factory=AuthorityEstimationConfig
    )
    # A run whose MPC falls back in more than this share of its samples ends
    # with a warning naming the solver and its statuses.
    mpc_failure_warning: float = 0.05
    # The budget [s] of one sample's computation: a longer sample is a
    # deadline miss. None: the model's Ts.
    deadline: float | None = None
    # Measurement noise for every controller alike: one standard deviation
    # per state of x̃_t = x_t + v_t (empty: the exact state); see NoisySensor.
    measurement_noise: list[float] = field(default_factory=list)
    noise_seed: int = 0
    # Set-point changes for every controller's ``target`` input, in time
    # order: from each ``time`` [s] on, x^s is its ``setpoint`` (empty: the
    # model's x^s throughout); see SetpointSchedule.
    targets: list[TargetChange] = field(default_factory=list)

    def validate(self):
        """ValueError naming the field unless the experiment can run (the
        controller section is checked against the robot when it is built)."""
        require(self.steps > 0, "steps", self.steps, "an integer >= 1")
        require(
            self.deadline is None or self.deadline > 0,
            "deadline",
            self.deadline,
            "None (Ts) or (0, inf) seconds",
        )
        require(
            0 <= self.mpc_failure_warning <= 1,
            "mpc_failure_warning",
            self.mpc_failure_warning,
            "[0, 1]",
        )
        self.model.validate()
        n = len(self.model.initial_state)
        self.authority_estimation.validate(n)
        noise = list(self.measurement_noise)
        require(
            len(noise) in (0, n) and all(v >= 0 for v in noise),
            "measurement_noise",
            noise,
            f"empty (no noise) or a list of {n} numbers >= 0",
        )
        checked_changes(self.targets, n)


PAPER_CONFIG = "paper.yaml"
#: The paper's experiment with the learning options the fair study picked
#: (``python -m drake_deepmpc.experiments.fair_study``, docs/observer.md).
TUNED_CONFIG = "deep_mpc_tuned.yaml"
#: The packaged Drake-robot scenarios (``configs/<name>``).
SCENARIOS = (
    "pendulum.yaml",
    "cart_pole.yaml",
    "acrobot.yaml",
    "quadrotor.yaml",
    "two_link_arm.yaml",
)
#: Every packaged config (``configs/*.yaml``, the paper's first), by the
#: name ``load_config`` and ``run`` take.
PACKAGED = tuple(
    sorted(
        (f.name for f in resources.files("drake_deepmpc.configs").iterdir()
         if f.name.endswith(".yaml")),
        key=lambda name: (name != PAPER_CONFIG, name),
    )
)  # fmt: skip


def load_config(path: str | Path | None = None) -> ExperimentConfig:
    """Loads an :class:`ExperimentConfig` from YAML and validates it:
    ``path`` is a file, the name of a packaged config (one of
    :data:`PACKAGED`), or None for the paper's.

    Args:
        path: A YAML file, a packaged config's name, or None.

    Raises:
        ValueError: for a missing file, bad YAML, an unknown key (Drake's
            typed loader refuses it) or an invalid value.
    """
    packaged = resources.files("drake_deepmpc.configs")
    if path is None or (not Path(path).is_file() and str(path) in PACKAGED):
        text = packaged.joinpath(str(path or PAPER_CONFIG)).read_text()
        config = yaml_load_typed(schema=ExperimentConfig, data=text)
    else:
        path = Path(path)
        if not path.is_file():
            raise ValueError(
                f"config file {str(path)!r} does not exist; allowed: a YAML "
                f"file or a packaged config {PACKAGED}"
            )
        try:
            config = yaml_load_typed(schema=ExperimentConfig, filename=str(path))
        except Exception as error:  # yaml's and Drake's schema errors alike
            message = " ".join(str(error).split())
            raise ValueError(f"config file {str(path)!r}: {message}") from error
    config.validate()
    return config


def dump_config(config: ExperimentConfig) -> str:
    """``config`` as YAML, every field spelled out (``load_config`` reads it).

    Args:
        config: An :class:`ExperimentConfig`.
    """
    return yaml_dump_typed(config)


def make_model(robot: RobotConfig):
    """The controller's model of ``robot`` (any section ``model:`` selects):
    ``robot.make_model()``.

    Args:
        robot: The ``model:`` section, one of the robot configs.
    """
    return robot.make_model()


def make_skid_steer(robot: SkidSteerConfig | None = None):
    """The paper's skid-steer model of ``robot`` (None: the §6 defaults).

    Args:
        robot: A :class:`~drake_deepmpc.experiments.robots.SkidSteerConfig`, or
            None.
    """
    return (robot or SkidSteerConfig()).make_model()
